"""Flight-log records -> Foxglove messages (the SDK's schemas), one pure function per topic.

Input: the records the runtime writes to ``flight.jsonl`` (:mod:`autonomy.runtime`): decision
records (``t_s``, ``estimate``, ``scan``, ``planner``, setpoints, ``interventions``) and
event records (``event``), plus map states and a layout drawing. Output: messages of the
Foxglove SDK, each with its topic and time stamp on the VEHICLE clock (``t_s``, the
autopilot's ``time_boot_ms`` as the runtime reads it), so that a viewer shows the flight in
its own time, whatever the wall clock did.

Frames (right-handed; the SDK's FrameTransform, parent -> child):

* ``map``: the viewer's fixed frame, x east, y north, z up (ENU), origin = the local origin.
* ``local_ned``: PX4's local frame, x north, y east, z down; ``map`` -> ``local_ned`` is the
  constant rotation of 180 deg about (1, 1, 0) / sqrt 2. Positions, the map, the plan, the
  goals and the layout are drawn in it.
* ``base_link``: the body, x forward, y right, z down (FRD), at the estimated position and
  yaw (yaw about ``local_ned`` z, so clockwise from north seen from above). The scan is in it:
  a LaserScan angle turns about FRD z, i.e. clockwise from forward seen from above, exactly
  OBSTACLE_DISTANCE's angles.
* ``vehicle_enu``: at the vehicle, axes of ``map`` (a viewer follows it without turning or
  turning upside down with the body).

The flight is planar (the estimator is): everything lies at z = 0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    Grid,
    LaserScan,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

from autonomy.navigation import decode_map

FRAME_MAP = "map"
FRAME_NED = "local_ned"
FRAME_BODY = "base_link"
FRAME_FOLLOW = "vehicle_enu"
MAP_DEPTH_M = 0.05
"""The map is drawn this far below the flight plane (``local_ned`` z down), so the scan's
points and the plan lie on top of it."""

UNKNOWN_CM = 65535
"""OBSTACLE_DISTANCE: no reading in this sector (MAVLink UINT16_MAX)."""

OCCUPANCY_FREE, OCCUPANCY_UNKNOWN, OCCUPANCY_OCCUPIED = 0, 50, 100
"""Grid cell values (int8 ``occupancy``): free, unknown, occupied as a grey scale, so that a
viewer's two-colour gradient (white at 0 -> black at 100) shows unknown space grey."""

VEHICLE_RADIUS_M = 0.3

_S = math.sqrt(0.5)
NED_IN_MAP = Quaternion(x=_S, y=_S, z=0.0, w=0.0)
"""Rotation of ``local_ned`` in ``map`` (ENU): x north -> y, y east -> x, z down -> -z."""

_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def stamp(t_s: float) -> Timestamp:
    """A vehicle-clock time (s) as the schemas' Timestamp."""
    ns = int(round(max(t_s, 0.0) * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def yaw_quaternion(yaw_rad: float) -> Quaternion:
    """Rotation about z by ``yaw_rad`` (in ``local_ned``: clockwise from north, from above)."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


def _pose(n_m: float, e_m: float, yaw_rad: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(n_m), y=float(e_m), z=0.0),
                orientation=yaw_quaternion(yaw_rad) if yaw_rad else _IDENTITY)


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


def frames(t_s: float, estimate: dict[str, Any] | None) -> FrameTransforms:
    """``map`` -> ``local_ned`` always; ``local_ned`` -> ``base_link`` and ``map`` ->
    ``vehicle_enu`` with an estimate."""
    ts = stamp(t_s)
    out = [FrameTransform(timestamp=ts, parent_frame_id=FRAME_MAP, child_frame_id=FRAME_NED,
                          translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=NED_IN_MAP)]
    if estimate is not None:
        out.append(FrameTransform(
            timestamp=ts, parent_frame_id=FRAME_NED, child_frame_id=FRAME_BODY,
            translation=Vector3(x=float(estimate["north_m"]), y=float(estimate["east_m"]), z=0.0),
            rotation=yaw_quaternion(float(estimate["yaw_rad"]))))
        out.append(FrameTransform(
            timestamp=ts, parent_frame_id=FRAME_MAP, child_frame_id=FRAME_FOLLOW,
            translation=Vector3(x=float(estimate["east_m"]), y=float(estimate["north_m"]),
                                z=0.0), rotation=_IDENTITY))
    return FrameTransforms(transforms=out)


def scan_ranges_m(scan: dict[str, Any]) -> list[float]:
    """OBSTACLE_DISTANCE distances (cm) as ranges (m): UINT16_MAX (no reading) -> NaN,
    beyond ``max_distance_cm`` (nothing within range) -> +inf."""
    d = np.asarray(scan["distances_cm"], dtype=np.float64)
    r = d / 100.0
    r[d > float(scan["max_distance_cm"])] = math.inf
    r[d == UNKNOWN_CM] = math.nan
    return r.tolist()


def laser_scan(scan: dict[str, Any]) -> LaserScan:
    """The decision's scan (a record's ``scan``: ``t_s``, ``distances_cm``, ``increment_deg``,
    ``angle_offset_deg``, ``max_distance_cm``) in ``base_link``, stamped at its own time."""
    n = len(scan["distances_cm"])
    start = math.radians(float(scan["angle_offset_deg"]))
    end = start + math.radians(float(scan["increment_deg"])) * max(n - 1, 0)
    return LaserScan(timestamp=stamp(float(scan["t_s"])), frame_id=FRAME_BODY, pose=_pose(0, 0),
                     start_angle=start, end_angle=end, ranges=scan_ranges_m(scan))


def occupancy_cells(log_odds: np.ndarray, free_below: float, occupied_above: float
                    ) -> np.ndarray:
    """int8 cells (rows north, columns east) of a log-odds grid: 0 free, 50 unknown, 100
    occupied."""
    cells = np.full(log_odds.shape, OCCUPANCY_UNKNOWN, dtype=np.int8)
    cells[log_odds < free_below] = OCCUPANCY_FREE
    cells[log_odds > occupied_above] = OCCUPANCY_OCCUPIED
    return cells


def snapshot_cells(snapshot: dict[str, Any]) -> np.ndarray:
    """The cells of a flight log's ``planner map`` snapshot as :func:`occupancy_cells` gives
    them (its -1 unknown / 0 free / 1 occupied)."""
    raw = decode_map(snapshot)
    cells = np.full(raw.shape, OCCUPANCY_UNKNOWN, dtype=np.int8)
    cells[raw == 0] = OCCUPANCY_FREE
    cells[raw == 1] = OCCUPANCY_OCCUPIED
    return cells


def grid(t_s: float, cells: np.ndarray, origin_ne_m, resolution_m: float) -> Grid:
    """The online map in ``local_ned``: cell (i north, j east) covers [origin + i * res, ...).
    The Grid's columns run along its frame's x (north) and its rows along y (east), so the
    data are the cells transposed, one int8 ``occupancy`` per cell."""
    data = np.ascontiguousarray(np.asarray(cells, dtype=np.int8).T)
    rows, cols = data.shape
    return Grid(timestamp=stamp(t_s), frame_id=FRAME_NED,
                pose=Pose(position=Vector3(x=float(origin_ne_m[0]), y=float(origin_ne_m[1]),
                                           z=MAP_DEPTH_M), orientation=_IDENTITY),
                column_count=cols, cell_size=Vector2(x=resolution_m, y=resolution_m),
                row_stride=cols, cell_stride=1,
                fields=[PackedElementField(name="occupancy", offset=0,
                                           type=PackedElementFieldNumericType.Int8)],
                data=data.tobytes())


def _points(ne: list) -> list[Point3]:
    return [Point3(x=float(p[0]), y=float(p[1]), z=0.0) for p in ne]


def plan(t_s: float, path_ne_m: list | None, subgoal_ne_m: list | None, goals_ne_m: list,
         goal_index: int) -> SceneUpdate:
    """The planned path (line), the subgoal the policy flies to (sphere) and the goals
    (the current one green, the others grey) in ``local_ned``."""
    ts = stamp(t_s)
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.06,
                           points=_points(path_ne_m), color=_rgba(0.1, 0.5, 1.0))] \
        if path_ne_m else []
    spheres = [SpherePrimitive(pose=_pose(*subgoal_ne_m), size=Vector3(x=0.3, y=0.3, z=0.3),
                               color=_rgba(1.0, 0.6, 0.0))] if subgoal_ne_m is not None else []
    goal_spheres = [SpherePrimitive(pose=_pose(*g), size=Vector3(x=0.6, y=0.6, z=0.6),
                                    color=_rgba(0.1, 0.8, 0.2) if k == goal_index
                                    else _rgba(0.6, 0.6, 0.6, 0.6))
                    for k, g in enumerate(goals_ne_m)]
    return SceneUpdate(entities=[
        SceneEntity(timestamp=ts, frame_id=FRAME_NED, id="path", lines=lines, spheres=spheres),
        SceneEntity(timestamp=ts, frame_id=FRAME_NED, id="goals", spheres=goal_spheres),
    ])


def vehicle(t_s: float, estimate: dict[str, Any], sent_frd: tuple[float, float, float],
            radius_m: float = VEHICLE_RADIUS_M) -> SceneUpdate:
    """The vehicle in ``base_link`` (a disc of its radius and the velocity sent, as an arrow
    of 1 m per m/s), and the estimate's position uncertainty in ``local_ned`` (a disc of
    radius 2 sigma)."""
    ts = stamp(t_s)
    fwd, right, _ = sent_frd
    speed = math.hypot(fwd, right)
    arrows = [ArrowPrimitive(pose=_pose(0.0, 0.0, math.atan2(right, fwd)), shaft_length=speed,
                             shaft_diameter=0.05, head_length=0.15, head_diameter=0.12,
                             color=_rgba(1.0, 0.2, 0.2))] if speed > 1e-3 else []
    sigma = float(estimate.get("sigma_position_m") or 0.0)
    return SceneUpdate(entities=[
        SceneEntity(timestamp=ts, frame_id=FRAME_BODY, id="vehicle", arrows=arrows,
                    cylinders=[CylinderPrimitive(pose=_pose(0, 0),
                                                 size=Vector3(x=2 * radius_m, y=2 * radius_m,
                                                              z=0.1),
                                                 bottom_scale=1.0, top_scale=1.0,
                                                 color=_rgba(0.9, 0.9, 0.2, 0.8))]),
        SceneEntity(timestamp=ts, frame_id=FRAME_NED, id="sigma", cylinders=[CylinderPrimitive(
            pose=_pose(float(estimate["north_m"]), float(estimate["east_m"])),
            size=Vector3(x=4 * sigma, y=4 * sigma, z=0.02), bottom_scale=1.0, top_scale=1.0,
            color=_rgba(0.2, 0.6, 1.0, 0.35))]),
    ])


def shield_marker(t_s: float, interventions: list[str], lifetime_s: float = 1.0
                  ) -> SceneUpdate:
    """A label over the vehicle naming the shield's interventions, shown ``lifetime_s`` (the
    reasons, long sentences, are in the ``/shield`` log)."""
    text = ", ".join(interventions)
    return SceneUpdate(entities=[SceneEntity(
        timestamp=stamp(t_s), frame_id=FRAME_BODY, id="shield",
        lifetime=Duration(sec=int(lifetime_s), nsec=int((lifetime_s % 1) * 1e9)),
        texts=[TextPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=-0.8),
                                       orientation=_IDENTITY),
                             billboard=True, font_size=14.0, scale_invariant=True,
                             color=_rgba(1.0, 0.3, 0.3), text=text)])])


def log(t_s: float, text: str, level: str = "info", name: str = "uavnav") -> Log:
    lv = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}[level]
    return Log(timestamp=stamp(t_s), level=lv, message=text, name=name)


def layout_scene(t_s: float, layout: dict[str, Any]) -> SceneUpdate:
    """A drawing of the floor in ``local_ned``: ``size_ne_m`` [N, E] (the room's outline,
    from the origin), ``boxes`` [[centre N, centre E, size N, size E, yaw deg], ...] (yaw
    clockwise from north) and ``cylinders`` [[centre N, centre E, radius], ...], metres."""
    ts = stamp(t_s)
    grey = _rgba(0.55, 0.55, 0.6, 0.9)
    cubes = [CubePrimitive(pose=_pose(b[0], b[1], math.radians(b[4] if len(b) > 4 else 0.0)),
                           size=Vector3(x=float(b[2]), y=float(b[3]), z=1.0), color=grey)
             for b in layout.get("boxes", [])]
    cylinders = [CylinderPrimitive(pose=_pose(c[0], c[1]),
                                   size=Vector3(x=2 * float(c[2]), y=2 * float(c[2]), z=1.0),
                                   bottom_scale=1.0, top_scale=1.0, color=grey)
                 for c in layout.get("cylinders", [])]
    lines = []
    if layout.get("size_ne_m"):
        n, e = (float(v) for v in layout["size_ne_m"])
        lines.append(LinePrimitive(type=LinePrimitiveLineType.LineLoop, thickness=0.1,
                                   points=_points([[0, 0], [n, 0], [n, e], [0, e]]),
                                   color=grey))
    return SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id=FRAME_NED, id="layout",
                                             cubes=cubes, cylinders=cylinders, lines=lines)])
