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

from dataclasses import dataclass

import numpy as np

from simvehicle.world.geometry import Geometry

from .config import DynamicsConfig, DynamicsParams, as_params
from .dynamics import (
    SubstepIntegrator,
    check_dt,
    check_setpoints,
    horizontal_speed_bound,
    substep_count,
)
from .state import VehicleState, wrap_angle

BISECTION_ITERATIONS = 10
# From this many sub-steps on, only vehicles that could reach a surface are checked.
WATCH_MIN_SUBSTEPS = 4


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


def contact_point(
    geometry: Geometry,
    start_ned_m: np.ndarray,
    end_ned_m: np.ndarray,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """First point on each segment start -> end (K, 3) whose clearance is below radius_m.

    ``end`` must be in contact (clearance < radius). If ``start`` already is, the contact
    point is ``start``. Returns (points (K, 3), their clearance (K,)).
    """
    c0 = geometry.clearance(start_ned_m[:, :2])
    lo = np.zeros(start_ned_m.shape[0])
    hi = np.ones(start_ned_m.shape[0])
    hi[c0 < radius_m] = 0.0
    delta = end_ned_m - start_ned_m
    for _ in range(BISECTION_ITERATIONS):
        mid = 0.5 * (lo + hi)
        c = geometry.clearance(start_ned_m[:, :2] + mid[:, None] * delta[:, :2])
        inside = c < radius_m
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    points = start_ned_m + hi[:, None] * delta
    return points, geometry.clearance(points[:, :2])


def _stop(state: VehicleState, rows: np.ndarray) -> None:
    """Zero the motion and velocity-controller state of the given vehicles (in place)."""
    state.vel_ned_m_s[rows] = 0.0
    state.acc_ned_m_s2[rows] = 0.0
    state.thrust_acc_ne_m_s2[rows] = 0.0
    state.vel_int_ne_m_s2[rows] = 0.0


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
    """
    n = state.num_vehicles
    params = as_params(config, n)
    sp = check_setpoints(setpoints, n)
    dt = check_dt(dt_s)
    radius = float(vehicle_radius_m)
    if not radius > 0.0:
        raise ValueError(f"vehicle_radius_m must be > 0, got {vehicle_radius_m!r}")
    travel = None if geometry is None else params.max_substep_travel_radius_frac * radius
    nsub = substep_count(state, dt, params, travel, wind_ne_m_s)
    integ = SubstepIntegrator(sp, params, dt / nsub, wind_ne_m_s)
    out = state.copy()
    collided = np.zeros(n, dtype=bool)
    if geometry is None:
        for _ in range(nsub):
            integ.advance(out)
        out.yaw_rad = wrap_angle(out.yaw_rad)
        return out, StepResult(collided, np.full(n, np.inf), nsub)
    pos = out.pos_ned_m
    watch = None  # None: check every vehicle after every sub-step
    if nsub >= WATCH_MIN_SUBSTEPS:
        # Clearance is 1-Lipschitz, so a vehicle farther from every surface than it can
        # travel in this step cannot touch one: check only the others per sub-step.
        reach = horizontal_speed_bound(state, dt, params, wind_ne_m_s) * dt
        watch = np.flatnonzero(geometry.clearance(pos[:, :2]) - radius <= reach + 1e-9)
    clearance = None
    frozen_pos = None
    for _ in range(nsub):
        prev = pos.copy() if watch is None else pos[watch]
        integ.advance(out)
        if frozen_pos is not None:
            pos[collided] = frozen_pos[collided]
            _stop(out, collided)
        if watch is None:
            clearance = geometry.clearance(pos[:, :2])
            hit = np.flatnonzero((clearance < radius) & ~collided)
            start = prev[hit]
        else:
            if watch.size == 0:
                continue
            c_watch = geometry.clearance(pos[watch, :2])
            sel = (c_watch < radius) & ~collided[watch]
            hit = watch[sel]
            start = prev[sel]
        if hit.size:
            points, _ = contact_point(geometry, start, pos[hit], radius)
            pos[hit] = points
            _stop(out, hit)
            collided[hit] = True
            if frozen_pos is None:
                frozen_pos = np.zeros_like(pos)
            frozen_pos[hit] = points
    if watch is not None or clearance is None or collided.any():
        clearance = geometry.clearance(pos[:, :2])
    out.yaw_rad = wrap_angle(out.yaw_rad)
    return out, StepResult(collided=collided, clearance_m=clearance, num_substeps=nsub)
