"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED decoding as PX4 does it, the offboard
signal (proof of life) and the velocity command a setpoint asks for.

Decoding (PX4 mavlink_receiver): type_mask bits are *ignore* flags (X 1, Y 2, Z 4, VX 8,
VY 16, VZ 32, AX 64, AY 128, AZ 256, FORCE 512, YAW 1024, YAW_RATE 2048).

* MAV_FRAME_LOCAL_NED (1): position / velocity / acceleration per axis as given, in NED.
* MAV_FRAME_BODY_NED (8): the velocity (all three components, or none if any VX/VY/VZ
  ignore bit is set) is rotated from body (forward, right, down) into NED by the vehicle's
  yaw *when the message arrives* and then held in NED until the next setpoint; position
  fields are ignored; yaw is an absolute NED yaw; yaw rate as given. MAVSDK's
  set_velocity_body sends BODY_NED with mask 1479 (velocity + yaw rate).
* Any other frame: rejected with STATUSTEXT "SET_POSITION_TARGET_LOCAL_NED coordinate
  frame N unsupported".
* No position, velocity or acceleration left: rejected ("... invalid"). Acceleration with
  the FORCE bit: rejected ("... force not supported"). Stricter than PX4: a used field
  that is NaN/inf rejects the setpoint, and acceleration-only setpoints are rejected (the
  simulated vehicle takes velocity commands); acceleration given with position or velocity
  is ignored.

Proof of life: PX4 counts the offboard signal as present while the newest *valid*
setpoint is younger than COM_OF_LOSS_T (default 1 s); a 2 Hz stream therefore always
keeps it. Rejected setpoints do not count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.control import (
    Limits,
    approach_speed,
    body_to_ned,
    clip_rate,
    clip_velocity,
    position_p,
    yaw_p,
)

IGNORE_X = 1
IGNORE_Y = 2
IGNORE_Z = 4
IGNORE_VX = 8
IGNORE_VY = 16
IGNORE_VZ = 32
IGNORE_AX = 64
IGNORE_AY = 128
IGNORE_AZ = 256
FORCE_SET = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048

MASK_VELOCITY_YAW_RATE = 1479
"""Velocity + yaw rate (MAVSDK set_velocity_body)."""
MASK_VELOCITY_YAW = 2503
"""Velocity + yaw angle (MAVSDK set_velocity_ned)."""
MASK_POSITION_YAW = 2552
"""Position + yaw angle (MAVSDK set_position_ned)."""

FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
FRAME_BODY_NED = mavlink2.MAV_FRAME_BODY_NED

TEXT_INVALID = "SET_POSITION_TARGET_LOCAL_NED invalid"
TEXT_FORCE = "SET_POSITION_TARGET_LOCAL_NED force not supported"

NAN = math.nan


@dataclass(frozen=True)
class Setpoint:
    """A decoded offboard setpoint in NED. NaN marks an axis/quantity not commanded.

    pos_ned_m, vel_ned_m_s: (north, east, down). yaw_rad: absolute heading; yaw_rate_rad_s:
    positive clockwise. received_s: simulated arrival time. frame, type_mask: as sent.
    """

    frame: int
    type_mask: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float
    received_s: float

    @property
    def has_position(self) -> bool:
        return any(math.isfinite(v) for v in self.pos_ned_m)

    @property
    def has_velocity(self) -> bool:
        return any(math.isfinite(v) for v in self.vel_ned_m_s)

    @property
    def commands_vertical(self) -> bool:
        return math.isfinite(self.pos_ned_m[2]) or math.isfinite(self.vel_ned_m_s[2])


def _used(mask: int, bit: int, value: float) -> float:
    return NAN if mask & bit else float(value)


def decode_setpoint(msg, yaw_rad: float, now_s: float) -> Setpoint | str:
    """A :class:`Setpoint` from SET_POSITION_TARGET_LOCAL_NED, or the rejection text.

    ``yaw_rad`` is the vehicle's current yaw, used to rotate BODY_NED velocities.
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame == FRAME_LOCAL_NED:
        pos = (_used(mask, IGNORE_X, msg.x), _used(mask, IGNORE_Y, msg.y),
               _used(mask, IGNORE_Z, msg.z))
        vel = (_used(mask, IGNORE_VX, msg.vx), _used(mask, IGNORE_VY, msg.vy),
               _used(mask, IGNORE_VZ, msg.vz))
        has_acc = (mask & (IGNORE_AX | IGNORE_AY | IGNORE_AZ)) != (
            IGNORE_AX | IGNORE_AY | IGNORE_AZ)
        used = [v for v, bit in zip(pos + vel, (IGNORE_X, IGNORE_Y, IGNORE_Z, IGNORE_VX,
                                                IGNORE_VY, IGNORE_VZ), strict=True)
                if not mask & bit]
    elif frame == FRAME_BODY_NED:
        pos = (NAN, NAN, NAN)
        if mask & (IGNORE_VX | IGNORE_VY | IGNORE_VZ):
            vel = (NAN, NAN, NAN)
            used = []
        else:
            used = [float(msg.vx), float(msg.vy), float(msg.vz)]
            vn, ve = body_to_ned(yaw_rad, used[0], used[1])
            vel = (vn, ve, used[2])
        has_acc = not mask & (IGNORE_AX | IGNORE_AY | IGNORE_AZ)
    else:
        return f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported"
    yaw = _used(mask, IGNORE_YAW, msg.yaw)
    rate = _used(mask, IGNORE_YAW_RATE, msg.yaw_rate)
    used += [v for v, bit in ((yaw, IGNORE_YAW), (rate, IGNORE_YAW_RATE)) if not mask & bit]

    if has_acc and mask & FORCE_SET:
        return TEXT_FORCE
    has_pos = any(not math.isnan(v) for v in pos)
    has_vel = any(not math.isnan(v) for v in vel)
    if not (has_pos or has_vel or has_acc):
        return TEXT_INVALID
    if not all(math.isfinite(v) for v in used):
        return TEXT_INVALID + ": a used field is NaN or infinite"
    if not (has_pos or has_vel):
        return (
            "SET_POSITION_TARGET_LOCAL_NED acceleration-only setpoints are not supported "
            "by the simulator: send velocity or position"
        )
    return Setpoint(frame, mask, pos, vel, yaw, rate, now_s)


@dataclass
class OffboardSignal:
    """Proof of life: the arrival time of the newest valid setpoint."""

    last_valid_s: float | None = None

    def feed(self, now_s: float) -> None:
        self.last_valid_s = now_s

    def fresh(self, now_s: float, timeout_s: float) -> bool:
        """PX4: present while now < last + COM_OF_LOSS_T."""
        return self.last_valid_s is not None and now_s < self.last_valid_s + timeout_s

    def deadline_s(self, timeout_s: float) -> float:
        """When the signal is lost if nothing new arrives (inf if never present)."""
        return math.inf if self.last_valid_s is None else self.last_valid_s + timeout_s


@dataclass(frozen=True)
class Gains:
    """Position and yaw gains (MPC_XY_P, MPC_Z_P, MC_YAW_P) and the decelerations the
    braking profile assumes (m/s^2, rad/s^2; see :func:`control.approach_speed`)."""

    xy: float
    z: float
    yaw: float
    brake_xy: float = 0.0
    brake_z: float = 0.0
    brake_yaw: float = 0.0


class OffboardFollower:
    """Turns the newest setpoint into a clipped NED velocity + yaw-rate command.

    Per axis: position given -> P control on the position error (with a braking profile)
    plus the velocity given as feed-forward; only velocity given -> that velocity;
    neither -> 0 horizontally, and vertically the altitude held from when the vertical
    axis stopped being commanded. Yaw: angle given -> P control (plus a given yaw rate as
    feed-forward); only rate given -> that rate; neither -> 0.
    """

    def __init__(self) -> None:
        self._z_hold: float | None = None

    def command(
        self, sp: Setpoint, pos_ned: tuple[float, float, float], yaw: float,
        gains: Gains, limits: Limits,
    ) -> tuple[float, float, float, float]:
        (pn, pe, pd), (fn, fe, fd) = sp.pos_ned_m, sp.vel_ned_m_s
        fn = fn if math.isfinite(fn) else 0.0
        fe = fe if math.isfinite(fe) else 0.0
        if math.isfinite(pn) and math.isfinite(pe):
            vn, ve, _ = position_p((pn, pe, 0.0), (pos_ned[0], pos_ned[1], 0.0),
                                   gains.xy, 0.0, gains.brake_xy, 0.0)
            vn, ve = vn + fn, ve + fe
        else:
            vn = fn + (approach_speed(pn - pos_ned[0], gains.xy, gains.brake_xy)
                       if math.isfinite(pn) else 0.0)
            ve = fe + (approach_speed(pe - pos_ned[1], gains.xy, gains.brake_xy)
                       if math.isfinite(pe) else 0.0)
        if sp.commands_vertical:
            self._z_hold = None
            vd = fd if math.isfinite(fd) else 0.0
            if math.isfinite(pd):
                vd += approach_speed(pd - pos_ned[2], gains.z, gains.brake_z)
        else:
            if self._z_hold is None:
                self._z_hold = pos_ned[2]
            vd = approach_speed(self._z_hold - pos_ned[2], gains.z, gains.brake_z)
        vn, ve, vd = clip_velocity(vn, ve, vd, limits)
        if math.isfinite(sp.yaw_rad):
            ff = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
            rate = clip_rate(yaw_p(sp.yaw_rad, yaw, gains.yaw, limits.yaw_rate_rad_s,
                                   gains.brake_yaw) + ff, limits.yaw_rate_rad_s)
        elif math.isfinite(sp.yaw_rate_rad_s):
            rate = clip_rate(sp.yaw_rate_rad_s, limits.yaw_rate_rad_s)
        else:
            rate = 0.0
        return vn, ve, vd, rate
