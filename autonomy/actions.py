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

The table is defined once here and travels in the policy bundle as JSON (``to_json``); a
bundle whose table differs from the runtime's is refused (``describe_mismatch``).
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
        if arr.size and (arr.min() < 0 or arr.max() >= self.num_actions):
            bad = arr[(arr < 0) | (arr >= self.num_actions)]
            raise ValueError(
                f"actions out of range [0, {self.num_actions - 1}]: {bad[:5].tolist()}"
            )
        return self._table[arr]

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
            return f"expected an ActionTable, got {type(other).__name__}"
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
