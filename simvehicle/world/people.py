"""Walking people: seeded, deterministic walkers that follow routes through a layout.

Frame: the room frame of :mod:`simvehicle.world.geometry` (NED horizontal plane, ``[north,
east]`` m). A person is a vertical cylinder of ``radius_m`` that blocks the lidar and the
vehicle, and walks at a constant speed along straight legs, pausing at waypoints.

Two kinds of walker:

- a scenario's :class:`Person` (TOML ``[[person]]``): waypoints written by hand, walked in
  order and then back (or round, ``loop = true``), from ``start_time_s`` on; the scenario
  checks that every leg stays clear of walls and obstacles;
- random walkers (a density, :func:`random_walkers`): each walks from one point of the
  layout's *walker roadmap* to another along the shortest collision-free path, at a speed
  drawn from [0.5, 1.5] m/s, pausing 0-3 s at each destination. The roadmap
  (:func:`walker_roadmap`) holds up to 32 points spread over the largest free component of
  the layout for a disc of the person radius + 0.1 m, so walkers keep 0.1 m off walls and
  cross doors where the floor's routes do.

A walker never leaves its route, never walks through a wall, and does not see the vehicle:
it may walk into a vehicle that stands in its way (the simulator counts that apart).

:class:`Crowd` steps the walkers of N vehicle slots together: positions ``(N, P, 2)``, the
displacement of the last step, and a presence mask (a walker before its start time, or a
padding column, is absent: far away and radius 0).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pyastar2d

from simvehicle.world.geometry import Geometry
from simvehicle.world.reachability import FreeGrid, free_grid

PERSON_RADIUS_M = 0.25
WALKER_SPEED_RANGE_M_S = (0.5, 1.5)
WALKER_PAUSE_RANGE_S = (0.0, 3.0)
WALL_MARGIN_M = 0.1  # random walkers keep this far off walls (the roadmap's grid radius)
ROADMAP_RESOLUTION_M = 0.2
ROADMAP_POINTS = 32
AREA_PER_DENSITY_M2 = 400.0  # a density of N walkers per 400 m^2 of free floor
ABSENT_NE_M = 1.0e6  # where an absent walker is kept (beyond any lidar range)


@dataclass(frozen=True)
class Person:
    """A walker drawn by hand: ``route_ne_m`` (>= 2 waypoints [north, east] m) walked at
    ``speed_m_s`` from ``start_time_s`` (s of simulation time; absent before), pausing
    ``pause_s`` at each waypoint; at the end of the route it turns back (``loop=False``)
    or walks on to the first waypoint (``loop=True``)."""

    route_ne_m: tuple[tuple[float, float], ...]
    speed_m_s: float = 1.0
    start_time_s: float = 0.0
    pause_s: float = 0.0
    radius_m: float = PERSON_RADIUS_M
    loop: bool = False

    def problems(self, geometry: Geometry) -> list[tuple[str, str]]:
        """What is wrong with this walker in ``geometry``: (field, message) pairs."""
        out: list[tuple[str, str]] = []
        if len(self.route_ne_m) < 2:
            out.append(("route_ne_m", "needs at least 2 waypoints [[n, e], [n, e], ...]"))
        if not (math.isfinite(self.speed_m_s) and 0.0 < self.speed_m_s <= 3.0):
            out.append(("speed_m_s", f"{self.speed_m_s!r} must be in (0, 3] m/s"))
        if not (math.isfinite(self.start_time_s) and self.start_time_s >= 0.0):
            out.append(("start_time_s", f"{self.start_time_s!r} must be >= 0 s"))
        if not (math.isfinite(self.pause_s) and self.pause_s >= 0.0):
            out.append(("pause_s", f"{self.pause_s!r} must be >= 0 s"))
        if not (math.isfinite(self.radius_m) and 0.05 <= self.radius_m <= 1.0):
            out.append(("radius_m", f"{self.radius_m!r} must be in [0.05, 1] m"))
        if out:
            return out
        pts = np.asarray(self.route_ne_m, dtype=np.float64)
        legs = list(zip(range(len(pts) - 1), range(1, len(pts)), strict=True))
        if self.loop and len(pts) > 2:
            legs.append((len(pts) - 1, 0))
        for a, b in legs:
            if float(np.hypot(*(pts[b] - pts[a]))) < 0.1:
                out.append(("route_ne_m", f"waypoints {a} and {b} are less than 0.1 m apart"))
                continue
            t = np.linspace(0.0, 1.0, max(2, int(math.ceil(
                float(np.hypot(*(pts[b] - pts[a]))) / 0.05)) + 1))
            samples = pts[a] + t[:, None] * (pts[b] - pts[a])
            clear = geometry.clearance(samples)
            bad = np.flatnonzero(clear < self.radius_m)
            if bad.size:
                n, e = samples[bad[0]]
                out.append(("route_ne_m", f"leg {a} -> {b} passes within {self.radius_m} m of "
                            f"a wall or obstacle at [{n:.2f}, {e:.2f}]: move the waypoints "
                            f"or add one to walk round it"))
        return out


# ---------------------------------------------------------------------------------- routes


class WalkerRoadmap:
    """Points of a layout that random walkers walk between, and the legs between them.

    ``points_ne_m`` (K, 2): up to :data:`ROADMAP_POINTS` cell centres of the largest free
    component (for a disc of person radius + :data:`WALL_MARGIN_M`), spread by farthest-point
    sampling from a fixed seed, so one layout always has the same roadmap. ``free_area_m2``:
    that component's area (the density's reference). Legs are searched on first use (A* on
    the grid, string-pulled) and kept.
    """

    def __init__(self, geometry: Geometry, radius_m: float = PERSON_RADIUS_M) -> None:
        self.grid: FreeGrid = free_grid(geometry, radius_m + WALL_MARGIN_M, ROADMAP_RESOLUTION_M)
        labels = self.grid.labels
        counts = np.bincount(labels.ravel())
        counts[0] = 0
        self._weights = self.grid.weights
        if counts.max(initial=0) == 0:
            self.points_ne_m = np.zeros((0, 2))
            self.free_area_m2 = 0.0
            self._legs: dict[tuple[int, int], np.ndarray] = {}
            return
        best = int(counts.argmax())
        cells = np.argwhere(labels == best)
        self.free_area_m2 = float(cells.shape[0]) * ROADMAP_RESOLUTION_M ** 2
        rng = np.random.default_rng(0)
        pool = cells[rng.permutation(cells.shape[0])[:2000]]
        pts = self.grid.to_ne(pool)
        chosen = [0]
        d = np.hypot(*(pts - pts[0]).T)
        while len(chosen) < min(ROADMAP_POINTS, len(pts)):
            k = int(d.argmax())
            if d[k] < 1.0:  # the floor is covered
                break
            chosen.append(k)
            d = np.minimum(d, np.hypot(*(pts - pts[k]).T))
        self.points_ne_m = pts[chosen]
        self._cells = pool[chosen]
        self._legs = {}

    @property
    def num_points(self) -> int:
        return int(self.points_ne_m.shape[0])

    def leg(self, a: int, b: int) -> np.ndarray:
        """The path (V, 2) [n, e] m from roadmap point ``a`` to ``b`` (string-pulled)."""
        key = (a, b)
        path = self._legs.get(key)
        if path is None:
            back = self._legs.get((b, a))
            if back is not None:
                path = back[::-1].copy()
            else:
                ca, cb = self._cells[a], self._cells[b]
                cells = pyastar2d.astar_path(self._weights, (int(ca[0]), int(ca[1])),
                                             (int(cb[0]), int(cb[1])), allow_diagonal=True)
                path = _pull(self.grid, self.grid.to_ne(cells))
            self._legs[key] = path
        return path


_ROADMAPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def walker_roadmap(geometry: Geometry) -> WalkerRoadmap:
    """The (cached) :class:`WalkerRoadmap` of ``geometry``."""
    rm = _ROADMAPS.get(geometry)
    if rm is None:
        rm = _ROADMAPS[geometry] = WalkerRoadmap(geometry)
    return rm


def _pull(grid: FreeGrid, pts: np.ndarray) -> np.ndarray:
    """String-pull a grid path: from each kept vertex, the farthest later vertex in sight."""
    keep = [0]
    while keep[-1] != len(pts) - 1:
        i = keep[-1]
        later = pts[i + 1:]
        length = np.hypot(*(later - pts[i]).T)
        steps = max(2, int(math.ceil(length.max() / (0.5 * grid.resolution_m))) + 1)
        t = np.linspace(0.0, 1.0, steps)
        samples = pts[i] + t[None, :, None] * (later - pts[i])[:, None, :]
        cells = grid.to_cell(samples.reshape(-1, 2))
        seen = grid.free[cells[:, 0], cells[:, 1]].reshape(len(later), steps).all(axis=1)
        keep.append(i + 1 + (int(np.flatnonzero(seen).max()) if seen.any() else 0))
    return pts[keep]


def walker_count(density_per_400m2: float, free_area_m2: float) -> int:
    """Walkers for a density (walkers per 400 m^2 of free floor), rounded to the nearest
    whole walker, at least one when the density is positive."""
    if density_per_400m2 <= 0.0:
        return 0
    return max(1, int(round(density_per_400m2 * free_area_m2 / AREA_PER_DENSITY_M2)))


# ---------------------------------------------------------------------------------- walkers


@dataclass
class _Leg:
    """What a walker does next: wait ``wait_s``, then walk ``path`` (V, 2) at ``speed``."""

    wait_s: float
    path: np.ndarray
    speed_m_s: float


def _person_legs(p: Person) -> Iterator[_Leg]:
    pts = np.asarray(p.route_ne_m, dtype=np.float64)
    order = list(range(len(pts)))
    seq = order + [0] if p.loop else order + order[-2::-1]
    first = True
    while True:
        for a, b in zip(seq[:-1], seq[1:], strict=True):
            yield _Leg(p.start_time_s if first else p.pause_s, pts[[a, b]], p.speed_m_s)
            first = False
        if not p.loop:
            seq = order + order[-2::-1]


def _random_legs(rm: WalkerRoadmap, rng: np.random.Generator, start: int,
                 avoid_ne_m: np.ndarray | None) -> Iterator[_Leg]:
    speed = float(rng.uniform(*WALKER_SPEED_RANGE_M_S))
    here = start
    first = True
    while True:
        nxt = int(rng.integers(0, rm.num_points - 1))
        nxt += nxt >= here
        path = rm.leg(here, nxt)
        if first:  # start somewhere along the first leg, away from the vehicle
            path = _start_along(path, float(rng.uniform(0.0, 1.0)), avoid_ne_m)
            wait = 0.0
        else:
            wait = float(rng.uniform(*WALKER_PAUSE_RANGE_S))
        yield _Leg(wait, path, speed)
        here, first = nxt, False


def _start_along(path: np.ndarray, frac: float, avoid_ne_m: np.ndarray | None,
                 keep_off_m: float = 2.0) -> np.ndarray:
    """The rest of ``path`` from a fraction of its length: the first such point at least
    ``keep_off_m`` from ``avoid_ne_m`` (the vehicle's start), searched from ``frac`` on."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    cum = np.r_[0.0, np.cumsum(seg)]
    total = float(cum[-1])
    if total <= 0.0:
        return path
    for s in np.r_[np.linspace(frac, 1.0, 11) * total, np.linspace(0.0, frac, 11) * total]:
        k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        f = (s - cum[k]) / seg[k] if seg[k] > 0 else 0.0
        p = path[k] + f * (path[k + 1] - path[k])
        if avoid_ne_m is None or float(np.hypot(*(p - avoid_ne_m))) >= keep_off_m:
            return np.vstack([p, path[k + 1:]])
    return path


def random_walkers(geometry: Geometry, density_per_400m2: float, rng: np.random.Generator,
                   avoid_ne_m: np.ndarray | None = None) -> list[Iterator[_Leg]]:
    """Random walkers for one episode: :func:`walker_count` of them, each starting on a
    leg of the roadmap, at least 2 m from ``avoid_ne_m`` where the leg allows."""
    rm = walker_roadmap(geometry)
    if rm.num_points < 2:
        return []
    count = walker_count(density_per_400m2, rm.free_area_m2)
    starts = rng.integers(0, rm.num_points, size=count)
    seeds = rng.integers(0, 2**63 - 1, size=count)
    return [_random_legs(rm, np.random.default_rng(int(s)), int(a), avoid_ne_m)
            for a, s in zip(starts, seeds, strict=True)]


def scenario_walkers(people: tuple[Person, ...]) -> list[Iterator[_Leg]]:
    """The hand-drawn walkers of a scenario, as leg sequences."""
    return [_person_legs(p) for p in people]


# ---------------------------------------------------------------------------------- crowd


class Crowd:
    """The walkers of ``num_slots`` vehicle slots, at most ``max_people`` per slot, stepped
    together. Arrays (read-only by convention), room frame:

    - ``pos_ne_m`` (N, P, 2): where each walker is (:data:`ABSENT_NE_M` when absent);
    - ``step_ne_m`` (N, P, 2): its displacement over the last :meth:`step` (0 if absent);
    - ``radius_m`` (N, P): its radius (0 when absent);
    - ``present`` (N, P) bool.

    A walker is stepped exactly: it walks on along its path, through as many vertices and
    pauses as the step holds. Most walkers are mid-segment, and those move in one
    vectorised update; only those that reach a vertex or wait are handled one by one.
    """

    def __init__(self, num_slots: int, max_people: int) -> None:
        n, p = int(num_slots), max(1, int(max_people))
        self.num_slots, self.max_people = n, p
        self.pos_ne_m = np.full((n, p, 2), ABSENT_NE_M)
        self.step_ne_m = np.zeros((n, p, 2))
        self.radius_m = np.zeros((n, p))
        self.present = np.zeros((n, p), dtype=bool)
        self._speed = np.zeros((n, p))
        self._wait = np.zeros((n, p))  # seconds still to stand (start delay or a pause)
        self._seg_a = np.zeros((n, p, 2))
        self._seg_dir = np.zeros((n, p, 2))
        self._seg_left = np.zeros((n, p))  # metres to the segment's end
        self._active = np.zeros((n, p), dtype=bool)  # has a route (present or waiting)
        self._legs: list[list[Iterator[_Leg] | None]] = [[None] * p for _ in range(n)]
        self._rest: list[list[list[np.ndarray]]] = [[[] for _ in range(p)] for _ in range(n)]
        self._radius_of = np.zeros((n, p))
        self._start_at: dict[tuple[int, int], np.ndarray] = {}  # where a waiting one appears

    @property
    def any_active(self) -> bool:
        return bool(self._active.any())

    def reset_slot(self, slot: int, walkers: list[Iterator[_Leg]],
                   radii_m: list[float | None] | None = None) -> None:
        """Give ``slot`` these walkers (leg sequences) from time 0; the rest of its columns
        stay empty. Raises ValueError when there are more than ``max_people``."""
        if len(walkers) > self.max_people:
            raise ValueError(f"{len(walkers)} walkers for slot {slot}, at most "
                             f"{self.max_people} (Crowd max_people)")
        s = int(slot)
        self._active[s] = False
        self.present[s] = False
        self.pos_ne_m[s] = ABSENT_NE_M
        self.step_ne_m[s] = 0.0
        self.radius_m[s] = 0.0
        self._seg_left[s] = 0.0
        self._wait[s] = 0.0
        for k in range(self.max_people):
            self._start_at.pop((s, k), None)
            self._legs[s][k] = None
            self._rest[s][k] = []
        for k, legs in enumerate(walkers):
            self._legs[s][k] = legs
            r = None if radii_m is None else radii_m[k]
            self._radius_of[s, k] = PERSON_RADIUS_M if r is None else float(r)
            self._active[s, k] = True
            self._next_leg(s, k)

    def _next_leg(self, s: int, k: int) -> None:
        leg = next(self._legs[s][k])
        self._wait[s, k] += leg.wait_s
        self._speed[s, k] = leg.speed_m_s
        pts = [np.asarray(v, dtype=np.float64) for v in leg.path]
        if not self.present[s, k] and leg.wait_s <= 0.0:
            self._appear(s, k, pts[0])
        elif not self.present[s, k]:
            self._start_at[(s, k)] = pts[0]
        self._rest[s][k] = pts[1:]
        self._seg_a[s, k] = pts[0]
        self._next_segment(s, k)

    def _appear(self, s: int, k: int, p: np.ndarray) -> None:
        self.present[s, k] = True
        self.pos_ne_m[s, k] = p
        self.radius_m[s, k] = self._radius_of[s, k]

    def _next_segment(self, s: int, k: int) -> None:
        """Start the next segment of the walker's current leg (or the next leg)."""
        while True:
            if not self._rest[s][k]:
                self._next_leg(s, k)
                return
            b = self._rest[s][k].pop(0)
            a = self._seg_a[s, k]
            length = float(np.hypot(*(b - a)))
            if length > 1e-9:
                self._seg_dir[s, k] = (b - a) / length
                self._seg_left[s, k] = length
                return
            self._seg_a[s, k] = b

    def step(self, dt_s: float) -> None:
        """Walk every walker on by ``dt_s`` seconds."""
        before = self.pos_ne_m.copy()
        ds = self._speed * dt_s
        simple = self._active & self.present & (self._wait <= 0.0) & (ds < self._seg_left)
        if simple.any():
            self.pos_ne_m[simple] += self._seg_dir[simple] * ds[simple, None]
            self._seg_left[simple] -= ds[simple]
        for s, k in np.argwhere(self._active & ~simple):
            self._walk(int(s), int(k), float(dt_s))
        self.step_ne_m = np.where(self.present[..., None] & (before < ABSENT_NE_M / 2),
                                  self.pos_ne_m - before, 0.0)

    def _walk(self, s: int, k: int, dt: float) -> None:
        """Exact advance of one walker through pauses and vertices."""
        for _ in range(10_000):
            if dt <= 0.0:
                return
            if self._wait[s, k] > 0.0:
                used = min(dt, float(self._wait[s, k]))
                self._wait[s, k] -= used
                dt -= used
                if self._wait[s, k] <= 0.0 and not self.present[s, k]:
                    self._appear(s, k, self._start_at.pop((s, k)))
                continue
            ds = float(self._speed[s, k]) * dt
            left = float(self._seg_left[s, k])
            if ds < left:
                self.pos_ne_m[s, k] += self._seg_dir[s, k] * ds
                self._seg_left[s, k] = left - ds
                return
            self.pos_ne_m[s, k] += self._seg_dir[s, k] * left
            self._seg_a[s, k] = self.pos_ne_m[s, k]
            dt -= left / float(self._speed[s, k])
            self._seg_left[s, k] = 0.0
            self._next_segment(s, k)
        raise RuntimeError("walker step did not converge (zero-length route?)")


# ---------------------------------------------------------------------------------- contacts

AT_FAULT_APPROACH_M_S = 0.1
"""A vehicle that closes on a walker faster than this (m/s, along the line between them at
contact) moved into the walker: the collision is the vehicle's."""


def contacts_with_people(
    vehicle_before_ne_m: np.ndarray, vehicle_after_ne_m: np.ndarray,
    people_before_ne_m: np.ndarray, people_after_ne_m: np.ndarray,
    people_radius_m: np.ndarray, vehicle_radius_m: np.ndarray, dt_s: float,
    escape_clear: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vehicle-walker contacts over one step, both moving in straight lines over it.

    Vehicles (N, 2) before and after, walkers (N, P, 2) before and after, radii (N, P) and
    (N,), all m in the room frame. Returns ``(hit (N,), by_person (N,), gap_m (N,))``:
    ``hit`` where a vehicle disc touched a walker's; ``by_person`` where that contact was
    the walker's doing: at the first contact the vehicle was not closing on the walker
    faster than :data:`AT_FAULT_APPROACH_M_S` and it could not have got away
    (``escape_clear(slots, pos (K, 2), away (K, 2)) -> (K,) bool`` says whether 1 m behind
    it, away from the walker, was free); otherwise the collision is the vehicle's.
    ``gap_m``: the least surface-to-surface distance to any walker over the step (inf
    without walkers; negative on contact).
    """
    vb = np.asarray(vehicle_before_ne_m, dtype=np.float64)
    va = np.asarray(vehicle_after_ne_m, dtype=np.float64)
    pb = np.asarray(people_before_ne_m, dtype=np.float64)
    pa = np.asarray(people_after_ne_m, dtype=np.float64)
    n = vb.shape[0]
    hit = np.zeros(n, dtype=bool)
    by_person = np.zeros(n, dtype=bool)
    gap = np.full(n, np.inf)
    if pb.shape[1] == 0:
        return hit, by_person, gap
    there = (people_radius_m > 0.0) & (np.abs(pb) < ABSENT_NE_M / 2).all(axis=2)
    if not there.any():
        return hit, by_person, gap
    d0 = pb - vb[:, None, :]  # vehicle -> walker at the step's start (N, P, 2)
    dd = (pa - va[:, None, :]) - d0
    a = (dd * dd).sum(axis=2)
    t_min = np.clip(-(d0 * dd).sum(axis=2) / np.maximum(a, 1e-12), 0.0, 1.0)
    closest = np.hypot(*(d0 + dd * t_min[..., None]).transpose(2, 0, 1))
    reach = people_radius_m + np.asarray(vehicle_radius_m, dtype=np.float64)[:, None]
    g = np.where(there, closest - reach, np.inf)
    gap = g.min(axis=1)
    touch = g < 0.0
    hit = touch.any(axis=1)
    if not hit.any():
        return hit, by_person, gap
    # first contact: |d0 + dd t| = reach, the earlier root (t = 0 if already touching)
    b = (d0 * dd).sum(axis=2)
    c = (d0 * d0).sum(axis=2) - reach * reach
    root = np.sqrt(np.maximum(b * b - a * c, 0.0))
    t_c = np.where(c <= 0.0, 0.0, (-b - root) / np.maximum(a, 1e-12))
    t_c = np.where(touch, np.clip(t_c, 0.0, 1.0), np.inf)
    slots = np.flatnonzero(hit)
    first = t_c[slots].argmin(axis=1)
    tc = t_c[slots, first][:, None]
    rel = d0[slots, first] + dd[slots, first] * tc
    normal = rel / np.maximum(np.hypot(*rel.T), 1e-9)[:, None]  # vehicle -> walker
    v_vehicle = (va[slots] - vb[slots]) / dt_s
    closing = (v_vehicle * normal).sum(axis=1)
    where = vb[slots] + (va[slots] - vb[slots]) * tc
    passive = closing <= AT_FAULT_APPROACH_M_S
    if passive.any():
        cornered = ~np.asarray(escape_clear(slots[passive], where[passive], -normal[passive]))
        by_person[slots[passive]] = cornered
    return hit, by_person, gap


def room_to_back_off(geometry: Geometry, pos_ne_m: np.ndarray, away_ne: np.ndarray,
                     vehicle_radius_m: float, distance_m: float = 1.0) -> np.ndarray:
    """Whether a vehicle disc at each of ``pos_ne_m`` (K, 2) could move ``distance_m`` along
    the unit directions ``away_ne`` (K, 2) without touching a wall or obstacle. (K,) bool."""
    pos = np.asarray(pos_ne_m, dtype=np.float64).reshape(-1, 2)
    away = np.asarray(away_ne, dtype=np.float64).reshape(-1, 2)
    steps = np.linspace(0.1, 1.0, 10) * distance_m
    line = pos[:, None, :] + steps[None, :, None] * away[:, None, :]  # (K, 10, 2)
    clear = geometry.clearance(line.reshape(-1, 2)).reshape(len(pos), steps.size)
    return (clear >= vehicle_radius_m).all(axis=1)


class ScenePeople:
    """The walkers of one vehicle's world (the MAVLink simulator, the bridge's virtual
    room): the scenario's hand-drawn ones and random ones at ``density_per_400m2`` drawn
    from ``seed`` (at least 2 m from ``avoid_ne_m``, the vehicle's start), stepped on the
    vehicle's clock. ``crowd`` is a one-slot :class:`Crowd`."""

    def __init__(self, scenario, density_per_400m2: float, seed: int,
                 avoid_ne_m: np.ndarray | None = None) -> None:
        geometry = scenario.geometry
        walkers = scenario_walkers(scenario.people)
        radii: list[float | None] = [p.radius_m for p in scenario.people]
        extra = random_walkers(geometry, density_per_400m2, np.random.default_rng(seed),
                               avoid_ne_m)
        walkers += extra
        radii += [None] * len(extra)
        self.geometry = geometry
        self.count = len(walkers)
        self.crowd = Crowd(1, max(1, self.count))
        self.crowd.reset_slot(0, walkers, radii)
        self._touching = False

    def step(self, dt_s: float) -> None:
        self.crowd.step(dt_s)

    def movers(self) -> tuple[np.ndarray, np.ndarray]:
        """``(centre (1, P, 2), radius (1, P))`` for :func:`simvehicle.lidar.cast`."""
        return self.crowd.pos_ne_m, self.crowd.radius_m

    def contact(self, before_ne_m, after_ne_m, people_before_ne_m: np.ndarray, dt_s: float,
                vehicle_radius_m: float) -> tuple[bool, bool]:
        """(a new contact this step, the walker's doing) for the vehicle's move from
        ``before`` to ``after`` while the walkers moved from ``people_before_ne_m``
        (1, P, 2) to where they are; a contact that goes on is not new."""
        hit, by_person, _ = contacts_with_people(
            np.asarray(before_ne_m, dtype=np.float64).reshape(1, 2),
            np.asarray(after_ne_m, dtype=np.float64).reshape(1, 2), people_before_ne_m,
            self.crowd.pos_ne_m, self.crowd.radius_m, np.array([vehicle_radius_m]), dt_s,
            lambda _s, p, a: room_to_back_off(self.geometry, p, a, vehicle_radius_m))
        new = bool(hit[0]) and not self._touching
        self._touching = bool(hit[0])
        return new, bool(by_person[0])
