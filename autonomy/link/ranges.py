"""Range data from several sources, merged into the one OBSTACLE_DISTANCE the runtime reads.

A vehicle may carry more than one range source: the autopilot's own distance sensors, a
lidar on a companion computer (component 196 = obstacle avoidance), a depth camera. Each
source — one (system, component) for OBSTACLE_DISTANCE, one (system, component, sensor id)
for DISTANCE_SENSOR — is kept apart with its newest message. After every new message the
merged scan is rebuilt the way PX4's CollisionPrevention builds ``_obstacle_map_body_frame``
(src/lib/collision_prevention/CollisionPrevention.cpp: ``_updateObstacleMap``,
``_addObstacleSensorData``, ``_enterData``, ``_updateObstacleData``):

* the sources enter in the order their newest messages arrived, so per sector the newest
  reading wins, subject to PX4's ``_enterData`` rule: an in-range reading replaces a sector
  holding an in-range reading from a sensor of the same or longer range, or a sector holding
  an out-of-range ("free") reading; a free reading replaces a free sector if its sensor
  reaches at least as far, or an in-range reading of a sensor of the same range;
* unknown elements (UINT16_MAX) never enter; a source older than :data:`STALE_S` (PX4's
  RANGE_STREAM_TIMEOUT_US, 500 ms) no longer contributes;
* element ``i`` of a body-frame (MAV_FRAME_BODY_FRD) message lands in the merged sector whose
  centre it covers: ``index = ceil(wrap360(sector_angle - angle_offset) / increment)``, as
  PX4; an earth-frame message (MAV_FRAME_GLOBAL / MAV_FRAME_LOCAL_NED, north-aligned) is
  first turned by the vehicle's yaw; other frames are refused with an event, as PX4.

The merged sectors take the geometry of the first OBSTACLE_DISTANCE source (its increment,
angle offset, min/max distance), so a single source passes through **unchanged** — the
policy sees exactly what it was trained on. A free reading of a shorter-range sensor that
ends in the merged scan is written as that sensor's max distance (free up to there, nothing
known beyond: conservative), since the merged message can carry one max distance only.

DISTANCE_SENSOR: PX4 writes each forward-looking rangefinder into every sector of its
horizontal field of view. Here that happens only while no OBSTACLE_DISTANCE source is fresh
(``distance_sensors="fallback"``, the default), because the simulator and the bridge send
both messages from the same lidar and a cone's single minimum written over a scan's sectors
would hand the policy an input it never trained on; ``"merge"`` does what PX4 does.
Upward / downward facing sensors are ignored (as PX4).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

UINT16_UNKNOWN = 65535
STALE_S = 0.5
"""Seconds (vehicle clock) after which a source's newest message no longer counts."""
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_SENSOR_ROTATION_PITCH_90 = 24  # upward facing
MAV_SENSOR_ROTATION_PITCH_270 = 25  # downward facing
PX4_BIN_DEG = 5.0
"""PX4's CollisionPrevention BIN_SIZE: the merged geometry when only DISTANCE_SENSORs exist."""


@dataclass(frozen=True)
class RangeMergeConfig:
    """distance_sensors: "fallback" (DISTANCE_SENSOR builds the scan only while no
    OBSTACLE_DISTANCE source is fresh) or "merge" (PX4: always written into its sectors).
    stale_s: a source's newest message counts this long (vehicle seconds)."""

    distance_sensors: str = "fallback"
    stale_s: float = STALE_S

    def __post_init__(self) -> None:
        if self.distance_sensors not in ("fallback", "merge"):
            raise ValueError(f"distance_sensors must be 'fallback' or 'merge', got "
                             f"{self.distance_sensors!r}")
        if not (math.isfinite(self.stale_s) and self.stale_s > 0):
            raise ValueError(f"stale_s must be > 0 s, got {self.stale_s!r}")


@dataclass
class _Source:
    key: tuple[int, ...]
    kind: str  # "od" or "ds"
    msg: Any
    t_s: float
    order: int


def _rotation_is_horizontal(orientation: int) -> bool:
    return int(orientation) not in (MAV_SENSOR_ROTATION_PITCH_90, MAV_SENSOR_ROTATION_PITCH_270)


def _ds_yaw_deg(orientation: int) -> float | None:
    """Yaw of a DISTANCE_SENSOR orientation (MAV_SENSOR_ROTATION_NONE .. YAW_315 = 0..7:
    45 deg steps clockwise), None for the other rotations (custom / tilted)."""
    o = int(orientation)
    return 45.0 * o if 0 <= o <= 7 else None


class RangeMerger:
    """Newest reading per sector over several range sources (see the module docstring).

    ``add(msg, system_id, component_id, t_s, yaw_rad)`` takes one OBSTACLE_DISTANCE or
    DISTANCE_SENSOR (pymavlink message) received at vehicle time ``t_s`` and returns the
    merged OBSTACLE_DISTANCE message (the same object when it is the only fresh source) or
    None when nothing mergeable is there. ``make_message(fields)`` builds the merged
    message (the link passes pymavlink's OBSTACLE_DISTANCE class)."""

    def __init__(self, make_message: Callable[..., Any],
                 config: RangeMergeConfig | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        self.config = config if config is not None else RangeMergeConfig()
        self._make = make_message
        self.on_event = on_event
        self._sources: dict[tuple[int, ...], _Source] = {}
        self._order = 0
        self._geometry: tuple[float, float, int, int] | None = None  # inc, offset, min, max
        self._announced: set[tuple[int, int]] = set()
        self._bad_frames: set[int] = set()
        self.merged = 0

    @property
    def sources(self) -> list[tuple[int, ...]]:
        """Keys of the sources seen: (system, component) for OBSTACLE_DISTANCE, (system,
        component, sensor id) for DISTANCE_SENSOR."""
        return list(self._sources)

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)

    def add(self, msg: Any, system_id: int, component_id: int, t_s: float,
            yaw_rad: float | None = None) -> Any | None:
        name = msg.get_type()
        if name == "OBSTACLE_DISTANCE":
            frame = int(getattr(msg, "frame", MAV_FRAME_BODY_FRD))
            if frame not in (MAV_FRAME_BODY_FRD, MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED):
                if frame not in self._bad_frames:
                    self._bad_frames.add(frame)
                    self._event(f"OBSTACLE_DISTANCE from system {system_id} component "
                                f"{component_id} in unsupported frame {frame} (PX4 takes "
                                "MAV_FRAME_BODY_FRD, GLOBAL or LOCAL_NED): ignored")
                return None
            if _increment_deg(msg) <= 0:
                return None
            key: tuple[int, ...] = (int(system_id), int(component_id))
            kind = "od"
            if self._geometry is None:
                self._geometry = (_increment_deg(msg), float(getattr(msg, "angle_offset", 0.0)),
                                  int(msg.min_distance), int(msg.max_distance))
        elif name == "DISTANCE_SENSOR":
            if not _rotation_is_horizontal(msg.orientation) or _ds_yaw_deg(msg.orientation) is None:
                return None
            key = (int(system_id), int(component_id), int(msg.id))
            kind = "ds"
        else:
            return None
        src = (int(system_id), int(component_id))
        if src not in self._announced:  # a new component with range data is news
            self._announced.add(src)
            if len(self._announced) > 1:
                if kind == "od":
                    what, how = "OBSTACLE_DISTANCE", "merged newest per sector"
                else:
                    what = "DISTANCE_SENSOR"
                    how = "merged newest per sector" if self.config.distance_sensors == \
                        "merge" else "used only while no OBSTACLE_DISTANCE is fresh"
                self._event(f"range source: {what} from system {system_id} component "
                            f"{component_id} too ({how})")
        self._order += 1
        self._sources[key] = _Source(key, kind, msg, float(t_s), self._order)
        return self.merge(float(t_s), yaw_rad)

    def merge(self, t_s: float, yaw_rad: float | None = None) -> Any | None:
        """The merged OBSTACLE_DISTANCE at vehicle time ``t_s`` (None: no fresh source)."""
        fresh = sorted((s for s in self._sources.values()
                        if t_s - s.t_s <= self.config.stale_s), key=lambda s: s.order)
        ods = [s for s in fresh if s.kind == "od"]
        dss = [s for s in fresh if s.kind == "ds"]
        if ods and (self.config.distance_sensors == "fallback"):
            dss = []
        if not ods and not dss:
            return None
        if len(ods) == 1 and not dss and int(getattr(ods[0].msg, "frame", MAV_FRAME_BODY_FRD)) \
                == MAV_FRAME_BODY_FRD and _same_geometry(ods[0].msg, self._geometry):
            return ods[0].msg  # one source: unchanged
        inc, offset, min_cm, max_cm = self._geometry or (PX4_BIN_DEG, 0.0, UINT16_UNKNOWN, 0)
        if self._geometry is None:  # distance sensors only: PX4's 5 deg bins
            min_cm = min(int(s.msg.min_distance) for s in dss)
            max_cm = max(int(s.msg.max_distance) for s in dss)
        n_bins = min(72, int(round(360.0 / inc)))
        dist = np.full(72, UINT16_UNKNOWN, dtype=np.int64)
        maxr = np.zeros(72, dtype=np.int64)  # per-sector range of the sensor that wrote it
        centres = offset + inc * np.arange(n_bins)
        yaw_deg = math.degrees(yaw_rad) if yaw_rad is not None else None
        for s in sorted(ods + dss, key=lambda s: s.order):
            if s.kind == "od":
                vals, rng = _od_values(s.msg, centres, yaw_deg)
            else:
                vals, rng = _ds_values(s.msg, centres, inc)
            if vals is None:
                continue
            _enter(dist[:n_bins], maxr[:n_bins], vals, rng)
        out = dist  # free readings and hits written in the merged message's units
        # free readings (>= their sensor's range) in the merged message's units
        known = out[:n_bins] < UINT16_UNKNOWN
        free = known & (out[:n_bins] >= maxr[:n_bins])
        sel = np.flatnonzero(free)
        out[sel] = np.where(maxr[sel] >= max_cm, max_cm + 1, maxr[sel])
        hits = np.flatnonzero(known & ~free)
        out[hits] = np.minimum(out[hits], max_cm)
        self.merged += 1
        return self._make(
            time_usec=int(t_s * 1e6), sensor_type=0, distances=[int(v) for v in out],
            increment=int(round(inc)) if abs(inc - round(inc)) < 1e-6 else 0,
            min_distance=int(min_cm), max_distance=int(max_cm), increment_f=float(inc),
            angle_offset=float(offset), frame=MAV_FRAME_BODY_FRD)


def _increment_deg(msg: Any) -> float:
    inc_f = float(getattr(msg, "increment_f", 0.0) or 0.0)
    return inc_f if inc_f > 0 else float(msg.increment)


def _same_geometry(msg: Any, geometry: tuple[float, float, int, int] | None) -> bool:
    return geometry is not None and (_increment_deg(msg), float(getattr(msg, "angle_offset", 0.0)),
                                     int(msg.min_distance), int(msg.max_distance)) == geometry


def _od_values(msg: Any, centres_deg: np.ndarray, yaw_deg: float | None
               ) -> tuple[np.ndarray | None, int]:
    """The source's reading at each merged sector centre (UINT16_UNKNOWN where none), and
    its max distance (cm); PX4's index rule, earth frames turned by the vehicle's yaw."""
    frame = int(getattr(msg, "frame", MAV_FRAME_BODY_FRD))
    inc = _increment_deg(msg)
    offset = float(getattr(msg, "angle_offset", 0.0))
    if frame == MAV_FRAME_BODY_FRD:
        angles = centres_deg - offset
    elif yaw_deg is None:
        return None, 0  # earth-frame data before any attitude: cannot place it
    else:
        angles = yaw_deg + centres_deg - offset
    idx = np.ceil(np.round(np.mod(angles, 360.0) / inc, 9)).astype(np.int64)
    d = np.asarray(msg.distances, dtype=np.int64)
    vals = np.where(idx < d.size, d[np.minimum(idx, d.size - 1)], UINT16_UNKNOWN)
    return vals, int(msg.max_distance)


def _ds_values(msg: Any, centres_deg: np.ndarray, inc_deg: float
               ) -> tuple[np.ndarray | None, int]:
    """A DISTANCE_SENSOR written over the sectors of its horizontal FOV (PX4
    ``_addDistanceSensorData``): the reading clamped to its max distance, nothing below
    its min distance; the other sectors UINT16_UNKNOWN."""
    max_cm = int(msg.max_distance)
    reading = min(int(msg.current_distance), max_cm)
    if reading <= int(msg.min_distance):
        return None, max_cm
    fov = float(getattr(msg, "horizontal_fov", 0.0) or 0.0)
    half = max(math.degrees(fov) / 2.0, inc_deg / 2.0)
    yaw = _ds_yaw_deg(msg.orientation)
    assert yaw is not None
    diff = np.abs(np.mod(centres_deg - yaw + 180.0, 360.0) - 180.0)
    vals = np.where(diff <= half + 1e-9, reading, UINT16_UNKNOWN)
    return vals, max_cm


def _enter(dist: np.ndarray, maxr: np.ndarray, vals: np.ndarray, sensor_max_cm: int) -> None:
    """PX4's ``_enterData`` for every sector at once (in place)."""
    new = vals < UINT16_UNKNOWN
    in_range = vals < sensor_max_cm
    old_valid = dist < maxr
    take_hit = in_range & ((old_valid & (sensor_max_cm <= maxr)) | ~old_valid)
    take_free = ~in_range & ((~old_valid & (sensor_max_cm >= maxr)) |
                             (old_valid & (sensor_max_cm == maxr)))
    take = new & (take_hit | take_free)
    dist[take] = vals[take]
    maxr[take] = sensor_max_cm
