"""Dynamics plus horizontal collisions against a room geometry, without tunnelling.

Method: the step is cut into sub-steps short enough that no vehicle travels more than
``max_substep_travel_radius_frac * vehicle_radius_m`` in one (see ``substep_count``). After
each sub-step the signed clearance ``Geometry.clearance`` is evaluated at every vehicle's
horizontal position; a vehicle whose clearance drops below its radius has hit something.
Its contact point is found by bisection on the sub-step's segment (first point with
clearance < radius, to within 1/1024 of the segment, under 0.2 mm); it is put there, its
velocity, acceleration and controller state are zeroed and it stays frozen for the rest
of the step (yaw keeps turning).

Because the band where clearance < radius around any surface is at least 2 * radius wide
and a sub-step covers at most one radius, a vehicle cannot cross a wall or a thin
obstacle between two checks. A grazing pass of a convex corner can go unnoticed only if it
penetrates less than r (1 - sqrt(1 - f^2 / 4)) (f = travel fraction; 3 % of r at f = 0.5).

Invariant of every result: ``collided == (clearance_m < vehicle_radius_m)``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from simvehicle.world.geometry import Geometry

from .config import DynamicsConfig, DynamicsParams, as_params
from .dynamics import (
    check_dt,
    check_setpoints,
    horizontal_speed_bound,
    make_integrator,
    substep_count,
)
from .state import VehicleState

BISECTION_ITERATIONS = 10
# Bisection halvings resolved per clearance evaluation (2**5 = 32 points per segment).
_BISECTION_LEVEL = 5
# Checking everything after every sub-step, as the method defines, instead of only the
# vehicles that could be in contact (same results; used by the tests to prove it).
PRUNE_CHECKS = True
# Upper bound on the positions kept in the sub-step history (rows x 3 x N floats).
_HISTORY_FLOATS = 1 << 18


@dataclass
class StepResult:
    """What one step did to each vehicle.

    collided (N,) bool: the clearance fell below the vehicle radius during this step.
    clearance_m (N,): signed clearance (m) from the vehicle centre to the nearest surface at
    the end of the step, or at the contact point for a vehicle that collided (then just
    below the radius); +inf without a geometry.
    num_substeps: how many sub-steps the step was integrated in.
    """

    collided: np.ndarray
    clearance_m: np.ndarray
    num_substeps: int = 1


def _near_geometry(
    geometry: Geometry, start_ne: np.ndarray, reach_m: np.ndarray, radius_m: float
) -> Geometry:
    """The room with only the obstacles that could come within ``radius_m`` of a point
    at most ``reach_m`` (K,) from ``start_ne`` (K, 2): for such points ``clearance <
    radius_m`` is decided by these alone (each signed distance is 1-Lipschitz). The
    smaller geometries are cached per room and share its exact arrays."""
    nb, nc = geometry.num_boxes, geometry.num_cylinders
    if nb + nc == 0:
        return geometry
    limit = (radius_m + 1e-9 + reach_m)[:, None]
    boxes = np.flatnonzero((geometry.box_distance(start_ne) < limit).any(axis=0)) if nb else ()
    cyls = np.flatnonzero((geometry.cylinder_distance(start_ne) < limit).any(axis=0)) if nc else ()
    if len(boxes) == nb and len(cyls) == nc:
        return geometry
    key = (tuple(int(i) for i in boxes), tuple(int(i) for i in cyls))
    cache = _NEAR_CACHE.get(geometry)
    if cache is None:
        cache = _NEAR_CACHE[geometry] = {}
    near = cache.get(key)
    if near is None:
        bi, ci = list(key[0]), list(key[1])
        near = Geometry(
            geometry.size_n_m,
            geometry.size_e_m,
            tuple(geometry.boxes[i] for i in bi),
            tuple(geometry.cylinders[i] for i in ci),
        )
        near.box_center = geometry.box_center[bi]
        near.box_half = geometry.box_half[bi]
        near.box_cos = geometry.box_cos[bi]
        near.box_sin = geometry.box_sin[bi]
        near.cyl_center = geometry.cyl_center[ci]
        near.cyl_radius = geometry.cyl_radius[ci]
        cache[key] = near
    return near


_NEAR_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _bisect_table(inside: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Replay ``log2(m)`` bisection halvings on a table of contact flags.

    inside (K, m) bool: contact at the points 0 .. m-1 of each row's interval, whose end
    point m counts as in contact. Returns hi (K,) in 0 .. m: ``lo = 0``, ``hi = m``;
    ``mid = (lo + hi) / 2``, ``hi = mid`` if ``inside[mid]`` else ``lo = mid``; ``hi = 0``
    when point 0 is in contact (the start of the segment itself).
    """
    k, m = inside.shape
    hi = np.where(inside.any(axis=1), inside.argmax(axis=1), m)
    # Where the flags switch once from free to contact (the usual case), bisection ends on
    # that switch; otherwise replay it.
    odd = np.flatnonzero(~(inside[:, :-1] <= inside[:, 1:]).all(axis=1) & ~inside[:, 0])
    if odd.size:
        lo_o = np.zeros(odd.size, dtype=np.int64)
        hi_o = np.full(odd.size, m, dtype=np.int64)
        sub = inside[odd]
        r = rows[: odd.size]
        while (hi_o - lo_o > 1).any():
            mid = (lo_o + hi_o) >> 1
            hit = sub[r, mid]
            hi_o = np.where(hit, mid, hi_o)
            lo_o = np.where(hit, lo_o, mid)
        hi[odd] = hi_o
    return hi


def _contact_fraction(
    geometry: Geometry, start_ne: np.ndarray, delta_ne: np.ndarray, radius_m: float
) -> np.ndarray:
    """Bisection of ``contact_point`` as a fraction (K,) of each segment.

    Plain bisection: ``lo = 0``, ``hi = 1`` (``hi = 0`` when the start is in contact);
    ``BISECTION_ITERATIONS`` times ``mid = (lo + hi) / 2`` and ``hi = mid`` if the clearance
    at ``start + mid delta`` is below the radius, else ``lo = mid``. Every ``mid`` is a
    multiple of 2**-iterations, so instead of one clearance call per halving this evaluates,
    per group of ``_BISECTION_LEVEL`` halvings, every point the group could visit (32 per
    segment) in one call and replays the halvings on that table: the same points, the same
    arithmetic (``start + mid * delta``), the same decisions, the same result. Obstacles
    too far from a segment to decide anything are left out of the evaluation.
    """
    k = start_ne.shape[0]
    near = _near_geometry(geometry, start_ne, np.hypot(delta_ne[:, 0], delta_ne[:, 1]), radius_m)
    rows = np.arange(k)
    lo = np.zeros(k, dtype=np.int64)  # in units of 2**-done
    hi = np.ones(k, dtype=np.int64)
    done = 0
    while done < BISECTION_ITERATIONS:
        b = min(_BISECTION_LEVEL, BISECTION_ITERATIONS - done)
        m = 1 << b
        done += b
        base = lo * m  # the group's points: (base + j) * 2**-done, j = 0 .. m - 1
        t = (base[:, None] + np.arange(m)) / float(1 << done)
        points = start_ne[:, None, :] + t[:, :, None] * delta_ne[:, None, :]
        inside = (near.clearance(points.reshape(-1, 2)) < radius_m).reshape(k, m)
        hi = base + _bisect_table(inside, rows)
        lo = np.maximum(hi - 1, 0)
    return hi / float(1 << BISECTION_ITERATIONS)


def contact_point(
    geometry: Geometry,
    start_ned_m: np.ndarray,
    end_ned_m: np.ndarray,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """First point on each segment start -> end (K, 3) whose clearance is below radius_m.

    ``end`` must be in contact (clearance < radius). If ``start`` already is, the contact
    point is ``start``. Found by ``BISECTION_ITERATIONS`` halvings of the segment (the
    point lies within 2**-10 of the segment past the last point found free). Returns
    (points (K, 3), their clearance (K,)).
    """
    start = np.asarray(start_ned_m, dtype=np.float64)
    delta = np.asarray(end_ned_m, dtype=np.float64) - start
    frac = _contact_fraction(geometry, start[:, :2], delta[:, :2], radius_m)
    points = start + frac[:, None] * delta
    return points, geometry.clearance(points[:, :2])


def _first_contacts(
    geometry: Geometry,
    history: np.ndarray,
    candidates: np.ndarray,
    first_row: np.ndarray,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """First sub-step in contact of each candidate vehicle, from a position history.

    history (R + 1, 3, N): NED positions before (row 0) and after each of R sub-steps;
    candidates (K,): vehicle rows to check; first_row (K,): the first history row at which
    each could be in contact (earlier rows are provably clear). Returns (vehicles that are
    in contact at some row >= 1, that row).
    """
    rows = history.shape[0] - 1
    j = np.arange(1, rows + 1)[:, None]
    need = j >= first_row[None, :]  # (R, K)
    jj, kk = np.nonzero(need)
    if jj.size == 0:
        return candidates[:0], candidates[:0]
    cols = candidates[kk]
    points = np.empty((jj.size, 2))
    points[:, 0] = history[jj + 1, 0, cols]
    points[:, 1] = history[jj + 1, 1, cols]
    contact = np.zeros(need.shape, dtype=bool)
    contact[jj, kk] = geometry.clearance(points) < radius_m
    any_contact = contact.any(axis=0)
    hit = np.flatnonzero(any_contact)
    return candidates[hit], contact[:, hit].argmax(axis=0) + 1


def step_with_collisions(
    state: VehicleState,
    setpoints: np.ndarray,
    dt_s: float,
    config: DynamicsConfig | DynamicsParams,
    geometry: Geometry | None,
    vehicle_radius_m: float,
    wind_ne_m_s: np.ndarray | None = None,
) -> tuple[VehicleState, StepResult]:
    """Advance by ``dt_s`` like ``step_dynamics`` and stop vehicles at their first contact.

    Pure: returns (new state, result) and leaves ``state`` untouched. With ``geometry``
    None nothing collides and the sub-steps follow ``max_substep_s`` only.

    How (same result as checking every vehicle after every sub-step and freezing it at its
    first contact): a vehicle's motion never depends on the others, and after its contact
    only its yaw matters, which the stop leaves alone. So the whole batch is integrated
    freely, keeping the positions after every sub-step; then the clearance is evaluated at
    once for every (vehicle, sub-step) that could be in contact, and each vehicle that is
    has its contact point found by bisection on the segment of its first sub-step in
    contact, is put there and has its motion and controller state zeroed. A vehicle with
    clearance c at the start and speed bound v (``horizontal_speed_bound``) cannot be in
    contact after t seconds while c - v t > radius (clearance is 1-Lipschitz), so those
    sub-steps are not evaluated; far from every surface, none are.
    """
    return step_with_known_clearance(
        state, setpoints, dt_s, config, geometry, vehicle_radius_m, wind_ne_m_s, None
    )


def step_with_known_clearance(
    state: VehicleState,
    setpoints: np.ndarray,
    dt_s: float,
    config: DynamicsConfig | DynamicsParams,
    geometry: Geometry | None,
    vehicle_radius_m: float,
    wind_ne_m_s: np.ndarray | None,
    start_clearance_m: np.ndarray | None,
) -> tuple[VehicleState, StepResult]:
    """``step_with_collisions`` for a caller that already knows the clearance (N,) of the
    start positions (``geometry.clearance`` of them, e.g. kept from the previous step for
    vehicles that have not moved since); None evaluates it. Only used to skip checks."""
    n = state.num_vehicles
    params = as_params(config, n)
    sp = check_setpoints(setpoints, n)
    dt = check_dt(dt_s)
    radius = float(vehicle_radius_m)
    if not radius > 0.0:
        raise ValueError(f"vehicle_radius_m must be > 0, got {vehicle_radius_m!r}")
    if geometry is None:
        nsub = substep_count(state, dt, params)
        integ = make_integrator(sp, params, dt / nsub, wind_ne_m_s)
        integ.load(state, dt)
        for _ in range(nsub):
            integ.advance()
        return integ.store(), StepResult(np.zeros(n, dtype=bool), np.full(n, np.inf), nsub)

    bound = horizontal_speed_bound(state, dt, params, wind_ne_m_s)
    travel = params.max_substep_travel_radius_frac * radius
    nsub = substep_count(state, dt, params, travel, wind_ne_m_s, speed_bound_m_s=bound)
    h = dt / nsub
    integ = make_integrator(sp, params, h, wind_ne_m_s)
    integ.load(state, dt)
    collided = np.zeros(n, dtype=bool)
    # First sub-step at which each vehicle could be in contact (1 = right away); checking
    # one sub-step earlier than needed keeps the bound safe against rounding.
    if start_clearance_m is None:
        start_clearance_m = geometry.clearance(state.pos_ned_m[:, :2])
    if PRUNE_CHECKS:
        margin = start_clearance_m - radius - 1e-9
        reach = np.maximum(bound * h, 1e-300)
        with np.errstate(over="ignore", invalid="ignore"):
            first = np.fmax(np.ceil(margin / reach) - 1.0, 1.0)
        first = np.where(first <= nsub, first, nsub + 1.0).astype(np.int64)
    else:
        first = np.ones(n, dtype=np.int64)
    watch = np.flatnonzero(first <= nsub)
    hits: list[np.ndarray] = []
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    block = max(1, min(nsub, _HISTORY_FLOATS // (3 * n) - 1)) if watch.size else nsub
    pos = integ.positions
    done = 0
    while done < nsub:
        rows = min(block, nsub - done)
        if watch.size:
            hist = integ.ws.history_buffer(rows + 1)
            hist[0] = pos
            for r in range(1, rows + 1):
                integ.advance()
                hist[r] = pos
            live = watch[~collided[watch]]
            hit, row = _first_contacts(geometry, hist, live, first[live] - done, radius)
            if hit.size:
                collided[hit] = True
                hits.append(hit)
                starts.append(hist[row - 1, :, hit])
                ends.append(hist[row, :, hit])
        else:
            for _ in range(rows):
                integ.advance()
        done += rows
    out = integ.store()
    if hits:
        hit = np.concatenate(hits)
        start = np.concatenate(starts)
        delta = np.concatenate(ends) - start
        out.pos_ned_m[hit] = start + _contact_fraction(
            geometry, start[:, :2], delta[:, :2], radius
        )[:, None] * delta
        out.vel_ned_m_s[hit] = 0.0
        out.acc_ned_m_s2[hit] = 0.0
        out.thrust_acc_ne_m_s2[hit] = 0.0
        out.vel_int_ne_m_s2[hit] = 0.0
    clearance = geometry.clearance(out.pos_ned_m[:, :2])
    return out, StepResult(collided=collided, clearance_m=clearance, num_substeps=nsub)
