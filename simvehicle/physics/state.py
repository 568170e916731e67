"""Batched vehicle state and the setpoint layout.

Frames: positions and velocities in local NED (x north, y east, z down; metres, m/s), the
room corner (0, 0) is the origin and the ground is z = 0 (flying means z < 0). Yaw is
clockwise from north seen from above, wrapped to [-pi, pi); a positive yaw rate turns
clockwise. All arrays are float64 and carry the batch as their first axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Column order of the setpoint array given to the simulator: body-frame velocity
# (forward, right, down) and yaw rate, what a MAVLink SET_POSITION_TARGET_LOCAL_NED in
# MAV_FRAME_BODY_NED with type_mask 1479 (velocity + yaw rate) carries.
SETPOINT_FIELDS = ("vx_fwd_m_s", "vy_right_m_s", "vz_down_m_s", "yaw_rate_rad_s")


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def body_to_ned(
    yaw_rad: np.ndarray, fwd: np.ndarray, right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate a horizontal body-frame (forward, right) vector into (north, east).

    With yaw clockwise from north: yaw 0 -> forward is north, yaw +pi/2 -> forward is east.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return c * fwd - s * right, s * fwd + c * right


def ned_to_body(
    yaw_rad: np.ndarray, north: np.ndarray, east: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``body_to_ned``: (north, east) -> (forward, right)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return c * north + s * east, -s * north + c * east


_FIELDS_N3 = ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2")
_FIELDS_N2 = ("thrust_acc_ne_m_s2", "vel_int_ne_m_s2")
_FIELDS_N = ("yaw_rad", "yaw_rate_rad_s")


@dataclass
class VehicleState:
    """State of N vehicles (mutable container; the step functions return new ones).

    pos_ned_m (N, 3), vel_ned_m_s (N, 3): NED position and velocity.
    acc_ned_m_s2 (N, 3): NED acceleration dv/dt over the last sub-step.
    yaw_rad (N,) in [-pi, pi), yaw_rate_rad_s (N,).
    Velocity-controller state (zeros when not given, i.e. at rest in still air):
    thrust_acc_ne_m_s2 (N, 2): horizontal acceleration [north, east] the tilted thrust
    produces (jerk-limited; pitch/roll follow from it); vel_int_ne_m_s2 (N, 2): integral
    part of the velocity controller's acceleration command.
    """

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    acc_ned_m_s2: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    thrust_acc_ne_m_s2: np.ndarray | None = None
    vel_int_ne_m_s2: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos = np.asarray(self.pos_ned_m, dtype=np.float64)
        n = pos.shape[0] if pos.ndim == 2 else -1
        for name in _FIELDS_N2:
            if getattr(self, name) is None:
                setattr(self, name, np.zeros((max(n, 0), 2)))
        groups = (
            (_FIELDS_N3, (n, 3), "(N, 3)"),
            (_FIELDS_N2, (n, 2), "(N, 2)"),
            (_FIELDS_N, (n,), "(N,)"),
        )
        for names, shape, label in groups:
            for name in names:
                value = np.asarray(getattr(self, name), dtype=np.float64)
                if value.shape != shape:
                    raise ValueError(
                        f"VehicleState.{name} must have shape {label} with N = {n} "
                        f"(taken from pos_ned_m {pos.shape}), got {value.shape}"
                    )
                setattr(self, name, value)

    @property
    def num_vehicles(self) -> int:
        return self.pos_ned_m.shape[0]

    @classmethod
    def zeros(cls, num_vehicles: int) -> VehicleState:
        """N vehicles at the origin on the ground, at rest, facing north."""
        n = int(num_vehicles)
        return cls(
            pos_ned_m=np.zeros((n, 3)),
            vel_ned_m_s=np.zeros((n, 3)),
            acc_ned_m_s2=np.zeros((n, 3)),
            yaw_rad=np.zeros(n),
            yaw_rate_rad_s=np.zeros(n),
        )

    def copy(self) -> VehicleState:
        return self.select(slice(None))

    def select(self, idx: np.ndarray | slice) -> VehicleState:
        """The vehicles picked by an index array, bool mask or slice (a copy)."""
        out = {}
        for names, tail in ((_FIELDS_N3, (3,)), (_FIELDS_N2, (2,)), (_FIELDS_N, ())):
            for name in names:
                out[name] = getattr(self, name)[idx].reshape((-1,) + tail).copy()
        return VehicleState(**out)
