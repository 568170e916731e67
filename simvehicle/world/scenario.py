"""Scenarios: a room, its obstacles, candidate start/goal points, and vehicle sizes.

A scenario is plain data (a frozen dataclass). It comes from a TOML file (human-editable,
validated with errors that name the line and the field), from a built-in name
(``empty-room``, ``paper-room``: the curriculum's rooms; ``open``: a 4 km x 4 km area
without obstacles for generic PX4 clients), or from the seeded procedural generator
(:mod:`simvehicle.world.procedural`).

Frames: the room frame, NED horizontal plane in metres; the room is ``[0, size_n_m] x
[0, size_e_m]``, (0, 0) its south-west corner. ``local_origin`` says where the local NED
frame a client sees (LOCAL_POSITION_NED, offboard positions) has its origin: ``"corner"``
(the room frame itself, what training and the runtime use) or ``"spawn"`` (where the
vehicle booted, as PX4 reports it).

TOML layout (every key optional except where noted; unknown keys are errors)::

    name = "my-room"              # required
    description = "..."
    [room]
    size_n_m = 30.0               # room extent north (m)
    size_e_m = 30.0               # room extent east (m)
    altitude_m = 1.5              # flight altitude above ground (m, positive up)
    local_origin = "corner"       # or "spawn": the reported local frame starts at the spawn
    [vehicle]
    radius_m = 0.3                # collision radius (m)
    goal_radius_m = 1.0           # goal reached within this horizontal distance (m)
    point_clearance_m = 1.0       # candidate points keep this much free space around them
    [[box]]                       # any number
    center_n_m = 10.0
    center_e_m = 12.0
    size_n_m = 4.0                # full edge length along the box's own x axis
    size_e_m = 1.0
    yaw_deg = 30.0                # rotation of the box x axis from north, clockwise
    [[cylinder]]
    center_n_m = 20.0
    center_e_m = 20.0
    radius_m = 0.8
    [points]
    ne_m = [[3.0, 3.0], [27.0, 3.0]]   # candidate start/goal points, >= 2, distinct
    people = 4.0                  # random walkers per 400 m^2 of free floor (default 0)
    [[person]]                    # any number: a walker drawn by hand
    route_ne_m = [[5.0, 5.0], [5.0, 20.0]]   # >= 2 waypoints; straight legs clear of walls
    speed_m_s = 1.2               # walking speed (default 1.0)
    start_time_s = 0.0            # absent before (default 0)
    pause_s = 1.0                 # stands this long at each waypoint (default 0)
    radius_m = 0.25               # (default 0.25)
    loop = false                  # true: walks round the route; false: back and forth

Walkers: :mod:`simvehicle.world.people`.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from simvehicle.world.geometry import Box, Cylinder, Geometry
from simvehicle.world.people import Person

BUILTIN_NAMES = ("empty-room", "paper-room", "pillar-forest", "cross-wall", "l-walls", "hall",
                 "open")
LOCAL_ORIGINS = ("corner", "spawn")
SAFEST_POINT_CELLS = 1000
"""safest_point's grid has at most about this many points along each axis."""


class ScenarioError(ValueError):
    """A scenario file or definition is invalid. The message names the file, line and field.

    ``problems`` holds ``(field_path, message)`` pairs, e.g. ``("box[2].size_n_m", ...)``.
    """

    def __init__(self, message: str, problems: list[tuple[str, str]] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or []


@dataclass(frozen=True)
class Scenario:
    """An indoor room for one episode family.

    ``people``: walkers drawn by hand; ``people_per_400m2``: random walkers per 400 m^2 of
    free floor (:mod:`simvehicle.world.people`), both walking in every episode.

    ``points_ne_m`` are candidate start/goal points (P, 2) [north, east]; every episode
    draws two distinct ones. ``point_groups`` (empty, or one integer per point): when
    given, start and goal are drawn from different groups (e.g. the two sides of a door). ``altitude_m`` is the flight altitude above ground (positive
    up; the NED ``z`` of a flying vehicle is ``-altitude_m``).
    """

    name: str
    size_n_m: float = 30.0
    size_e_m: float = 30.0
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    points_ne: tuple[tuple[float, float], ...] = ()
    altitude_m: float = 1.5
    vehicle_radius_m: float = 0.3
    goal_radius_m: float = 1.0
    point_clearance_m: float = 1.0
    description: str = ""
    local_origin: str = "corner"
    point_groups: tuple[int, ...] = ()
    people: tuple[Person, ...] = ()
    people_per_400m2: float = 0.0
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        problems = _validate(self)
        if problems:
            raise ScenarioError(
                f"scenario {self.name!r} ({self.source}) is invalid:\n  "
                + "\n  ".join(f"{path}: {msg}" for path, msg in problems),
                problems,
            )

    @cached_property
    def geometry(self) -> Geometry:
        return Geometry(self.size_n_m, self.size_e_m, self.boxes, self.cylinders)

    @property
    def points_ne_m(self) -> np.ndarray:
        """Candidate points as a (P, 2) float64 array [north, east] in metres."""
        return np.array(self.points_ne, dtype=np.float64).reshape(-1, 2)

    def draw_goals(self, starts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Goal indices (K,) for start indices (K,): uniform over the points of the other
        ``point_groups``; without groups, over every other point (the draw every env has
        always made: one ``rng.integers(0, P - 1)``, shifted past the start)."""
        a = np.asarray(starts, dtype=np.int64).reshape(-1)
        p = len(self.points_ne)
        if not self.point_groups:
            b = rng.integers(0, p - 1, size=a.size)
            return b + (b >= a)
        groups = np.asarray(self.point_groups)
        out = np.empty(a.size, dtype=np.int64)
        for k, start in enumerate(a):
            others = np.flatnonzero(groups != groups[start])
            out[k] = others[rng.integers(0, others.size)]
        return out

    def to_toml(self) -> str:
        """Serialise to the TOML layout :func:`load_scenario` reads (round-trips)."""
        lines = [f"name = {_q(self.name)}"]
        if self.description:
            lines.append(f"description = {_q(self.description)}")
        lines += [
            "",
            "[room]",
            f"size_n_m = {self.size_n_m!r}",
            f"size_e_m = {self.size_e_m!r}",
            f"altitude_m = {self.altitude_m!r}",
            f"local_origin = {_q(self.local_origin)}",
            "",
            "[vehicle]",
            f"radius_m = {self.vehicle_radius_m!r}",
            f"goal_radius_m = {self.goal_radius_m!r}",
            f"point_clearance_m = {self.point_clearance_m!r}",
        ]
        for b in self.boxes:
            lines += [
                "",
                "[[box]]",
                f"center_n_m = {b.center_n_m!r}",
                f"center_e_m = {b.center_e_m!r}",
                f"size_n_m = {b.size_n_m!r}",
                f"size_e_m = {b.size_e_m!r}",
                f"yaw_deg = {math.degrees(b.yaw_rad)!r}",
            ]
        for c in self.cylinders:
            lines += [
                "",
                "[[cylinder]]",
                f"center_n_m = {c.center_n_m!r}",
                f"center_e_m = {c.center_e_m!r}",
                f"radius_m = {c.radius_m!r}",
            ]
        pts = ", ".join(f"[{n!r}, {e!r}]" for n, e in self.points_ne)
        lines += ["", "[points]", f"ne_m = [{pts}]"]
        if self.point_groups:
            lines.append(f"groups = [{', '.join(str(g) for g in self.point_groups)}]")
        if self.people_per_400m2:
            lines.insert(2 if self.description else 1, f"people = {self.people_per_400m2!r}")
        for w in self.people:
            route = ", ".join(f"[{n!r}, {e!r}]" for n, e in w.route_ne_m)
            lines += ["", "[[person]]", f"route_ne_m = [{route}]",
                      f"speed_m_s = {w.speed_m_s!r}", f"start_time_s = {w.start_time_s!r}",
                      f"pause_s = {w.pause_s!r}", f"radius_m = {w.radius_m!r}",
                      f"loop = {'true' if w.loop else 'false'}"]
        lines.append("")
        return "\n".join(lines)


def safest_point(scenario: Scenario, step_m: float = 0.25) -> tuple[float, float]:
    """The free point with the most clearance from walls and obstacles (room frame m), on
    a ``step_m`` grid (coarser where the room is so large that it would hold more than
    :data:`SAFEST_POINT_CELLS` points per axis); among equals the one nearest the room
    centre. A safe default spawn: never a corner."""
    step_m = max(step_m, max(scenario.size_n_m, scenario.size_e_m) / SAFEST_POINT_CELLS)
    n = np.arange(0.0, scenario.size_n_m + 1e-9, step_m)
    e = np.arange(0.0, scenario.size_e_m + 1e-9, step_m)
    grid = np.stack(np.meshgrid(n, e, indexing="ij"), axis=-1).reshape(-1, 2)
    clearance = scenario.geometry.clearance(grid)
    best = clearance.max()
    near = grid[clearance >= best - 1e-9]
    centre = np.array([scenario.size_n_m / 2.0, scenario.size_e_m / 2.0])
    pick = near[np.argmin(np.hypot(*(near - centre).T))]
    return float(pick[0]), float(pick[1])


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _validate(s: Scenario) -> list[tuple[str, str]]:
    """Semantic checks; each problem names its field (``box[2].size_n_m`` etc.)."""
    p: list[tuple[str, str]] = []

    def positive(name: str, v: float) -> None:
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            p.append((name, f"{v!r} must be a positive finite number"))

    positive("room.size_n_m", s.size_n_m)
    positive("room.size_e_m", s.size_e_m)
    positive("room.altitude_m", s.altitude_m)
    positive("vehicle.radius_m", s.vehicle_radius_m)
    positive("vehicle.goal_radius_m", s.goal_radius_m)
    if s.local_origin not in LOCAL_ORIGINS:
        p.append(("room.local_origin", f"{s.local_origin!r} must be one of {LOCAL_ORIGINS}"))
    if not (math.isfinite(s.point_clearance_m) and s.point_clearance_m >= 0):
        p.append(("vehicle.point_clearance_m", f"{s.point_clearance_m!r} must be >= 0"))
    if p:  # sizes broken: further geometric checks would only add noise
        return p
    for i, b in enumerate(s.boxes):
        positive(f"box[{i}].size_n_m", b.size_n_m)
        positive(f"box[{i}].size_e_m", b.size_e_m)
        if b.size_n_m > 0 and b.size_e_m > 0:
            c = b.corners()
            if (c.min(axis=0) < 0).any() or c[:, 0].max() > s.size_n_m or c[:, 1].max() > s.size_e_m:
                p.append((
                    f"box[{i}]",
                    f"centred at ({b.center_n_m}, {b.center_e_m}) reaches outside the "
                    f"room [0, {s.size_n_m}] x [0, {s.size_e_m}]: move it or make it smaller",
                ))
    for i, c in enumerate(s.cylinders):
        positive(f"cylinder[{i}].radius_m", c.radius_m)
        if c.radius_m > 0 and (
            c.center_n_m - c.radius_m < 0
            or c.center_e_m - c.radius_m < 0
            or c.center_n_m + c.radius_m > s.size_n_m
            or c.center_e_m + c.radius_m > s.size_e_m
        ):
            p.append((
                f"cylinder[{i}]",
                f"centred at ({c.center_n_m}, {c.center_e_m}) with radius {c.radius_m} "
                "reaches outside the room",
            ))
    if p:
        return p
    if len(s.points_ne) < 2:
        p.append(("points.ne_m", f"has {len(s.points_ne)} point(s): at least 2 are needed (start and goal)"))
        return p
    if s.point_groups:
        if len(s.point_groups) != len(s.points_ne):
            p.append(("points.groups", f"has {len(s.point_groups)} entries for "
                      f"{len(s.points_ne)} points: give one group per point, or none"))
            return p
        if not all(isinstance(g, int) and not isinstance(g, bool) for g in s.point_groups):
            p.append(("points.groups", "must hold integers"))
            return p
        if len(set(s.point_groups)) < 2:
            p.append(("points.groups", "names a single group: start and goal are drawn from "
                      "different groups, so at least 2 are needed"))
            return p
    pts = np.array(s.points_ne, dtype=np.float64)
    if not np.isfinite(pts).all():
        p.append(("points.ne_m", "contains a non-finite coordinate"))
        return p
    geo = Geometry(s.size_n_m, s.size_e_m, s.boxes, s.cylinders)
    clearance = geo.clearance(pts)
    need = s.vehicle_radius_m + s.point_clearance_m
    for i, (pt, cl) in enumerate(zip(pts, clearance, strict=True)):
        where = f"point {i} ({pt[0]:g}, {pt[1]:g})"
        if cl < 0:
            p.append(("points.ne_m", f"{where} lies inside an obstacle or outside the room"))
        elif cl < need:
            p.append((
                "points.ne_m",
                f"{where} is {cl:.2f} m from the nearest wall/obstacle; it needs >= {need:.2f} m "
                "(vehicle.radius_m + vehicle.point_clearance_m)",
            ))
    if not (math.isfinite(s.people_per_400m2) and 0.0 <= s.people_per_400m2 <= 100.0):
        p.append(("people", f"{s.people_per_400m2!r} must be a density in [0, 100] walkers "
                  "per 400 m^2"))
    for i, w in enumerate(s.people):
        p.extend((f"person[{i}].{f}", m) for f, m in w.problems(geo))
    d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    if s.point_groups:  # only points of different groups are ever start and goal
        g = np.asarray(s.point_groups)
        d = np.where(g[:, None] != g[None, :], d, np.inf)
    i, j = np.nonzero(np.triu(d < 2 * s.goal_radius_m, k=1))
    for a, b in zip(i, j, strict=True):
        p.append((
            "points.ne_m",
            f"points {a} and {b} are {d[a, b]:.2f} m apart: a start would "
            f"already be within the goal radius ({s.goal_radius_m} m) of the goal; keep >= "
            f"{2 * s.goal_radius_m} m",
        ))
    return p


# ---------------------------------------------------------------------------- TOML loading

_TOP_KEYS = {"name", "description", "room", "vehicle", "box", "cylinder", "points", "people",
             "person"}
_TABLE_KEYS = {
    "room": {"size_n_m", "size_e_m", "altitude_m", "local_origin"},
    "vehicle": {"radius_m", "goal_radius_m", "point_clearance_m"},
    "box": {"center_n_m", "center_e_m", "size_n_m", "size_e_m", "yaw_deg"},
    "cylinder": {"center_n_m", "center_e_m", "radius_m"},
    "points": {"ne_m", "groups"},
    "person": {"route_ne_m", "speed_m_s", "start_time_s", "pause_s", "radius_m", "loop"},
}
_REQUIRED = {
    "person": {"route_ne_m"},
    "box": {"center_n_m", "center_e_m", "size_n_m", "size_e_m"},
    "cylinder": {"center_n_m", "center_e_m", "radius_m"},
}


class _Locator:
    """Maps a field path (``box[1].size_n_m``) back to a line of the TOML text."""

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()

    def line_of(self, path: str) -> int | None:
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?(?:\.(\w+))?(?:\[(\d+)\])?", path)
        if not m:
            return None
        table, index, key = m.group(1), m.group(2), m.group(3)
        if key is None and table not in _TABLE_KEYS:  # a top-level key
            return self._find_key(0, len(self.lines), table)
        start, end = self._table_span(table, int(index) if index is not None else None)
        if start is None:
            return None
        if key is None:
            return start + 1
        found = self._find_key(start + 1, end, key)
        return found if found is not None else start + 1

    def _find_key(self, start: int, end: int, key: str) -> int | None:
        pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
        for k in range(start, end):
            if pat.match(self.lines[k]):
                return k + 1
        return None

    def _table_span(self, table: str, index: int | None) -> tuple[int | None, int]:
        header = re.compile(rf"^\s*\[\[?\s*{re.escape(table)}\s*\]\]?\s*(#.*)?$")
        any_header = re.compile(r"^\s*\[")
        hits = [k for k, line in enumerate(self.lines) if header.match(line)]
        n = index or 0
        if n >= len(hits):
            return None, len(self.lines)
        start = hits[n]
        end = next(
            (k for k in range(start + 1, len(self.lines)) if any_header.match(self.lines[k])),
            len(self.lines),
        )
        return start, end


def _where(source: str, loc: _Locator, path: str) -> str:
    line = loc.line_of(path)
    return f"{source}:{line}" if line else source


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML text. Raises :class:`ScenarioError`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    loc = _Locator(text)
    errors: list[str] = []

    def err(path: str, msg: str) -> None:
        errors.append(f"{_where(source, loc, path)}: {path}: {msg}")

    for k in data:
        if k not in _TOP_KEYS:
            err(k, f"unknown key; allowed top-level keys are {sorted(_TOP_KEYS)}")
    if "name" not in data:
        errors.append(f"{source}: name: missing (add e.g. name = \"my-room\")")
    elif not isinstance(data["name"], str) or not data["name"]:
        err("name", "must be a non-empty string")

    def table(name: str) -> dict[str, Any]:
        t = data.get(name, {})
        if not isinstance(t, dict):
            err(name, f"must be a table [{name}]")
            return {}
        for k in t:
            if k not in _TABLE_KEYS[name]:
                err(f"{name}.{k}", f"unknown key; allowed: {sorted(_TABLE_KEYS[name])}")
        return t

    def number(path: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            err(path, f"{v!r} is not a number")
            return math.nan
        return float(v)

    def items(name: str) -> list[dict[str, Any]]:
        t = data.get(name, [])
        if not isinstance(t, list) or not all(isinstance(x, dict) for x in t):
            err(name, f"must be an array of tables written [[{name}]]")
            return []
        for i, x in enumerate(t):
            for k in x:
                if k not in _TABLE_KEYS[name]:
                    err(f"{name}[{i}].{k}", f"unknown key; allowed: {sorted(_TABLE_KEYS[name])}")
            for k in sorted(_REQUIRED[name] - set(x)):
                err(f"{name}[{i}]", f"missing {k}")
        return t

    room, vehicle, pts_t = table("room"), table("vehicle"), table("points")
    kwargs: dict[str, Any] = {}
    for path, key, src in (
        ("room.size_n_m", "size_n_m", room),
        ("room.size_e_m", "size_e_m", room),
        ("room.altitude_m", "altitude_m", room),
        ("vehicle.radius_m", "vehicle_radius_m", vehicle),
        ("vehicle.goal_radius_m", "goal_radius_m", vehicle),
        ("vehicle.point_clearance_m", "point_clearance_m", vehicle),
    ):
        leaf = path.split(".")[1]
        if leaf in src:
            kwargs[key] = number(path, src[leaf])
    if "local_origin" in room:
        if isinstance(room["local_origin"], str):
            kwargs["local_origin"] = room["local_origin"]
        else:
            err("room.local_origin", f"must be one of {LOCAL_ORIGINS} (a string)")
    boxes = []
    for i, b in enumerate(items("box")):
        g = {k: number(f"box[{i}].{k}", b.get(k, 0.0)) for k in _TABLE_KEYS["box"]}
        boxes.append(
            Box(g["center_n_m"], g["center_e_m"], g["size_n_m"], g["size_e_m"],
                math.radians(g["yaw_deg"]))
        )
    cylinders = []
    for i, c in enumerate(items("cylinder")):
        g = {k: number(f"cylinder[{i}].{k}", c.get(k, 0.0)) for k in _TABLE_KEYS["cylinder"]}
        cylinders.append(Cylinder(g["center_n_m"], g["center_e_m"], g["radius_m"]))
    points: list[tuple[float, float]] = []
    raw = pts_t.get("ne_m", [])
    if not isinstance(raw, list):
        err("points.ne_m", "must be a list of [north, east] pairs")
        raw = []
    for i, pt in enumerate(raw):
        if not (isinstance(pt, list) and len(pt) == 2):
            err("points.ne_m", f"entry {i} = {pt!r} is not a [north, east] pair")
            continue
        points.append((number("points.ne_m", pt[0]), number("points.ne_m", pt[1])))
    people = []
    for i, w in enumerate(items("person")):
        route = w.get("route_ne_m", [])
        if not (isinstance(route, list) and all(isinstance(q, list) and len(q) == 2
                                                for q in route)):
            err(f"person[{i}].route_ne_m", "must be a list of [north, east] pairs")
            route = []
        loop = w.get("loop", False)
        if not isinstance(loop, bool):
            err(f"person[{i}].loop", "must be true or false")
            loop = False
        opts = {k: number(f"person[{i}].{k}", w[k])
                for k in ("speed_m_s", "start_time_s", "pause_s", "radius_m") if k in w}
        people.append(Person(tuple((number(f"person[{i}].route_ne_m", q[0]),
                                    number(f"person[{i}].route_ne_m", q[1])) for q in route),
                             loop=loop, **opts))
    if "people" in data:
        kwargs["people_per_400m2"] = number("people", data["people"])
    groups = pts_t.get("groups", [])
    if not (isinstance(groups, list) and all(isinstance(g, int) and not isinstance(g, bool)
                                             for g in groups)):
        err("points.groups", "must be a list of integers, one per point")
        groups = []
    if errors:
        raise ScenarioError(f"{source}: invalid scenario:\n  " + "\n  ".join(errors))
    try:
        return Scenario(
            name=data["name"], description=str(data.get("description", "")),
            boxes=tuple(boxes), cylinders=tuple(cylinders), points_ne=tuple(points),
            point_groups=tuple(groups), people=tuple(people), source=source, **kwargs,
        )
    except ScenarioError as exc:  # semantic problems: attach line numbers
        located = [f"{_where(source, loc, path)}: {path}: {msg}" for path, msg in exc.problems]
        raise ScenarioError(
            f"{source}: invalid scenario:\n  " + "\n  ".join(located), exc.problems
        ) from None


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """A built-in scenario by name, or a TOML file by path. A Scenario passes through."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    s = str(name_or_path)
    if s in BUILTIN_NAMES:
        text = resources.files("simvehicle.world").joinpath(f"scenarios/{s}.toml").read_text()
        return parse_scenario(text, source=f"builtin:{s}")
    path = Path(s)
    if not path.exists():
        raise ScenarioError(
            f"no scenario {s!r}: not a built-in ({', '.join(BUILTIN_NAMES)}) and no such file"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc}") from None
    return parse_scenario(text, source=str(path))
