"""What the vehicle flies in the modes that are not offboard: Takeoff, Hold, Position (no
sticks), Land and Return. Targets are captured when a mode is entered; every step turns
them into an NED velocity + yaw-rate command (P control, PX4 gains and limits).

* Takeoff: climb at MPC_TKO_SPEED over the takeoff point to the takeoff altitude
  (MIS_TAKEOFF_ALT above home unless the command gave one); ``takeoff_reached`` tells the
  commander to switch to Hold there, as PX4's navigator does.
* Hold (AUTO.LOITER) and Position without RC: hold where the vehicle stops when braking at
  MPC_ACC_HOR from its current velocity, at the current altitude and heading.
* Land: hold the horizontal position, descend at MPC_LAND_SPEED until touchdown.
* Return (PX4's RTL, multicopter): climb vertically to RTL_RETURN_ALT above home if lower
  (a vehicle higher up returns at its altitude), fly straight home, then land there.
* Hold after DO_REPOSITION: fly to the given point (at the given ground speed, else
  MPC_XY_CRUISE), heading towards it unless a yaw was given, then hold there.
* Mission: :class:`~simvehicle.autopilot.mission_nav.MissionRunner` sets ``target_ned``,
  ``yaw_target``, ``speed_m_s`` and ``phase`` ("takeoff": vertical climb, "land": descend
  at MPC_LAND_SPEED, "goto" / "hold": fly to / hold the target) every step.

Below ``LIFT_CLEAR_M`` above the floor with a target higher up, the horizontal command is
zero: every mode takes off vertically before it moves sideways (as PX4's takeoff does).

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
RTL_CLIMB_ACCEPT_M = 0.15
"""Return's climb is done within this of the return altitude."""
LIFT_CLEAR_M = 0.3
"""Height (m) above the floor below which a climbing vehicle does not move sideways."""
REPOSITION_YAW_MIN_M = 1.0
"""A reposition closer than this keeps the heading (no turn towards a point underneath)."""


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
    xy_max_m_s: float = 12.0


class Navigator:
    """Targets and phase of the current non-offboard mode (one vehicle)."""

    def __init__(self) -> None:
        self.target_ned = (0.0, 0.0, 0.0)
        self.yaw_target = 0.0
        self._rtl_home = (0.0, 0.0, 0.0)
        self.returning = False  # Return: still climbing or flying home (else descending)
        self.rtl_climbing = False
        self.phase = "hold"  # Mission: set by the mission runner
        self.speed_m_s: float | None = None  # horizontal speed other than MPC_XY_CRUISE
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
        rtl_alt_m: float = 0.0,
        home_down_m: float = 0.0,
    ) -> None:
        """Capture the targets of ``mode``. ``hold_target``: hold this point instead of the
        stopping point (used after a takeoff, which holds its target altitude).
        ``rtl_alt_m``: Return's altitude above home (``home_down_m``)."""
        n, e, d = pos_ned
        self.yaw_target = yaw
        self.limiter.reset(vel_ned[0], vel_ned[1])
        self.speed_m_s = None
        self.phase = "hold"
        if mode is FlightMode.AUTO_TAKEOFF:
            self.target_ned = (n, e, -max(takeoff_alt_m, -d))
        elif mode is FlightMode.AUTO_RTL:
            return_d = min(d, home_down_m - rtl_alt_m)
            self.rtl_climbing = return_d < d - RTL_CLIMB_ACCEPT_M
            if self.rtl_climbing:
                self.target_ned = (n, e, return_d)
            else:
                self.target_ned = (home_ne[0], home_ne[1], d)
            self._rtl_home = (home_ne[0], home_ne[1], return_d)
            self.returning = True
        elif hold_target is not None:
            self.target_ned = hold_target
        else:
            sn, se = stopping_point(n, e, vel_ned[0], vel_ned[1], p.acc_hor_m_s2)
            self.target_ned = (sn, se, d)

    def reposition(self, target_ned: tuple[float, float, float], pos_ned, yaw_rad: float | None,
                   speed_m_s: float | None) -> None:
        """Hold flies to ``target_ned`` (DO_REPOSITION); ``yaw_rad`` None: face the target."""
        self.target_ned = target_ned
        self.speed_m_s = speed_m_s
        if yaw_rad is not None:
            self.yaw_target = yaw_rad
        elif math.hypot(target_ned[0] - pos_ned[0], target_ned[1] - pos_ned[1]) > \
                REPOSITION_YAW_MIN_M:
            self.yaw_target = math.atan2(target_ned[1] - pos_ned[1], target_ned[0] - pos_ned[0])

    def takeoff_reached(self, pos_ned: tuple[float, float, float]) -> bool:
        return abs(pos_ned[2] - self.target_ned[2]) <= TAKEOFF_ACCEPT_M

    def is_descending(self, mode: FlightMode) -> bool:
        """True while the mode is landing (Land, Return over home, a mission's landing)."""
        return (mode is FlightMode.AUTO_LAND
                or (mode is FlightMode.AUTO_RTL and not self.returning)
                or (mode is FlightMode.AUTO_MISSION and self.phase == "land"))

    def command(
        self,
        mode: FlightMode,
        pos_ned: tuple[float, float, float],
        yaw: float,
        p: NavParams,
        dt_s: float,
    ) -> tuple[float, float, float, float]:
        """NED velocity (m/s) and yaw rate (rad/s) for one step of ``mode``."""
        n, e, d = pos_ned
        if mode is FlightMode.AUTO_RTL and self.returning:
            if self.rtl_climbing and abs(d - self.target_ned[2]) <= RTL_CLIMB_ACCEPT_M:
                self.rtl_climbing = False
                self.target_ned = self._rtl_home
            tn, te, _ = self.target_ned
            if not self.rtl_climbing and math.hypot(tn - n, te - e) <= RTL_ACCEPT_M:
                self.returning = False
        vn, ve, vd = position_p(self.target_ned, pos_ned, p.xy_p, p.z_p,
                                p.brake_xy_m_s2, p.brake_z_m_s2)
        if self.is_descending(mode):
            vd = p.land_speed_m_s
        elif mode is FlightMode.AUTO_TAKEOFF or (mode is FlightMode.AUTO_MISSION
                                                 and self.phase == "takeoff"):
            vd = max(vd, -p.takeoff_speed_m_s)
        if d > -LIFT_CLEAR_M and self.target_ned[2] < -LIFT_CLEAR_M:
            vn = ve = 0.0  # take off vertically first
        cruise = p.cruise_m_s if self.speed_m_s is None else min(self.speed_m_s, p.xy_max_m_s)
        lim = Limits(cruise, p.up_m_s, p.down_m_s, p.yaw_rate_auto_rad_s)
        vn, ve, vd = clip_velocity(vn, ve, vd, lim)
        vn, ve = self.limiter.apply(vn, ve, p.acc_hor_m_s2, dt_s)
        rate = yaw_p(self.yaw_target, yaw, p.yaw_p, p.yaw_rate_auto_rad_s, p.brake_yaw_rad_s2)
        return vn, ve, vd, rate
