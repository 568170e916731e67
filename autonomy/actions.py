"""The discrete action table: action index -> body-frame setpoint.

The policy picks an integer action ``a``; the table turns it into the setpoint the vehicle
flies: a forward velocity along the body x axis (FRD, metres per second) and a yaw rate
(radians per second, positive = clockwise seen from above, the NED/FRD convention and the
paper's). Vertical velocity is always 0 (fixed flight altitude); lateral body velocity is 0.

Index layout: ``a = len(yaw_rates_rad_s) * speed_index + rate_index``, i.e. speeds vary
slowest. With the paper's table (``PAPER_ACTIONS``) that is ``a = 5 * speed_index +
rate_index`` with speeds ``(1.0, 0.5, 0.0)`` and rates ``(-2/12, -1/12, 0, 1/12, 2/12)``:
``a = 0`` is 1 m/s turning counter-clockwise fastest, ``a = 12`` is hover without turning.
This is also the ordering used by the reference PX4 recording.

The tables are defined once here and travel in the policy bundle as JSON (``to_json``); a
bundle whose table differs from the runtime's is refused (``describe_mismatch``).

A multicopter flies sideways and backwards too: :class:`HolonomicActions` (spec version 2)
is a discrete table of body-frame velocities in 16 directions at 3 speeds, and hover, each
with 3 yaw rates. Every action space answers ``to_frd`` / ``to_frd_setpoints`` /
``frd_table`` with [forward m/s, right m/s, yaw rate rad/s], so one runtime loop flies every
bundle; :func:`action_space_from_json` reads either from a bundle spec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

ACTIONS_JSON_KIND = "uavnav.actions"
ACTIONS_JSON_VERSION = 1
_INDEX_LAYOUT = "len(yaw_rates_rad_s) * speed_index + rate_index"

_DEFAULT_SPEEDS_M_S: tuple[float, ...] = (1.0, 0.5, 0.0)
_DEFAULT_YAW_RATES_RAD_S: tuple[float, ...] = (-2.0 / 12.0, -1.0 / 12.0, 0.0, 1.0 / 12.0, 2.0 / 12.0)


def _as_float_tuple(name: str, values: Any) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"ActionTable.{name} must be a sequence of numbers, got {values!r}") from exc
    if not out:
        raise ValueError(f"ActionTable.{name} must not be empty")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"ActionTable.{name} must hold finite numbers, got {out}")
    if len(set(out)) != len(out):
        raise ValueError(f"ActionTable.{name} has duplicate entries {out}: every action must differ")
    return out


def _check_indices(actions: Any, num_actions: int) -> np.ndarray:
    """Action indices (N,) from (N,), (N, 1) (SB3's discrete shape) or a 0-d scalar, each
    checked to be an integer in [0, num_actions)."""
    arr = np.asarray(actions)
    if arr.ndim == 0 or (arr.ndim == 2 and arr.shape[1] == 1):
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise ValueError(f"actions must have shape (N,) or (N, 1), got {np.shape(actions)}")
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"actions must be an integer array (dtype int), got dtype {arr.dtype}; "
            "cast discrete policy outputs with .astype(np.int64)"
        )
    if arr.size and (arr.min() < 0 or arr.max() >= num_actions):
        bad = arr[(arr < 0) | (arr >= num_actions)]
        raise ValueError(f"actions out of range [0, {num_actions - 1}]: {bad[:5].tolist()}")
    return arr


@dataclass(frozen=True)
class ActionTable:
    """Forward speeds x yaw rates, flattened with speeds varying slowest.

    speeds_m_s: body-frame forward velocities (FRD x), m/s.
    yaw_rates_rad_s: yaw rates, rad/s, positive = clockwise seen from above.
    """

    speeds_m_s: tuple[float, ...] = _DEFAULT_SPEEDS_M_S
    yaw_rates_rad_s: tuple[float, ...] = _DEFAULT_YAW_RATES_RAD_S

    def __post_init__(self) -> None:
        object.__setattr__(self, "speeds_m_s", _as_float_tuple("speeds_m_s", self.speeds_m_s))
        object.__setattr__(
            self, "yaw_rates_rad_s", _as_float_tuple("yaw_rates_rad_s", self.yaw_rates_rad_s)
        )
        table = np.array(
            [[v, r] for v in self.speeds_m_s for r in self.yaw_rates_rad_s], dtype=np.float64
        )
        table.setflags(write=False)
        object.__setattr__(self, "_table", table)
        frd = np.column_stack([table[:, 0], np.zeros(table.shape[0]), table[:, 1]])
        frd.setflags(write=False)
        object.__setattr__(self, "_frd", frd)

    @property
    def num_actions(self) -> int:
        return len(self.speeds_m_s) * len(self.yaw_rates_rad_s)

    @property
    def table(self) -> np.ndarray:
        """Read-only (num_actions, 2) array of [forward_m_s, yaw_rate_rad_s] per action."""
        return self._table

    def index(self, speed_index: int, rate_index: int) -> int:
        """Action index of ``speeds_m_s[speed_index]`` with ``yaw_rates_rad_s[rate_index]``."""
        if not 0 <= speed_index < len(self.speeds_m_s):
            raise ValueError(
                f"speed_index {speed_index} out of range [0, {len(self.speeds_m_s) - 1}]"
            )
        if not 0 <= rate_index < len(self.yaw_rates_rad_s):
            raise ValueError(
                f"rate_index {rate_index} out of range [0, {len(self.yaw_rates_rad_s) - 1}]"
            )
        return len(self.yaw_rates_rad_s) * speed_index + rate_index

    def to_setpoint(self, action: int) -> tuple[float, float]:
        """(forward velocity m/s, yaw rate rad/s, + = clockwise) for one action index."""
        if isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer):
            raise ValueError(
                f"action must be an integer index in [0, {self.num_actions - 1}], got {action!r}"
            )
        a = int(action)
        if not 0 <= a < self.num_actions:
            raise ValueError(f"action {a} out of range [0, {self.num_actions - 1}]")
        vx, rate = self._table[a]
        return float(vx), float(rate)

    def to_setpoints(self, actions: Any) -> np.ndarray:
        """Vectorised ``to_setpoint``: integers (N,) -> float64 (N, 2) [vx_m_s, yaw_rate_rad_s].

        Also takes (N, 1) (SB3's discrete action shape) and a 0-d scalar (-> N = 1).
        """
        return self._table[_check_indices(actions, self.num_actions)]

    @property
    def frd_table(self) -> np.ndarray:
        """Read-only (num_actions, 3) [forward_m_s, right_m_s, yaw_rate_rad_s] per action (the
        interface every action space shares; right is always 0 here)."""
        return self._frd

    @property
    def max_speed_m_s(self) -> float:
        """The fastest horizontal speed any action asks for (m/s)."""
        return float(np.hypot(self._frd[:, 0], self._frd[:, 1]).max())

    def to_frd(self, action: int) -> tuple[float, float, float]:
        """(forward m/s, right m/s, yaw rate rad/s) of one action index."""
        fwd, rate = self.to_setpoint(action)
        return fwd, 0.0, rate

    def to_frd_setpoints(self, actions: Any) -> np.ndarray:
        """Vectorised ``to_frd``: (N,) integers -> float64 (N, 3)."""
        sp = self.to_setpoints(actions)
        return np.column_stack([sp[:, 0], np.zeros(sp.shape[0]), sp[:, 1]])

    def to_json(self) -> dict[str, Any]:
        """JSON-ready description for the policy bundle spec."""
        return {
            "kind": ACTIONS_JSON_KIND,
            "version": ACTIONS_JSON_VERSION,
            "index": _INDEX_LAYOUT,
            "frame": "body FRD: forward velocity along x; yaw rate positive clockwise from above",
            "vertical_velocity_m_s": 0.0,
            "speeds_m_s": list(self.speeds_m_s),
            "yaw_rates_rad_s": list(self.yaw_rates_rad_s),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ActionTable:
        """Inverse of ``to_json``; refuses other kinds/versions with a message naming them."""
        if not isinstance(data, dict):
            raise ValueError(f"action table JSON must be an object, got {type(data).__name__}")
        if data.get("kind") != ACTIONS_JSON_KIND:
            raise ValueError(
                f"action table JSON has kind {data.get('kind')!r}, expected {ACTIONS_JSON_KIND!r}"
            )
        if data.get("version") != ACTIONS_JSON_VERSION:
            raise ValueError(
                f"action table JSON version {data.get('version')!r} is not supported "
                f"(this runtime reads version {ACTIONS_JSON_VERSION})"
            )
        if float(data.get("vertical_velocity_m_s", 0.0)) != 0.0:
            raise ValueError("action table JSON has a non-zero vertical velocity; only 0 is supported")
        if data.get("index", _INDEX_LAYOUT) != _INDEX_LAYOUT:
            raise ValueError(
                f"action table JSON index layout {data['index']!r} differs from this runtime's "
                f"{_INDEX_LAYOUT!r}: the policy's action numbers would mean other setpoints"
            )
        for key in ("speeds_m_s", "yaw_rates_rad_s"):
            if key not in data:
                raise ValueError(f"action table JSON lacks {key!r}")
        return cls(speeds_m_s=tuple(data["speeds_m_s"]), yaw_rates_rad_s=tuple(data["yaw_rates_rad_s"]))

    def describe_mismatch(self, other: ActionTable, tol: float = 1e-9) -> str | None:
        """None when ``other`` flies the same setpoints for every index, else what differs."""
        if not isinstance(other, ActionTable):
            return (f"action spaces differ: the bundle's is {type(other).__name__}, "
                    f"expected {type(self).__name__}")
        for name in ("speeds_m_s", "yaw_rates_rad_s"):
            mine, theirs = getattr(self, name), getattr(other, name)
            if len(mine) != len(theirs) or any(
                abs(a - b) > tol for a, b in zip(mine, theirs, strict=True)
            ):
                return f"action table {name} differ: {list(theirs)} vs expected {list(mine)}"
        return None

    def matches(self, other: ActionTable, tol: float = 1e-9) -> bool:
        return self.describe_mismatch(other, tol) is None


PAPER_ACTIONS = ActionTable()
"""The paper's 15 actions: {1.0, 0.5, 0.0} m/s x {-2/12, -1/12, 0, 1/12, 2/12} rad/s."""


HOLONOMIC_JSON_VERSION = 2
_HOLONOMIC_INDEX = ("len(yaw_rates_rad_s) * motion + rate_index; motion 0 = hover, "
                    "1 + len(speeds_m_s) * direction_index + speed_index")

_HOLO_DIRECTIONS_DEG: tuple[float, ...] = tuple(22.5 * k for k in range(16))
_HOLO_SPEEDS_M_S: tuple[float, ...] = (0.5, 1.0, 2.0)
_HOLO_YAW_RATES_RAD_S: tuple[float, ...] = (-1.0, 0.0, 1.0)


@dataclass(frozen=True)
class HolonomicActions:
    """A multicopter's discrete action space: a body-frame velocity in any of
    ``directions_deg`` at any of ``speeds_m_s`` (or hover), each with any of
    ``yaw_rates_rad_s``.

    directions_deg: velocity bearings in the body frame, degrees clockwise from forward
        (0 = forward, 90 = right, 180 = backward), each in [0, 360).
    speeds_m_s: horizontal speeds (m/s, > 0) flown along each direction.
    yaw_rates_rad_s: yaw rates (rad/s, positive = clockwise seen from above).

    Index layout: ``a = len(yaw_rates_rad_s) * motion + rate_index`` with motion 0 = hover
    and ``1 + len(speeds_m_s) * direction_index + speed_index`` otherwise. The default, 16
    directions x {0.5, 1, 2} m/s + hover, x {-1, 0, 1} rad/s, is 147 actions (docs/policy.md
    says why this table and not a continuous space).
    """

    directions_deg: tuple[float, ...] = _HOLO_DIRECTIONS_DEG
    speeds_m_s: tuple[float, ...] = _HOLO_SPEEDS_M_S
    yaw_rates_rad_s: tuple[float, ...] = _HOLO_YAW_RATES_RAD_S

    def __post_init__(self) -> None:
        for name in ("directions_deg", "speeds_m_s", "yaw_rates_rad_s"):
            object.__setattr__(self, name, _as_float_tuple(name, getattr(self, name)))
        if not all(0.0 <= d < 360.0 for d in self.directions_deg):
            raise ValueError(f"HolonomicActions.directions_deg must lie in [0, 360), got "
                             f"{self.directions_deg}")
        if not all(v > 0.0 for v in self.speeds_m_s):
            raise ValueError(f"HolonomicActions.speeds_m_s must be > 0 (hover is always "
                             f"there), got {self.speeds_m_s}")
        motions = [(0.0, 0.0)] + [
            (v * math.cos(math.radians(d)), v * math.sin(math.radians(d)))
            for d in self.directions_deg for v in self.speeds_m_s]
        frd = np.array([[f, r, w] for f, r in motions for w in self.yaw_rates_rad_s],
                       dtype=np.float64)
        frd[np.abs(frd) < 1e-12] = 0.0
        frd.setflags(write=False)
        object.__setattr__(self, "_frd", frd)

    @property
    def num_actions(self) -> int:
        return self._frd.shape[0]

    @property
    def frd_table(self) -> np.ndarray:
        """Read-only (num_actions, 3) [forward_m_s, right_m_s, yaw_rate_rad_s] per action."""
        return self._frd

    @property
    def max_speed_m_s(self) -> float:
        return float(max(self.speeds_m_s))

    def index(self, direction_index: int | None, speed_index: int, rate_index: int) -> int:
        """Action index of a direction/speed (``direction_index`` None = hover) and a rate."""
        if not 0 <= rate_index < len(self.yaw_rates_rad_s):
            raise ValueError(f"rate_index {rate_index} out of range")
        if direction_index is None:
            return rate_index
        if not 0 <= direction_index < len(self.directions_deg):
            raise ValueError(f"direction_index {direction_index} out of range")
        if not 0 <= speed_index < len(self.speeds_m_s):
            raise ValueError(f"speed_index {speed_index} out of range")
        motion = 1 + len(self.speeds_m_s) * direction_index + speed_index
        return len(self.yaw_rates_rad_s) * motion + rate_index

    def to_frd(self, action: int) -> tuple[float, float, float]:
        """(forward m/s, right m/s, yaw rate rad/s) of one action index."""
        if isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer):
            raise ValueError(
                f"action must be an integer index in [0, {self.num_actions - 1}], got {action!r}")
        a = int(action)
        if not 0 <= a < self.num_actions:
            raise ValueError(f"action {a} out of range [0, {self.num_actions - 1}]")
        f, r, w = self._frd[a]
        return float(f), float(r), float(w)

    def to_frd_setpoints(self, actions: Any) -> np.ndarray:
        """Vectorised ``to_frd``: (N,), (N, 1) or 0-d integers -> float64 (N, 3)."""
        return self._frd[_check_indices(actions, self.num_actions)]

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": ACTIONS_JSON_KIND,
            "version": HOLONOMIC_JSON_VERSION,
            "layout": "holonomic",
            "index": _HOLONOMIC_INDEX,
            "frame": "body FRD: velocity bearing clockwise from forward; yaw rate positive "
                     "clockwise from above",
            "vertical_velocity_m_s": 0.0,
            "directions_deg": list(self.directions_deg),
            "speeds_m_s": list(self.speeds_m_s),
            "yaw_rates_rad_s": list(self.yaw_rates_rad_s),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> HolonomicActions:
        if data.get("kind") != ACTIONS_JSON_KIND or data.get("version") != HOLONOMIC_JSON_VERSION:
            raise ValueError(f"holonomic action JSON must be kind {ACTIONS_JSON_KIND!r} version "
                             f"{HOLONOMIC_JSON_VERSION}, got {data.get('kind')!r} "
                             f"{data.get('version')!r}")
        if data.get("index", _HOLONOMIC_INDEX) != _HOLONOMIC_INDEX:
            raise ValueError(f"holonomic action JSON index layout {data['index']!r} differs "
                             f"from this runtime's {_HOLONOMIC_INDEX!r}")
        if float(data.get("vertical_velocity_m_s", 0.0)) != 0.0:
            raise ValueError("action JSON has a non-zero vertical velocity; only 0 is supported")
        for key in ("directions_deg", "speeds_m_s", "yaw_rates_rad_s"):
            if key not in data:
                raise ValueError(f"holonomic action JSON lacks {key!r}")
        return cls(tuple(data["directions_deg"]), tuple(data["speeds_m_s"]),
                   tuple(data["yaw_rates_rad_s"]))

    def describe_mismatch(self, other: Any, tol: float = 1e-9) -> str | None:
        if not isinstance(other, HolonomicActions):
            return (f"action spaces differ: the bundle's is {type(other).__name__}, "
                    f"expected {type(self).__name__}")
        if other.frd_table.shape != self._frd.shape or \
                np.abs(other.frd_table - self._frd).max() > tol:
            return (f"holonomic tables differ: {other.to_json()} vs expected {self.to_json()}")
        return None

    def matches(self, other: Any, tol: float = 1e-9) -> bool:
        return self.describe_mismatch(other, tol) is None


ActionSpace = ActionTable | HolonomicActions
"""Every action space a bundle may carry: each maps an integer index to a body FRD setpoint
through ``to_frd`` / ``to_frd_setpoints`` / ``frd_table``."""

HOLONOMIC_ACTIONS = HolonomicActions()
"""The multicopter table of the ``holonomic`` preset and bundle."""


def action_space_from_json(data: dict[str, Any]) -> ActionSpace:
    """The action space a bundle's spec describes: version 1 = the paper's forward-speed x
    yaw-rate grid (:class:`ActionTable`), version 2 = :class:`HolonomicActions`."""
    if isinstance(data, dict) and data.get("version") == HOLONOMIC_JSON_VERSION:
        return HolonomicActions.from_json(data)
    return ActionTable.from_json(data)
