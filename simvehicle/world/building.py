"""Seeded procedural buildings: many rooms, corridors, traps, pillar forests, shelf halls.

A building is one :class:`~simvehicle.world.scenario.Scenario`: the room rectangle is the
building's outer wall, interior walls and furniture are axis-aligned boxes, pillars are
cylinders. The family comes from the seed, ``FAMILIES[seed % 5]`` (unless the config fixes
one):

- ``seed % 5 == 0`` ``rooms``: a grid of rooms (sides ``room_side_m``) separated by
  ``wall_thickness_m`` walls, a door (``door_width_m``) at a random place in each wall of a
  random spanning tree of the rooms plus extra doors (``extra_door_prob`` per other wall).
- ``1`` ``corridor``: a corridor (``corridor_width_m``) the length of the building with a
  row of rooms on one or both sides, each with a door onto it; some neighbours share a door.
- ``2`` ``traps``: an open room with L- and U-shaped concave traps of walls opening in
  random directions.
- ``3`` ``pillars``: a pillar forest (radii ``pillar_radius_m``) on a jittered grid with
  clearings, every passage >= ``min_passage_m``.
- ``4`` ``hall``: a hall with rows of shelves (long boxes), aisles between them and
  cross-aisles through them.

Sides are drawn from ``size_m`` (pillars and traps from its smaller half, halls from its
larger half). Candidate start/goal points keep ``vehicle_radius_m + point_clearance_m`` of
free space and ``min_point_spacing_m`` between each other, and are spread over the rooms
(round-robin over the family's regions). Every layout is checked on the true map
(:mod:`simvehicle.world.reachability`, ``resolution_m`` grid): all points must lie in one
connected free component for the vehicle radius; a layout that fails is redrawn from the same
generator (deterministic), up to ``max_tries`` layouts, then :class:`ScenarioError` names the
seed and the reason. The same ``(config, seed)`` gives the same building on every machine
(numpy's PCG64 stream, coordinates rounded to the millimetre).

Frame: the room frame (NED horizontal, ``[north, east]`` m, origin at the south-west
corner).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simvehicle.world.geometry import Box, Cylinder, Geometry
from simvehicle.world.reachability import free_grid, reachable, unreachable_points
from simvehicle.world.scenario import Scenario, ScenarioError

FAMILIES = ("rooms", "corridor", "traps", "pillars", "hall")
_EDGE = 1e-6  # walls that touch the outer wall stop this far inside it (validator bounds)

Rect = tuple[float, float, float, float]  # (n0, n1, e0, e1), metres


@dataclass(frozen=True)
class BuildingConfig:
    """Settings of a procedural building. Metres; pairs are inclusive ``(low, high)``
    ranges. ``family`` None: chosen by the seed (module docstring)."""

    family: str | None = None
    size_m: tuple[float, float] = (20.0, 60.0)
    wall_thickness_m: float = 0.2
    door_width_m: tuple[float, float] = (0.9, 2.0)
    room_side_m: tuple[float, float] = (5.0, 12.0)
    extra_door_prob: float = 0.3
    corridor_width_m: tuple[float, float] = (1.5, 2.5)
    pillar_radius_m: tuple[float, float] = (0.15, 0.5)
    min_passage_m: float = 0.9
    num_points: int = 16
    min_point_spacing_m: float = 4.0
    altitude_m: float = 1.5
    vehicle_radius_m: float = 0.3
    goal_radius_m: float = 1.0
    point_clearance_m: float = 1.0
    resolution_m: float = 0.1
    max_tries: int = 10

    def __post_init__(self) -> None:
        problems = []
        if self.family is not None and self.family not in FAMILIES:
            problems.append(f"family={self.family!r} must be None or one of {FAMILIES}")
        for name in ("size_m", "door_width_m", "room_side_m", "corridor_width_m",
                     "pillar_radius_m"):
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi and math.isfinite(hi)):
                problems.append(f"{name}={(lo, hi)} must be a range 0 < low <= high")
        if not problems:
            diameter = 2 * self.vehicle_radius_m
            if self.size_m[0] < 10.0 or self.size_m[1] > 200.0:
                problems.append(f"size_m={self.size_m} must lie within 10..200 m")
            if self.door_width_m[0] <= diameter or self.min_passage_m <= diameter:
                problems.append(
                    f"door_width_m low {self.door_width_m[0]} and min_passage_m "
                    f"{self.min_passage_m} must exceed the vehicle diameter {diameter}")
            if self.corridor_width_m[0] <= diameter:
                problems.append(f"corridor_width_m={self.corridor_width_m} must exceed the "
                                f"vehicle diameter {diameter}")
            if self.room_side_m[0] < 2 * (self.vehicle_radius_m + self.point_clearance_m) + 1:
                problems.append(f"room_side_m={self.room_side_m}: rooms this small cannot "
                                "hold a candidate point")
            gap = min(self.door_width_m[0], self.min_passage_m) - diameter
            if not 0 < self.resolution_m <= gap / 2:
                problems.append(f"resolution_m={self.resolution_m} must be > 0 and <= {gap / 2:g} "
                                "(half the narrowest passage's spare width) or doors may close")
        if not 0 <= self.extra_door_prob <= 1:
            problems.append(f"extra_door_prob={self.extra_door_prob} must lie in [0, 1]")
        if not 0 < self.wall_thickness_m <= 1:
            problems.append(f"wall_thickness_m={self.wall_thickness_m} must lie in (0, 1]")
        if self.num_points < 2:
            problems.append(f"num_points={self.num_points} must be >= 2 (start and goal)")
        if self.max_tries < 1:
            problems.append(f"max_tries={self.max_tries} must be >= 1")
        if self.min_point_spacing_m < 2 * self.goal_radius_m:
            problems.append(f"min_point_spacing_m={self.min_point_spacing_m} must be >= "
                            f"2 * goal_radius_m = {2 * self.goal_radius_m}")
        if problems:
            raise ValueError("BuildingConfig: " + "; ".join(problems))


def family_of(seed: int, config: BuildingConfig = BuildingConfig()) -> str:
    """The family a seed draws: ``config.family`` or ``FAMILIES[seed % 5]``."""
    return config.family or FAMILIES[seed % len(FAMILIES)]


_DESCRIPTION_PREFIX = "procedural building ("


def layout_kind(scenario: Scenario) -> str:
    """What kind of layout a scenario is, for per-kind figures: ``building/<family>`` for a
    generated building (its family), ``procedural`` for a generated room, else the
    scenario's name."""
    d = scenario.description
    if d.startswith(_DESCRIPTION_PREFIX):
        family = d[len(_DESCRIPTION_PREFIX):].split(")", 1)[0]
        if family in FAMILIES:
            return f"building/{family}"
    if d.startswith("procedural room"):
        return "procedural"
    return scenario.name


@dataclass
class _Layout:
    size_n_m: float
    size_e_m: float
    boxes: list[Box]
    cylinders: list[Cylinder]
    regions: list[Rect]  # where points should be spread: rooms, corridor, areas


def generate_building(seed: int, config: BuildingConfig = BuildingConfig(),
                      name: str | None = None) -> Scenario:
    """A building drawn from ``config`` with ``seed`` (module docstring). Raises
    ScenarioError if no connected layout with the points is found in ``max_tries`` draws."""
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"building seed {seed!r} must be an integer >= 0")
    c = config
    family = family_of(seed, c)
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    why = ""
    for _ in range(c.max_tries):
        lay = _DRAW[family](rng, c)
        geo = Geometry(lay.size_n_m, lay.size_e_m, tuple(lay.boxes), tuple(lay.cylinders))
        points = _draw_points(c, geo, lay.regions, rng)
        if points is None:
            why = f"fewer than {c.num_points} candidate points fit"
            continue
        grid = free_grid(geo, c.vehicle_radius_m, c.resolution_m)
        if not reachable(grid, points):
            bad = unreachable_points(grid, points)
            why = f"points {bad} are not connected to the others"
            continue
        return Scenario(
            name=name or f"building-{seed}",
            description=f"{_DESCRIPTION_PREFIX}{family}), seed {seed}",
            size_n_m=lay.size_n_m, size_e_m=lay.size_e_m,
            boxes=tuple(lay.boxes), cylinders=tuple(lay.cylinders),
            points_ne=tuple((float(n), float(e)) for n, e in points),
            altitude_m=c.altitude_m, vehicle_radius_m=c.vehicle_radius_m,
            goal_radius_m=c.goal_radius_m, point_clearance_m=c.point_clearance_m,
            source=f"procedural-building:seed={seed}",
        )
    raise ScenarioError(
        f"procedural building (seed {seed}, {family}): no valid layout in {c.max_tries} "
        f"draws; the last failed because {why}. Use fewer points, less spacing or larger "
        "rooms")


# -------------------------------------------------------------------- helpers


def _r(x: float) -> float:
    return round(float(x), 3)


def _rect_box(n0: float, n1: float, e0: float, e1: float, size_n: float,
              size_e: float) -> Box:
    """An axis-aligned box over [n0, n1] x [e0, e1], kept just inside the outer wall."""
    n0, n1 = max(_r(n0), _EDGE), min(_r(n1), size_n - _EDGE)
    e0, e1 = max(_r(e0), _EDGE), min(_r(e1), size_e - _EDGE)
    return Box((n0 + n1) / 2, (e0 + e1) / 2, n1 - n0, e1 - e0)


def _splits(rng: np.random.Generator, length: float, side: tuple[float, float]) -> list[float]:
    """Cut [0, length] into parts of about ``side`` (jittered); returns the cut positions
    including 0 and length."""
    count = max(1, round(length / rng.uniform(*side)))
    cuts = np.linspace(0.0, length, count + 1)
    part = length / count
    jitter = rng.uniform(-0.15, 0.15, count - 1) * part
    cuts[1:-1] += jitter
    return [_r(x) for x in cuts]


def _wall_with_doors(rng: np.random.Generator, c: BuildingConfig, along: tuple[float, float],
                     across: float, doors: int, vertical: bool, size: tuple[float, float],
                     margin: float) -> list[Box]:
    """A wall along [a0, a1] at ``across`` with ``doors`` door gaps (each >= margin from
    the wall's ends). ``vertical``: the wall runs north-south (constant east)."""
    a0, a1 = along
    half = c.wall_thickness_m / 2
    gaps: list[tuple[float, float]] = []
    for _ in range(doors):
        width = rng.uniform(*c.door_width_m)
        lo, hi = a0 + margin, a1 - margin - width
        if hi <= lo:
            width, lo, hi = min(width, a1 - a0 - 2 * margin), a0 + margin, a0 + margin
        start = rng.uniform(lo, hi) if hi > lo else lo
        gaps.append((start, start + width))
    gaps.sort()
    pieces, cur = [], a0
    for g0, g1 in gaps:
        if g0 > cur:
            pieces.append((cur, g0))
        cur = max(cur, g1)
    if a1 > cur:
        pieces.append((cur, a1))
    out = []
    for p0, p1 in pieces:
        if p1 - p0 < 1e-3:
            continue
        if vertical:
            out.append(_rect_box(p0, p1, across - half, across + half, *size))
        else:
            out.append(_rect_box(across - half, across + half, p0, p1, *size))
    return out


# -------------------------------------------------------------------- families


def _rooms(rng: np.random.Generator, c: BuildingConfig) -> _Layout:
    sn, se = (_r(rng.uniform(*c.size_m)) for _ in range(2))
    cn, ce = _splits(rng, sn, c.room_side_m), _splits(rng, se, c.room_side_m)
    rows, cols = len(cn) - 1, len(ce) - 1
    # Shared walls: ("v", i, j) between rooms (i, j) and (i, j+1); ("h", i, j) between
    # (i, j) and (i+1, j).
    edges = [("v", i, j) for i in range(rows) for j in range(cols - 1)]
    edges += [("h", i, j) for i in range(rows - 1) for j in range(cols)]
    order = rng.permutation(len(edges))
    parent = list(range(rows * cols))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    doors = {}
    for k in order:  # random spanning tree (Kruskal on a shuffled edge list)
        kind, i, j = edges[k]
        a, b = i * cols + j, (i * cols + j + 1) if kind == "v" else ((i + 1) * cols + j)
        ra, rb = find(a), find(b)
        tree = ra != rb
        if tree:
            parent[ra] = rb
        doors[edges[k]] = 1 if tree or rng.random() < c.extra_door_prob else 0
    margin = c.wall_thickness_m / 2 + c.vehicle_radius_m + 0.1
    boxes = []
    for kind, i, j in edges:
        if kind == "v":
            boxes += _wall_with_doors(rng, c, (cn[i], cn[i + 1]), ce[j + 1],
                                      doors[(kind, i, j)], True, (sn, se), margin)
        else:
            boxes += _wall_with_doors(rng, c, (ce[j], ce[j + 1]), cn[i + 1],
                                      doors[(kind, i, j)], False, (sn, se), margin)
    regions = [(cn[i], cn[i + 1], ce[j], ce[j + 1]) for i in range(rows) for j in range(cols)]
    return _Layout(sn, se, boxes, [], regions)


def _corridor(rng: np.random.Generator, c: BuildingConfig) -> _Layout:
    length = _r(rng.uniform(*c.size_m))
    width = rng.uniform(*c.corridor_width_m)
    two_sided = rng.random() < 0.6
    depth = [rng.uniform(c.room_side_m[0], 1.5 * c.room_side_m[1]) for _ in range(2)]
    if not two_sided:
        depth[1] = 0.0
    across = _r(max(c.size_m[0], depth[0] + width + depth[1]))
    if two_sided:  # spare across-width goes to the rooms, the corridor stays narrow
        spare = across - (depth[0] + width + depth[1])
        depth = [depth[0] + spare / 2, depth[1] + spare / 2]
    else:
        depth[0] = across - width
    c0, c1 = _r(depth[0]), _r(depth[0] + width)  # corridor between these (across axis)
    north = rng.random() < 0.5  # corridor runs north-south (across = east) or east-west
    size = (length, across) if north else (across, length)
    margin = c.wall_thickness_m / 2 + c.vehicle_radius_m + 0.1
    boxes: list[Box] = []
    regions: list[Rect] = []

    def wall(along: tuple[float, float], at: float, doors: int, along_axis: bool) -> list[Box]:
        # along_axis: the wall runs along the corridor; else across it.
        vertical = along_axis == north
        return _wall_with_doors(rng, c, along, at, doors, vertical, size, margin)

    def region(a0: float, a1: float, b0: float, b1: float) -> Rect:
        return (a0, a1, b0, b1) if north else (b0, b1, a0, a1)

    sides = [(0.0, c0, c0)] + ([(c1, across, c1)] if two_sided else [])
    for lo, hi, at in sides:
        cuts = _splits(rng, length, c.room_side_m)
        for k in range(len(cuts) - 1):
            boxes += wall((cuts[k], cuts[k + 1]), at, 1, True)
            regions.append(region(cuts[k], cuts[k + 1], lo, hi))
            if k + 1 < len(cuts) - 1:  # wall to the next room, sometimes with a door
                extra = 1 if rng.random() < c.extra_door_prob else 0
                boxes += wall((lo, hi), cuts[k + 1], extra, False)
    regions.append(region(0.0, length, c0, c1))
    return _Layout(size[0], size[1], boxes, [], regions)


def _traps(rng: np.random.Generator, c: BuildingConfig) -> _Layout:
    mid = (c.size_m[0] + c.size_m[1]) / 2
    sn, se = (_r(rng.uniform(c.size_m[0], mid)) for _ in range(2))
    t = max(c.wall_thickness_m, 0.2)
    keep_out = max(1.5, c.min_passage_m)  # free space around each trap's footprint
    want = int(rng.integers(max(2, int(sn * se / 120)), max(3, int(sn * se / 60)) + 1))
    placed: list[Rect] = []
    boxes: list[Box] = []
    for _ in range(want * 20):
        if len(placed) == want:
            break
        w, d = rng.uniform(2.5, 6.0), rng.uniform(2.5, 6.0)  # footprint along n, e
        n0, e0 = rng.uniform(keep_out, sn - keep_out - w), rng.uniform(keep_out, se - keep_out - d)
        if sn - keep_out - w <= keep_out or se - keep_out - d <= keep_out:
            continue
        rect = (n0, n0 + w, e0, e0 + d)
        if any(rect[0] < q[1] + keep_out and q[0] < rect[1] + keep_out
               and rect[2] < q[3] + keep_out and q[2] < rect[3] + keep_out for q in placed):
            continue
        placed.append(rect)
        boxes += _trap_walls(rng, rect, t, (sn, se))
    regions = _grid_regions(sn, se, 4)
    return _Layout(sn, se, boxes, [], regions)


def _trap_walls(rng: np.random.Generator, rect: Rect, t: float,
                size: tuple[float, float]) -> list[Box]:
    """An L (two sides) or U (three sides) of walls on ``rect``'s outline; the open side(s)
    face a random direction."""
    n0, n1, e0, e1 = rect
    sides = {
        "s": (n0, n0 + t, e0, e1), "n": (n1 - t, n1, e0, e1),
        "w": (n0, n1, e0, e0 + t), "e": (n0, n1, e1 - t, e1),
    }
    if rng.random() < 0.5:  # U: open on one side
        open_side = ("s", "n", "w", "e")[int(rng.integers(4))]
        used = [k for k in sides if k != open_side]
    else:  # L: two adjacent sides
        corner = int(rng.integers(4))
        used = [("s", "w"), ("w", "n"), ("n", "e"), ("e", "s")][corner]
    return [_rect_box(*sides[k], *size) for k in used]


def _pillars(rng: np.random.Generator, c: BuildingConfig) -> _Layout:
    mid = (c.size_m[0] + c.size_m[1]) / 2
    sn, se = (_r(rng.uniform(c.size_m[0], mid)) for _ in range(2))
    r_lo, r_hi = c.pillar_radius_m
    spacing = rng.uniform(max(2.0, 2 * r_hi + c.min_passage_m + 0.1), 3.2)
    # Neighbours on the grid stay >= min_passage apart: the jitter takes only the spare.
    jitter = max(0.0, (spacing - 2 * r_hi - c.min_passage_m) / 2)
    border = r_hi + c.min_passage_m + 0.2
    gn = np.arange(border + spacing / 2, sn - border, spacing)
    ge = np.arange(border + spacing / 2, se - border, spacing)
    cyl = []
    for n in gn:
        for e in ge:
            if rng.random() < 0.2:  # a clearing
                continue
            dn, de = rng.uniform(-jitter, jitter, 2)
            cyl.append(Cylinder(_r(n + dn), _r(e + de), _r(rng.uniform(r_lo, r_hi))))
    return _Layout(sn, se, [], cyl, _grid_regions(sn, se, 4))


def _hall(rng: np.random.Generator, c: BuildingConfig) -> _Layout:
    mid = (c.size_m[0] + c.size_m[1]) / 2
    sn, se = (_r(rng.uniform(mid, c.size_m[1])) for _ in range(2))
    north = rng.random() < 0.5  # shelf rows run north-south (else east-west)
    length, across = (sn, se) if north else (se, sn)
    margin = rng.uniform(3.0, 5.0)  # free band along the outer walls
    cross = rng.uniform(2.8, 4.0)  # cross-aisle width
    depth = rng.uniform(0.8, 1.5)
    runs = []  # shelf runs along the rows, the same for every row: cross-aisles line up
    a = margin
    while a + 2.0 < length - margin:
        b = min(a + rng.uniform(8.0, 15.0), length - margin)
        runs.append((a, b))
        a = b + cross
    boxes: list[Box] = []
    pos = margin
    while pos + depth <= across - margin:
        for a, b in runs:
            rect = (a, b, pos, pos + depth) if north else (pos, pos + depth, a, b)
            boxes.append(_rect_box(*rect, sn, se))
        pos += depth + rng.uniform(max(1.5, c.min_passage_m), 3.0)
    return _Layout(sn, se, boxes, [], _grid_regions(sn, se, 4))


def _grid_regions(sn: float, se: float, k: int) -> list[Rect]:
    cn, ce = np.linspace(0, sn, k + 1), np.linspace(0, se, k + 1)
    return [(cn[i], cn[i + 1], ce[j], ce[j + 1]) for i in range(k) for j in range(k)]


_DRAW = {"rooms": _rooms, "corridor": _corridor, "traps": _traps, "pillars": _pillars,
         "hall": _hall}


# -------------------------------------------------------------------- points


def _draw_points(c: BuildingConfig, geo: Geometry, regions: list[Rect],
                 rng: np.random.Generator) -> np.ndarray | None:
    """``num_points`` free points, spread round-robin over ``regions`` (rooms first), or
    None when they do not fit."""
    need = c.vehicle_radius_m + c.point_clearance_m
    cand = rng.uniform([0.0, 0.0], [geo.size_n_m, geo.size_e_m], size=(4096, 2))
    cand = np.round(cand, 3)
    cand = cand[geo.clearance(cand) >= need + 1e-3]
    reg = np.array(regions, dtype=np.float64).reshape(-1, 4)
    inside = ((cand[:, None, 0] >= reg[None, :, 0]) & (cand[:, None, 0] < reg[None, :, 1])
              & (cand[:, None, 1] >= reg[None, :, 2]) & (cand[:, None, 1] < reg[None, :, 3]))
    owner = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
    pools = [list(cand[owner == k]) for k in rng.permutation(len(reg))]
    pools.append(list(cand[owner == -1]))
    chosen: list[np.ndarray] = []
    progress = True
    while progress and len(chosen) < c.num_points:
        progress = False
        for pool in pools:
            while pool:
                p = pool.pop()
                if all(math.hypot(*(p - q)) >= c.min_point_spacing_m for q in chosen):
                    chosen.append(p)
                    progress = True
                    break
            if len(chosen) == c.num_points:
                return np.array(chosen)
    return None
