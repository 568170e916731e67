"""What the vehicle flies in the modes that are not offboard: Takeoff, Hold, Position (no
sticks), Land and Return. Targets are captured when a mode is entered; every step turns
them into an NED velocity + yaw-rate command (P control, PX4 gains and limits).

* Takeoff: climb at MPC_TKO_SPEED over the takeoff point to the takeoff altitude
  (MIS_TAKEOFF_ALT above home unless the command gave one); ``takeoff_reached`` tells the
  commander to switch to Hold there, as PX4's navigator does.
* Hold (AUTO.LOITER) and Position without RC: hold where the vehicle stops when braking at
  MPC_ACC_HOR from its current velocity, at the current altitude and heading.
* Land: hold the horizontal position, descend at MPC_LAND_SPEED until touchdown.
* Return: fly at the current altitude straight to home (no climb: indoors), then land.
  (PX4 first climbs to RTL_RETURN_ALT; the room has a ceiling.)

Horizontal commands of these modes are limited to MPC_XY_CRUISE and change at most at
MPC_ACC_HOR; yaw is held with MC_YAW_P, limited to MPC_YAWRAUTO_MAX. Position and yaw P
control use a braking profile (:func:`control.approach_speed`) so they stop at the target
despite the vehicle's acceleration limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from simvehicle.autopilot.control import (
    AccelLimiter,
    Limits,
    clip_velocity,
    position_p,
    stopping_point,
    yaw_p,
)
from simvehicle.autopilot.modes import FlightMode

TAKEOFF_ACCEPT_M = 0.15
"""Takeoff is done when the altitude is within this of the target."""
RTL_ACCEPT_M = 0.3
"""Return starts descending within this horizontal distance of home."""


@dataclass(frozen=True)
class NavParams:
    """The parameter values the navigator uses (read from the store every step)."""

    xy_p: float
    z_p: float
    yaw_p: float
    cruise_m_s: float
    acc_hor_m_s2: float
    up_m_s: float
    down_m_s: float
    takeoff_speed_m_s: float
    land_speed_m_s: float
    yaw_rate_auto_rad_s: float
    brake_xy_m_s2: float = 0.0
    brake_z_m_s2: float = 0.0
    brake_yaw_rad_s2: float = 0.0


class Navigator:
    """Targets and phase of the current non-offboard mode (one vehicle)."""

    def __init__(self) -> None:
        self.target_ned = (0.0, 0.0, 0.0)
        self.yaw_target = 0.0
        self.returning = False  # Return: still flying home (else descending)
        self.limiter = AccelLimiter()

    def enter(
        self,
        mode: FlightMode,
        pos_ned: tuple[float, float, float],
        vel_ned: tuple[float, float, float],
        yaw: float,
        p: NavParams,
        *,
        home_ne: tuple[float, float],
        takeoff_alt_m: float,
        hold_target: tuple[float, float, float] | None = None,
    ) -> None:
        """Capture the targets of ``mode``. ``hold_target``: hold this point instead of the
        stopping point (used after a takeoff, which holds its target altitude)."""
        n, e, d = pos_ned
        self.yaw_target = yaw
        self.limiter.reset(vel_ned[0], vel_ned[1])
        if mode is FlightMode.AUTO_TAKEOFF:
            self.target_ned = (n, e, -max(takeoff_alt_m, -d))
        elif mode is FlightMode.AUTO_RTL:
            self.target_ned = (home_ne[0], home_ne[1], d)
            self.returning = True
        elif hold_target is not None:
            self.target_ned = hold_target
        else:
            sn, se = stopping_point(n, e, vel_ned[0], vel_ned[1], p.acc_hor_m_s2)
            self.target_ned = (sn, se, d)

    def takeoff_reached(self, pos_ned: tuple[float, float, float]) -> bool:
        return abs(pos_ned[2] - self.target_ned[2]) <= TAKEOFF_ACCEPT_M

    def is_descending(self, mode: FlightMode) -> bool:
        """True while the mode is landing (Land, or Return over home)."""
        return mode is FlightMode.AUTO_LAND or (mode is FlightMode.AUTO_RTL and not self.returning)

    def command(
        self,
        mode: FlightMode,
        pos_ned: tuple[float, float, float],
        yaw: float,
        p: NavParams,
        dt_s: float,
    ) -> tuple[float, float, float, float]:
        """NED velocity (m/s) and yaw rate (rad/s) for one step of ``mode``."""
        n, e, _ = pos_ned
        tn, te, _ = self.target_ned
        if mode is FlightMode.AUTO_RTL and self.returning:
            if math.hypot(tn - n, te - e) <= RTL_ACCEPT_M:
                self.returning = False
        vn, ve, vd = position_p(self.target_ned, pos_ned, p.xy_p, p.z_p,
                                p.brake_xy_m_s2, p.brake_z_m_s2)
        if self.is_descending(mode):
            vd = p.land_speed_m_s
        elif mode is FlightMode.AUTO_TAKEOFF:
            vd = max(vd, -p.takeoff_speed_m_s)
        lim = Limits(p.cruise_m_s, p.up_m_s, p.down_m_s, p.yaw_rate_auto_rad_s)
        vn, ve, vd = clip_velocity(vn, ve, vd, lim)
        vn, ve = self.limiter.apply(vn, ve, p.acc_hor_m_s2, dt_s)
        rate = yaw_p(self.yaw_target, yaw, p.yaw_p, p.yaw_rate_auto_rad_s, p.brake_yaw_rad_s2)
        return vn, ve, vd, rate
