"""The one observation function: estimate + goal + range data -> policy input.

Training (the fast batched env) and flight (the runtime) both call ``build_observation``
with the same inputs, so a policy never sees different inputs in training and in flight:

* the vehicle's estimate: position ``pos_ne_m`` (N, 2) as [north, east] in the local NED
  frame, metres, and yaw ``yaw_rad`` (N,), clockwise from north;
* the goal ``goal_ne_m`` (N, 2) (or (2,) shared by all vehicles), same frame;
* range data in MAVLink OBSTACLE_DISTANCE semantics: ``distances_cm`` (N, S) uint16 (S = 72
  on the wire), element i centred at ``angle_offset_deg + i * increment_deg`` in the body
  frame (0 = forward, positive = clockwise / to the right), centimetres; 65535 (UINT16_MAX)
  = unknown / not used; any value above ``max_distance_cm`` (the wire uses
  ``max_distance_cm + 1``) = free, nothing within range.

Layout of one observation row (float32), see ``ObservationSpec``::

    [heading_rad / pi, clip(distance_m / distance_scale_m, 0, distance_clip),
     beam_0_m / max_range_m, ..., beam_{B-1}_m / max_range_m]

Version 2 (a multicopter's local controller) appends the estimated velocity in the body
frame, which a policy flying 2 m/s with a 0.6 s velocity lag cannot infer from one scan::

    [..., clip(v_forward_m_s / velocity_scale_m_s, +-velocity_clip),
          clip(v_right_m_s / velocity_scale_m_s, +-velocity_clip)]

``v_forward`` / ``v_right`` are the horizontal velocity (local NED, ``vel_ne_m_s``)
rotated into the body FRD frame by the yaw: + forward, + to the right.

Heading is ``wrap(bearing_to_goal - yaw)`` in [-pi, pi], positive = goal to the right.
Beam j looks ``j * 360 / B`` degrees clockwise from forward.

Pooling sectors to beams (``pool_obstacle_distance``):

* beam j's window is the closed interval ``[c_j - 180/B, c_j + 180/B]`` deg around its
  centre ``c_j``; the beam takes the minimum over all sectors whose centre lies in that
  window (a sector centred exactly on a window edge counts for both neighbours: it
  physically spans both). If no sector centre lies in the window (sectors coarser than
  beams) the beam takes the sector whose angular span contains the beam centre.
* readings are ``cm / 100`` clipped to ``max_range_m``; "free" readings are ``max_range_m``;
  unknown readings are ignored.
* a beam left with only unknown sectors (or with no sector at all, e.g. outside a partial
  field of view) reads **0 m: treated as blocked**. This is the safe choice: the policy
  turns away from where it cannot see, as PX4's collision prevention refuses to move into
  directions without data (CP_GO_NO_DATA = 0). It is part of the observation contract and
  recorded in the spec JSON.

Everything is vectorised over N; the sector -> beam index map is computed once per
(sector count, increment, offset, B) and cached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

OBSERVATION_JSON_KIND = "uavnav.observation"
SUPPORTED_VERSIONS = (1, 2)
UINT16_UNKNOWN = 65535
UNKNOWN_BEAM_RANGE_M = 0.0
POOLING_RULE = "min over sectors whose centre lies in the closed beam window; unknown ignored"
_ANGLE_TOL_DEG = 1e-6


@dataclass(frozen=True)
class ObservationSpec:
    """Observation layout and scaling, recorded in the policy bundle.

    num_beams: B, beams centred at j * 360 / B deg clockwise from forward.
    max_range_m: lidar range the policy is trained with; beams are range_m / max_range_m.
    distance_scale_m, distance_clip: the goal distance enters as
        clip(distance_m / distance_scale_m, 0, distance_clip).
    version: layout version (1 = the layout in the module docstring; 2 = version 1 plus
        the body-frame velocity).
    velocity_scale_m_s, velocity_clip: version 2's velocity enters as
        clip(v_m_s / velocity_scale_m_s, -velocity_clip, velocity_clip) (2 m/s: the
        holonomic table's top speed reads 1).
    """

    num_beams: int = 36
    max_range_m: float = 10.0
    distance_scale_m: float = 30.0
    distance_clip: float = 2.0
    version: int = 1
    velocity_scale_m_s: float = 2.0
    velocity_clip: float = 1.5

    def __post_init__(self) -> None:
        if isinstance(self.num_beams, bool) or not isinstance(self.num_beams, int | np.integer):
            raise ValueError(f"num_beams must be an integer, got {self.num_beams!r}")
        if not 1 <= int(self.num_beams) <= 3600:
            raise ValueError(f"num_beams must be in [1, 3600], got {self.num_beams}")
        for name in ("max_range_m", "distance_scale_m", "distance_clip", "velocity_scale_m_s",
                     "velocity_clip"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"{name} must be a positive finite number, got {value}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "num_beams", int(self.num_beams))
        if self.version not in SUPPORTED_VERSIONS:
            raise ValueError(
                f"observation layout version {self.version!r} is not supported "
                f"(this code reads versions {SUPPORTED_VERSIONS})"
            )

    @property
    def has_velocity(self) -> bool:
        """True when the row ends with the body-frame velocity (version 2)."""
        return self.version >= 2

    def size(self) -> int:
        """Length of one observation row: heading, distance, B beams (and, version 2, the
        forward and right velocity)."""
        return 2 + self.num_beams + (2 if self.has_velocity else 0)

    def low(self) -> np.ndarray:
        """Lower bounds (float32, shape (size,)) for a Box space."""
        lo = np.zeros(self.size(), dtype=np.float32)
        lo[0] = -1.0
        if self.has_velocity:
            lo[-2:] = -self.velocity_clip
        return lo

    def high(self) -> np.ndarray:
        """Upper bounds (float32, shape (size,)) for a Box space."""
        hi = np.ones(self.size(), dtype=np.float32)
        hi[1] = self.distance_clip
        if self.has_velocity:
            hi[-2:] = self.velocity_clip
        return hi

    def _layout(self) -> list[str]:
        out = ["heading_rad/pi", "clip(distance_m/distance_scale_m)", "beams_m/max_range_m"]
        if self.has_velocity:
            out.append("clip(body_velocity_m_s/velocity_scale_m_s) [forward, right]")
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-ready description, including the fixed pooling rules it depends on."""
        out = {
            "kind": OBSERVATION_JSON_KIND,
            "version": self.version,
            "num_beams": self.num_beams,
            "max_range_m": self.max_range_m,
            "distance_scale_m": self.distance_scale_m,
            "distance_clip": self.distance_clip,
            "layout": self._layout(),
            "beam_centres": "j*360/num_beams deg clockwise from forward",
            "pooling": POOLING_RULE,
            "unknown_beam_range_m": UNKNOWN_BEAM_RANGE_M,
        }
        if self.has_velocity:
            out["velocity_scale_m_s"] = self.velocity_scale_m_s
            out["velocity_clip"] = self.velocity_clip
            out["velocity_frame"] = "body FRD: + forward, + right"
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ObservationSpec:
        """Inverse of ``to_json``; refuses specs whose fixed rules differ from this code's."""
        if not isinstance(data, dict):
            raise ValueError(f"observation spec JSON must be an object, got {type(data).__name__}")
        if data.get("kind") != OBSERVATION_JSON_KIND:
            raise ValueError(
                f"observation spec JSON has kind {data.get('kind')!r}, "
                f"expected {OBSERVATION_JSON_KIND!r}"
            )
        missing = [k for k in ("version", "num_beams", "max_range_m", "distance_scale_m",
                               "distance_clip") if k not in data]
        if missing:
            raise ValueError(f"observation spec JSON lacks {missing}")
        extra = {}
        if data["version"] == 2:
            missing = [k for k in ("velocity_scale_m_s", "velocity_clip") if k not in data]
            if missing:
                raise ValueError(f"observation spec JSON (version 2) lacks {missing}")
            extra = {k: data[k] for k in ("velocity_scale_m_s", "velocity_clip")}
        spec = cls(
            num_beams=data["num_beams"],
            max_range_m=data["max_range_m"],
            distance_scale_m=data["distance_scale_m"],
            distance_clip=data["distance_clip"],
            version=data["version"],
            **extra,
        )
        reference = spec.to_json()
        for key in ("layout", "beam_centres", "pooling", "unknown_beam_range_m",
                    "velocity_frame"):
            if key in data and data[key] != reference[key]:
                raise ValueError(
                    f"observation spec JSON {key!r} is {data[key]!r}, but this code builds "
                    f"{reference[key]!r}: the policy was trained on a different observation"
                )
        return spec

    def describe_mismatch(self, other: ObservationSpec, tol: float = 1e-9) -> str | None:
        """None when ``other`` builds the same observation, else which field differs."""
        if not isinstance(other, ObservationSpec):
            return f"expected an ObservationSpec, got {type(other).__name__}"
        for name in ("version", "num_beams", "max_range_m", "distance_scale_m", "distance_clip",
                     "velocity_scale_m_s", "velocity_clip"):
            if name.startswith("velocity") and not self.has_velocity:
                continue
            mine, theirs = getattr(self, name), getattr(other, name)
            if abs(float(mine) - float(theirs)) > tol:
                return f"observation {name} differs: {theirs} vs expected {mine}"
        return None


def wrap_angle_rad(angle_rad: Any) -> np.ndarray:
    """Wrap angles to [-pi, pi) (float64 array of the input's shape)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _as_positions(name: str, value: Any, n: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :] if n is None else np.broadcast_to(arr, (n, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) as [north, east] metres, got {np.shape(value)}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows but the batch has N = {n}")
    return arr


def _as_yaw(value: Any, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (n,))
    if arr.shape != (n,):
        raise ValueError(f"yaw_rad must have shape (N,) = ({n},), got {np.shape(value)}")
    return arr


def heading_to_goal_rad(pos_ne_m: Any, yaw_rad: Any, goal_ne_m: Any) -> np.ndarray:
    """``wrap(bearing_to_goal - yaw)`` in [-pi, pi), (N,) float64; positive = goal to the right.

    Bearing is measured clockwise from north (``atan2(d_east, d_north)``), like yaw. A goal
    exactly at the vehicle's position gives bearing 0 (heading = -yaw wrapped).
    """
    pos = _as_positions("pos_ne_m", pos_ne_m)
    n = pos.shape[0]
    goal = _as_positions("goal_ne_m", goal_ne_m, n)
    yaw = _as_yaw(yaw_rad, n)
    d = goal - pos
    bearing = np.arctan2(d[:, 1], d[:, 0])
    return wrap_angle_rad(bearing - yaw)


def distance_to_goal_m(pos_ne_m: Any, goal_ne_m: Any) -> np.ndarray:
    """Horizontal Euclidean distance vehicle -> goal, (N,) float64, metres."""
    pos = _as_positions("pos_ne_m", pos_ne_m)
    goal = _as_positions("goal_ne_m", goal_ne_m, pos.shape[0])
    d = goal - pos
    return np.hypot(d[:, 0], d[:, 1])


@lru_cache(maxsize=64)
def sector_beam_index(
    num_sectors: int, increment_deg: float, angle_offset_deg: float, num_beams: int
) -> np.ndarray:
    """Cached (B, K) int index map: row j lists the sectors pooled into beam j.

    Rows are padded with ``num_sectors`` (the index of an extra "no data" column the pooling
    appends). See the module docstring for the window rule.
    """
    centres = np.mod(angle_offset_deg + increment_deg * np.arange(num_sectors), 360.0)
    beam_width = 360.0 / num_beams
    half = beam_width / 2.0
    beam_centres = beam_width * np.arange(num_beams)
    # signed angular difference sector - beam, in [-180, 180)
    diff = np.mod(centres[None, :] - beam_centres[:, None] + 180.0, 360.0) - 180.0
    member = np.abs(diff) <= half + _ANGLE_TOL_DEG
    sector_half = abs(increment_deg) / 2.0
    for j in np.flatnonzero(~member.any(axis=1)):
        # sectors coarser than beams: take the sector whose span holds the beam centre
        nearest = int(np.argmin(np.abs(diff[j])))
        if abs(diff[j, nearest]) <= sector_half + _ANGLE_TOL_DEG:
            member[j, nearest] = True
    width = max(1, int(member.sum(axis=1).max()))
    index = np.full((num_beams, width), num_sectors, dtype=np.intp)
    for j in range(num_beams):
        cols = np.flatnonzero(member[j])
        index[j, : cols.size] = cols
    index.setflags(write=False)
    return index


def _check_scalar(name: str, value: Any) -> float:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 0 or not math.isfinite(float(arr)):
        raise ValueError(f"{name} must be one finite number for the whole batch, got {value!r}")
    return float(arr)


def pool_obstacle_distance(
    distances_cm: Any,
    increment_deg: float,
    angle_offset_deg: float,
    min_distance_cm: float,
    max_distance_cm: float,
    num_beams: int,
    max_range_m: float,
) -> np.ndarray:
    """Pool OBSTACLE_DISTANCE sectors to ``num_beams`` ranges, (N, B) float32 metres.

    ``distances_cm`` is (N, S) (S = 72 on the wire; (S,) means N = 1), uint16 semantics;
    ``increment_deg`` is the resolved sector width (MAVLink: ``increment_f`` if non-zero,
    else ``increment``), negative = counter-clockwise; ``angle_offset_deg`` is the centre of
    element 0 relative to forward, clockwise positive. The data must be body-frame
    (MAV_FRAME_BODY_FRD); for north-aligned data pass ``offset - yaw`` per vehicle batch.
    Readings below ``min_distance_cm`` are kept as they are (0 means touching).
    Output values lie in [0, max_range_m]; see the module docstring for the rules.
    """
    d = np.asarray(distances_cm)
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] < 1:
        raise ValueError(f"distances_cm must have shape (N, S), got {np.shape(distances_cm)}")
    if d.dtype.kind not in "ui":
        raise ValueError(
            f"distances_cm must be an integer array of centimetres (uint16), got dtype {d.dtype}"
        )
    if d.dtype.kind == "i" and d.size and d.min() < 0:
        raise ValueError("distances_cm holds negative values; OBSTACLE_DISTANCE is uint16 cm")
    inc = _check_scalar("increment_deg", increment_deg)
    offset = _check_scalar("angle_offset_deg", angle_offset_deg)
    min_cm = _check_scalar("min_distance_cm", min_distance_cm)
    max_cm = _check_scalar("max_distance_cm", max_distance_cm)
    rng = _check_scalar("max_range_m", max_range_m)
    if inc == 0.0:
        raise ValueError("increment_deg must be non-zero (MAVLink: use increment_f if set, else increment)")
    if not 0.0 <= min_cm <= max_cm < UINT16_UNKNOWN:
        raise ValueError(
            f"need 0 <= min_distance_cm <= max_distance_cm < 65535, got {min_cm}, {max_cm}"
        )
    if rng <= 0.0:
        raise ValueError(f"max_range_m must be positive, got {rng}")
    if isinstance(num_beams, bool) or not isinstance(num_beams, int | np.integer) or num_beams < 1:
        raise ValueError(f"num_beams must be a positive integer, got {num_beams!r}")

    index = sector_beam_index(int(d.shape[1]), inc, offset, int(num_beams))
    rng32 = np.float32(rng)
    ranges = np.minimum(d.astype(np.float32) * np.float32(0.01), rng32)
    ranges = np.where(d > max_cm, rng32, ranges)
    ranges = np.where(d >= UINT16_UNKNOWN, np.float32(np.inf), ranges)
    padded = np.empty((d.shape[0], d.shape[1] + 1), dtype=np.float32)
    padded[:, :-1] = ranges
    padded[:, -1] = np.inf
    beams = padded[:, index].min(axis=2)
    beams[np.isinf(beams)] = np.float32(UNKNOWN_BEAM_RANGE_M)
    return beams


def build_observation(
    spec: ObservationSpec,
    pos_ne_m: Any,
    yaw_rad: Any,
    goal_ne_m: Any,
    distances_cm: Any,
    increment_deg: float,
    angle_offset_deg: float,
    min_distance_cm: float,
    max_distance_cm: float,
    vel_ne_m_s: Any = None,
) -> np.ndarray:
    """Policy input rows, (N, spec.size()) float32, layout in the module docstring.

    Shapes: ``pos_ne_m`` (N, 2) or (2,) for one vehicle; ``yaw_rad`` (N,) or scalar;
    ``goal_ne_m`` (N, 2) or (2,) shared; ``distances_cm`` (N, S) or (S,); ``vel_ne_m_s``
    (N, 2) or (2,): the estimated horizontal velocity [north, east] m/s, needed (only) by a
    version-2 spec. Every value lies within ``spec.low()`` / ``spec.high()``.
    """
    if not isinstance(spec, ObservationSpec):
        raise ValueError(f"spec must be an ObservationSpec, got {type(spec).__name__}")
    pos = _as_positions("pos_ne_m", pos_ne_m)
    n = pos.shape[0]
    d = np.asarray(distances_cm)
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2 or d.shape[0] != n:
        raise ValueError(
            f"distances_cm must have shape (N, S) with N = {n} (rows of pos_ne_m), "
            f"got {np.shape(distances_cm)}"
        )
    goal = _as_positions("goal_ne_m", goal_ne_m, n)
    yaw = _as_yaw(yaw_rad, n)
    if not (np.isfinite(pos).all() and np.isfinite(goal).all() and np.isfinite(yaw).all()):
        raise ValueError("pos_ne_m, yaw_rad and goal_ne_m must be finite (check the estimator)")
    out = np.empty((n, spec.size()), dtype=np.float32)
    out[:, 0] = heading_to_goal_rad(pos, yaw, goal) / np.pi
    out[:, 1] = np.clip(distance_to_goal_m(pos, goal) / spec.distance_scale_m, 0.0, spec.distance_clip)
    beams = pool_obstacle_distance(
        d, increment_deg, angle_offset_deg, min_distance_cm, max_distance_cm,
        spec.num_beams, spec.max_range_m,
    )
    b = 2 + spec.num_beams
    out[:, 2:b] = beams / np.float32(spec.max_range_m)
    np.clip(out[:, 2:b], 0.0, 1.0, out=out[:, 2:b])
    if spec.has_velocity:
        if vel_ne_m_s is None:
            raise ValueError(
                "this observation (version 2) carries the vehicle's velocity: pass vel_ne_m_s "
                "(the estimate's [north, east] m/s)")
        vel = _as_positions("vel_ne_m_s", vel_ne_m_s, n)
        if not np.isfinite(vel).all():
            raise ValueError("vel_ne_m_s must be finite (check the estimator)")
        c, s_ = np.cos(yaw), np.sin(yaw)
        body = np.column_stack([c * vel[:, 0] + s_ * vel[:, 1], -s_ * vel[:, 0] + c * vel[:, 1]])
        out[:, b:] = np.clip(body / spec.velocity_scale_m_s, -spec.velocity_clip,
                             spec.velocity_clip)
    return out
