"""Small controllers that turn targets into the NED velocity + yaw-rate commands the
physics takes (after rotation into body FRD by the current yaw).

Frames: NED (north, east, down) in m and m/s; yaw clockwise from north in rad; positive
yaw rate turns clockwise seen from above. All functions work on plain floats (one vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Limits:
    """Setpoint limits: horizontal speed (norm), climb and descent speed, yaw rate."""

    xy_m_s: float
    up_m_s: float
    down_m_s: float
    yaw_rate_rad_s: float


def wrap_pi(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def clip_velocity(vn: float, ve: float, vd: float, lim: Limits) -> tuple[float, float, float]:
    """Scale the horizontal part to at most ``lim.xy_m_s``; clip vd to [-up, +down]."""
    speed = math.hypot(vn, ve)
    if speed > lim.xy_m_s:
        scale = lim.xy_m_s / speed if speed > 0.0 else 0.0
        vn, ve = vn * scale, ve * scale
    vd = min(max(vd, -lim.up_m_s), lim.down_m_s)
    return vn, ve, vd


def clip_rate(rate: float, max_rate: float) -> float:
    return min(max(rate, -max_rate), max_rate)


def approach_speed(error: float, gain: float, brake_acc: float) -> float:
    """P control that can still stop: ``gain * error``, limited in size to
    ``sqrt(2 * brake_acc * |error|)`` (the speed from which braking at ``brake_acc`` stops
    at the target). Near the target it is plain P control; far away it keeps a large
    gain from overshooting a vehicle with a limited acceleration."""
    speed = gain * error
    if brake_acc > 0.0:
        cap = math.sqrt(2.0 * brake_acc * abs(error))
        if abs(speed) > cap:
            speed = math.copysign(cap, error)
    return speed


def position_p(
    target_ned: tuple[float, float, float], pos_ned: tuple[float, float, float],
    gain_xy: float, gain_z: float, brake_xy: float, brake_z: float,
) -> tuple[float, float, float]:
    """Velocity towards a position: :func:`approach_speed` on the horizontal distance
    (direction kept) and on the vertical error."""
    dn, de = target_ned[0] - pos_ned[0], target_ned[1] - pos_ned[1]
    dist = math.hypot(dn, de)
    if dist > 0.0:
        speed = approach_speed(dist, gain_xy, brake_xy)
        vn, ve = dn / dist * speed, de / dist * speed
    else:
        vn = ve = 0.0
    return vn, ve, approach_speed(target_ned[2] - pos_ned[2], gain_z, brake_z)


def yaw_p(yaw_target: float, yaw: float, gain: float, max_rate: float,
          brake_acc: float = 0.0) -> float:
    """Yaw rate towards ``yaw_target`` the short way round, limited to ``max_rate``
    (and by a braking profile at ``brake_acc`` rad/s^2 when given)."""
    return clip_rate(approach_speed(wrap_pi(yaw_target - yaw), gain, brake_acc), max_rate)


def ned_to_body(yaw_rad: float, vn: float, ve: float) -> tuple[float, float]:
    """(north, east) -> (forward, right) for a vehicle with heading ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * vn + s * ve, -s * vn + c * ve


def body_to_ned(yaw_rad: float, fwd: float, right: float) -> tuple[float, float]:
    """(forward, right) -> (north, east); inverse of :func:`ned_to_body`."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * fwd - s * right, s * fwd + c * right


def stopping_point(
    n: float, e: float, vn: float, ve: float, acc_m_s2: float
) -> tuple[float, float]:
    """Where a vehicle at (n, e) moving at (vn, ve) stops braking at ``acc_m_s2``."""
    speed = math.hypot(vn, ve)
    if speed < 1e-6 or acc_m_s2 <= 0.0:
        return n, e
    dist = speed * speed / (2.0 * acc_m_s2)
    return n + vn / speed * dist, e + ve / speed * dist


class AccelLimiter:
    """Limits how fast a horizontal velocity command may change (norm of dv/dt).

    Used by the auto modes so they accelerate at MPC_ACC_HOR like PX4's trajectory
    generator; offboard setpoints bypass it (PX4 follows them directly).
    """

    def __init__(self) -> None:
        self.vn = 0.0
        self.ve = 0.0

    def reset(self, vn: float, ve: float) -> None:
        self.vn, self.ve = vn, ve

    def apply(self, vn: float, ve: float, acc_m_s2: float, dt_s: float) -> tuple[float, float]:
        dn, de = vn - self.vn, ve - self.ve
        step = math.hypot(dn, de)
        max_step = acc_m_s2 * dt_s
        if step > max_step > 0.0:
            dn, de = dn * max_step / step, de * max_step / step
        self.vn += dn
        self.ve += de
        return self.vn, self.ve
