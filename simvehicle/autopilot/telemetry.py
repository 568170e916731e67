"""Building each outgoing MAVLink message from a snapshot of the vehicle.

Messages are built with a pymavlink codec used only for encoding (``xxx_encode`` does not
touch sequence numbers; the transport packs each message with its own per-link codec).

Conventions: local NED, origin at the room corner on the floor; yaw clockwise from north.
Roll and pitch are not simulated as states: they are derived from the horizontal
acceleration the velocity controller commands (a multicopter tilts into its acceleration:
pitch = -atan(a_forward / g), roll = atan(a_right / g)).
Geodetic positions use a flat earth around the local origin, whose latitude, longitude and
altitude (AMSL) are the configuration's ``home_*`` values (PX4's GPS_GLOBAL_ORIGIN).

A view's ``pos`` / ``vel`` are the autopilot's *estimate* (see
:mod:`simvehicle.autopilot.estimate`); ``true_pos`` / ``true_vel`` what the sensors see
(GPS_RAW_INT, the lidar). Constant figures below marked "PX4 SITL" are what a PX4 SITL
(SIH quadrotor, default parameters) reported in the recording described in docs/mavlink.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.control import ned_to_body
from simvehicle.autopilot.geo import EARTH_RADIUS_M, FlatEarth  # noqa: F401 (re-export)
from simvehicle.autopilot.modes import (
    FlightMode,
    LandedState,
    base_mode_flags,
    system_status,
)
from simvehicle.autopilot.offboard import (
    IGNORE_AX,
    IGNORE_AY,
    IGNORE_AZ,
    IGNORE_VX,
    IGNORE_VY,
    IGNORE_VZ,
    IGNORE_X,
    IGNORE_Y,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
    IGNORE_Z,
    MASK_VELOCITY_YAW_RATE,
    Setpoint,
)

GRAVITY_M_S2 = 9.80665
STATUSTEXT_LEN = 50

SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink2.MAV_SYS_STATUS_SENSOR_PROXIMITY
)
"""SYS_STATUS sensors reported present, enabled and healthy (gyro, accel, mag and GPS are
what MAVSDK's health checks read)."""
PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK

CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
"""AUTOPILOT_VERSION.capabilities (what the simulator implements of PX4's set)."""
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF
"""Reported as PX4 v1.15.0 release (major, minor, patch, FIRMWARE_VERSION_TYPE_OFFICIAL)."""

ODOMETRY_POS_VAR_M2 = (0.042, 0.042, 0.0085)
"""ODOMETRY position variances x, y, z (m^2): PX4 SITL's in-flight medians."""
ODOMETRY_ATT_VAR_RAD2 = (2.5e-5, 1.7e-5, 0.0018)
"""ODOMETRY roll, pitch, yaw variances (rad^2): PX4 SITL's medians."""
ODOMETRY_VEL_VAR_M2_S2 = (0.009, 0.009, 0.0012)
"""ODOMETRY velocity variances (m^2/s^2): PX4 SITL's medians (EKF2 reports less than
the velocity error it actually has)."""
ESTIMATOR_FLAGS = (
    mavlink2.ESTIMATOR_ATTITUDE | mavlink2.ESTIMATOR_VELOCITY_HORIZ
    | mavlink2.ESTIMATOR_VELOCITY_VERT | mavlink2.ESTIMATOR_POS_HORIZ_REL
    | mavlink2.ESTIMATOR_POS_HORIZ_ABS | mavlink2.ESTIMATOR_POS_VERT_ABS
    | mavlink2.ESTIMATOR_POS_VERT_AGL | mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL
    | mavlink2.ESTIMATOR_PRED_POS_HORIZ_ABS
)
"""ESTIMATOR_STATUS.flags (895): attitude, velocity, relative/absolute position and
height, predicted position all good, as PX4 SITL reports in flight."""
ESTIMATOR_RATIOS = (0.026, 0.011, 0.087, 0.022)
"""pos_horiz, pos_vert, mag, hagl innovation test ratios: PX4 SITL's medians."""
VEL_RATIO_SCALE = 0.13
"""vel_ratio = this x (b_north^2 + b_east^2) / (2 std^2): 0.09 at the median of the
error, PX4 SITL's median vel_ratio."""
HOVER_THRUST = 0.49
"""Normalised collective thrust in hover (PX4 SITL's ATTITUDE_TARGET.thrust median)."""
PWM_DISARMED = 900
PWM_MIN = 1000
PWM_MAX = 2000
MOTORS = 4
VIBRATION_M_S2 = (0.0, 0.1, 1.4)
"""VIBRATION x, y, z (m/s^2), PX4 SITL's levels."""
GPS_EPH_EPV = (70, 110)
"""GPS_RAW_INT HDOP, VDOP x 100 (PX4 SITL)."""
GPS_ACC_MM = (900, 1780, 400)
"""GPS_RAW_INT h_acc, v_acc (mm), vel_acc (mm/s) (PX4 SITL)."""
GPS_SATELLITES = 10
EKF_PERIOD_S = 0.004
"""PX4 SITL's estimator output period (250 Hz): pose messages carry times on this grid."""

BATTERY_CELLS = 4
CELL_EMPTY_V = 3.5
CELL_FULL_V = 4.05
UINT16_MAX = 65535


@dataclass(slots=True)
class VehicleView:
    """What the messages report at one instant. Frames as the module doc says.

    time_s: sample time (simulated s since boot). pos / vel: the estimate; true_pos /
    true_vel: the vehicle as sensors see it; vel_bias: the estimate's velocity error (NED).
    command: the NED velocity (m/s) and yaw rate (rad/s) in force. setpoint: the offboard
    setpoint in force (Offboard only). target_ned: the position the mode steers to (NaN
    where none). in_air: not landed. reset_counter: estimate resets so far (placements).
    """

    time_s: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    failsafe: bool
    offboard_known: bool
    prearm_ok: bool | None  # None until SYS_STATUS needs it (the check costs a little)
    battery_frac: float
    home_ned: tuple[float, float, float]
    command: tuple[float, float, float, float]
    setpoint: Setpoint | None
    true_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    true_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_bias_std: float = 0.0
    target_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    in_air: bool = False
    home_time_s: float = 0.0
    reset_counter: int = 0

    @property
    def roll_pitch(self) -> tuple[float, float]:
        fwd, right = ned_to_body(self.yaw, self.acc[0], self.acc[1])
        return math.atan2(right, GRAVITY_M_S2), -math.atan2(fwd, GRAVITY_M_S2)


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the ZYX (yaw, pitch, roll) rotation body -> NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class Telemetry:
    """Message builders of one vehicle. ``codec``: pymavlink MAVLink used for encoding."""

    def __init__(self, codec, *, system_id: int, home_lat_deg: float, home_lon_deg: float,
                 home_alt_m: float, unix_time_at_boot_s: float | None,
                 origin_ne_m: tuple[float, float] = (0.0, 0.0)) -> None:
        self.codec = codec
        self.system_id = system_id
        self.lat0 = home_lat_deg
        self.lon0 = home_lon_deg
        self.alt0 = home_alt_m
        self.unix_time_at_boot_s = unix_time_at_boot_s
        self.geo = FlatEarth(home_lat_deg, home_lon_deg, home_alt_m, origin_ne_m)
        self._on, self._oe = origin_ne_m
        self._statustext_id = 0

    # ------------------------------------------------------------------ geodesy
    def to_global(self, n: float, e: float, d: float) -> tuple[int, int, int]:
        """(lat 1e7 deg, lon 1e7 deg, alt mm AMSL) of a local NED point (flat earth)."""
        return self.geo.to_global(n, e, d)

    # ------------------------------------------------------------------ state
    def heartbeat(self, v: VehicleView):
        return self.codec.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_PX4,
            base_mode_flags(v.mode, v.armed, v.offboard_known),
            v.mode.custom_mode,
            system_status(v.armed, v.failsafe, v.mode),
            3,
        )

    def sys_status(self, v: VehicleView):
        present = SENSORS | PREARM
        health = SENSORS | (PREARM if v.prearm_ok else 0)
        return self.codec.sys_status_encode(
            present, present, health, 0, self.battery_mv(v.battery_frac), -1,
            int(round(100 * v.battery_frac)), 0, 0, 0, 0, 0, 0,
        )

    def extended_sys_state(self, v: VehicleView):
        return self.codec.extended_sys_state_encode(
            mavlink2.MAV_VTOL_STATE_UNDEFINED, int(v.landed_state)
        )

    def attitude(self, v: VehicleView):
        roll, pitch = v.roll_pitch
        return self.codec.attitude_encode(
            _ms(v.time_s), roll, pitch, v.yaw, 0.0, 0.0, v.yaw_rate
        )

    def attitude_quaternion(self, v: VehicleView):
        roll, pitch = v.roll_pitch
        q = euler_to_quaternion(roll, pitch, v.yaw)
        return self.codec.attitude_quaternion_encode(
            _ms(v.time_s), q[0], q[1], q[2], q[3], 0.0, 0.0, v.yaw_rate
        )

    def _local(self, p: tuple[float, float, float]) -> tuple[float, float, float]:
        """Room frame -> the reported local frame (see :mod:`simvehicle.autopilot.geo`)."""
        return p[0] - self._on, p[1] - self._oe, p[2]

    def local_position_ned(self, v: VehicleView):
        return self.codec.local_position_ned_encode(_ms(v.time_s), *self._local(v.pos), *v.vel)

    def odometry(self, v: VehicleView):
        """As PX4 (streams/ODOMETRY.hpp): pose and velocity in local NED (frame_id and
        child_frame_id LOCAL_NED), time_usec the estimate's sample time, variances on the
        covariance diagonals (indices 0, 6, 11, 15, 18, 20; 0 elsewhere, as received from
        PX4 SITL), estimator_type AUTOPILOT, quality 0 (unknown)."""
        roll, pitch = v.roll_pitch
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k, var in zip((0, 6, 11), ODOMETRY_POS_VAR_M2, strict=True):
            pose_cov[k] = var
        for k, var in zip((15, 18, 20), ODOMETRY_ATT_VAR_RAD2, strict=True):
            pose_cov[k] = var
        for k, var in zip((0, 6, 11), ODOMETRY_VEL_VAR_M2_S2, strict=True):
            vel_cov[k] = var
        return self.codec.odometry_encode(
            _us(v.time_s), mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED,
            *self._local(v.pos), list(euler_to_quaternion(roll, pitch, v.yaw)), *v.vel,
            0.0, 0.0, v.yaw_rate, pose_cov, vel_cov, v.reset_counter % 256,
            mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0,
        )

    def global_position_int(self, v: VehicleView):
        lat, lon, alt = self.to_global(*v.pos)
        rel = int(round((v.home_ned[2] - v.pos[2]) * 1e3))
        hdg = int(round(math.degrees(v.yaw) * 100)) % 36000
        return self.codec.global_position_int_encode(
            _ms(v.time_s), lat, lon, alt, rel,
            int(round(v.vel[0] * 100)), int(round(v.vel[1] * 100)),
            int(round(v.vel[2] * 100)), hdg,
        )

    def home_position(self, v: VehicleView):
        lat, lon, alt = self.to_global(*v.home_ned)
        return self.codec.home_position_encode(  # time_usec: when home was set (as PX4)
            lat, lon, alt, *self._local(v.home_ned), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            _us(v.home_time_s)
        )

    def gps_global_origin(self, v: VehicleView):
        lat, lon, alt = self.to_global(self._on, self._oe, 0.0)
        return self.codec.gps_global_origin_encode(lat, lon, alt, _us(v.time_s))

    @staticmethod
    def battery_mv(frac: float) -> int:
        return int(round(BATTERY_CELLS * (CELL_EMPTY_V + frac * (CELL_FULL_V - CELL_EMPTY_V))
                         * 1000))

    def battery_status(self, v: VehicleView):
        voltages = [min(self.battery_mv(v.battery_frac), UINT16_MAX - 1)] + [UINT16_MAX] * 9
        charge = (mavlink2.MAV_BATTERY_CHARGE_STATE_OK if v.battery_frac > 0.15
                  else mavlink2.MAV_BATTERY_CHARGE_STATE_LOW)
        return self.codec.battery_status_encode(
            0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO,
            32767, voltages, -1, -1, -1, int(round(100 * v.battery_frac)), 0, charge,
        )

    def system_time(self, v: VehicleView, now_s: float):
        unix_us = 0
        if self.unix_time_at_boot_s is not None:
            unix_us = int((self.unix_time_at_boot_s + now_s) * 1e6)
        return self.codec.system_time_encode(unix_us, _ms(now_s))

    def timesync_request(self, now_s: float):
        return self.codec.timesync_encode(0, _ns(now_s))

    def timesync_reply(self, now_s: float, ts1: int):
        return self.codec.timesync_encode(_ns(now_s), int(ts1))

    def vfr_hud(self, v: VehicleView):
        """HUD values: ground speed (m/s), heading (deg 0..359), throttle (% of hover
        thrust: 50 when flying, 0 disarmed), altitude AMSL (m), climb rate (m/s, up)."""
        speed = math.hypot(v.vel[0], v.vel[1])
        heading = int(round(math.degrees(v.yaw))) % 360
        throttle = 50 if v.armed else 0
        return self.codec.vfr_hud_encode(speed, speed, heading, throttle,
                                         self.alt0 - v.pos[2], -v.vel[2])

    def altitude(self, v: VehicleView):
        """ALTITUDE: AMSL from home altitude; local = -z; relative to home; the floor is
        flat, so terrain altitude and bottom clearance are the height above z = 0."""
        amsl = self.alt0 - v.pos[2]
        height = -v.pos[2]
        return self.codec.altitude_encode(_us(v.time_s), amsl, amsl, height,
                                          v.home_ned[2] - v.pos[2], height, height)

    def highres_imu(self, v: VehicleView):
        """HIGHRES_IMU in body FRD: specific force (m/s^2; -9.81 on z when hovering level),
        body rates (rad/s; only yaw rate is simulated), a level magnetometer field
        (gauss, 0.2 G horizontal, 0.4 G down) turned by yaw, pressure from altitude."""
        fwd, right = ned_to_body(v.yaw, v.acc[0], v.acc[1])
        mag_n, mag_d = 0.2, 0.4
        mag_fwd, mag_right = ned_to_body(v.yaw, mag_n, 0.0)
        amsl = self.alt0 - v.true_pos[2]
        return self.codec.highres_imu_encode(
            _us(v.time_s), fwd, right, v.acc[2] - GRAVITY_M_S2, 0.0, 0.0, v.yaw_rate,
            mag_fwd, mag_right, mag_d, pressure_hpa(amsl), 0.0, amsl, 25.0, 0x1FFF, 0)

    def scaled_pressure(self, v: VehicleView):
        """Barometer: ISA pressure (hPa) and temperature (cdegC) at the true AMSL altitude
        (15 degC at sea level, -6.5 K/km: 11.8 degC at PX4 SITL's 488 m home, as it
        reports)."""
        amsl = self.alt0 - v.true_pos[2]
        temperature = int(round((15.0 - 0.0065 * amsl) * 100.0))
        return self.codec.scaled_pressure_encode(_ms(v.time_s), pressure_hpa(amsl), 0.0,
                                                 temperature, 0)

    def gps_raw_int(self, v: VehicleView):
        """A 3D fix at the true position and velocity (the GNSS receiver sees the vehicle,
        not the estimate); accuracies as PX4 SITL's simulated GPS reports them."""
        lat, lon, alt = self.to_global(*v.true_pos)
        vn, ve = v.true_vel[0], v.true_vel[1]
        speed = math.hypot(vn, ve)
        cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if speed > 0.0 else 0
        h_acc, v_acc, vel_acc = GPS_ACC_MM
        return self.codec.gps_raw_int_encode(
            _us(v.time_s), mavlink2.GPS_FIX_TYPE_3D_FIX, lat, lon, alt, *GPS_EPH_EPV,
            int(round(speed * 100.0)), cog, GPS_SATELLITES, alt, h_acc, v_acc, vel_acc, 0, 0)

    def estimator_status(self, v: VehicleView):
        """EKF2 health: every solution flag good; vel_ratio follows the velocity error
        (VEL_RATIO_SCALE), the other test ratios are PX4 SITL's medians; accuracies are the
        square roots of the ODOMETRY position variances (0.29 m, 0.09 m, as PX4 reports)."""
        b, std = v.vel_bias, v.vel_bias_std
        vel_ratio = 0.0
        if std > 0.0:
            vel_ratio = min(1.0, VEL_RATIO_SCALE * (b[0] ** 2 + b[1] ** 2) / (2.0 * std * std))
        var_n, var_e, var_d = ODOMETRY_POS_VAR_M2
        return self.codec.estimator_status_encode(
            _us(v.time_s), ESTIMATOR_FLAGS, vel_ratio, *ESTIMATOR_RATIOS, math.nan,
            math.sqrt(var_n + var_e), math.sqrt(var_d))

    def thrust(self, v: VehicleView) -> float:
        """Normalised collective thrust: hover thrust scaled by the vertical specific
        force over g (0 disarmed or on the ground)."""
        if not (v.armed and v.in_air):
            return 0.0
        return min(max(HOVER_THRUST * (GRAVITY_M_S2 - v.acc[2]) / GRAVITY_M_S2, 0.0), 1.0)

    def attitude_target(self, v: VehicleView):
        """The attitude the rate controller is asked for: the reported tilt, the current
        heading, the commanded yaw rate and the collective thrust (type_mask 0)."""
        roll, pitch = v.roll_pitch
        q = euler_to_quaternion(roll, pitch, v.yaw)
        return self.codec.attitude_target_encode(
            _ms(v.time_s), 0, list(q), 0.0, 0.0, v.command[3] if v.armed else 0.0,
            self.thrust(v))

    def servo_output_raw(self, v: VehicleView):
        """Four motor PWMs (1000 + 1000 x thrust, split by the commanded yaw rate as a
        quad X mixes yaw: motors 1, 2 spin one way, 3, 4 the other); 900 disarmed and on
        the unused outputs 5..16, as PX4 SITL."""
        if not v.armed:
            pwm = [PWM_DISARMED] * MOTORS
        else:
            base = PWM_MIN + (PWM_MAX - PWM_MIN) * max(self.thrust(v), 0.1)
            split = 20.0 * max(min(v.command[3], 1.0), -1.0)
            pwm = [int(round(min(max(base + d, PWM_MIN), PWM_MAX)))
                   for d in (split, split, -split, -split)]
        return self.codec.servo_output_raw_encode(_us(v.time_s), 0, *pwm,
                                                  *([PWM_DISARMED] * 12))

    def vibration(self, v: VehicleView):
        return self.codec.vibration_encode(_us(v.time_s), *VIBRATION_M_S2, 0, 0, 0)

    def mission_current_of(self, status: tuple[int, int, int]):
        """MISSION_CURRENT from (current seq, item count, MISSION_STATE); no mission: seq 0,
        total 0, MISSION_STATE_NO_MISSION."""
        seq, total, state = status
        return self.codec.mission_current_encode(seq, total, state, 0)

    def position_target_global_int(self, v: VehicleView):
        """The position the mode steers to (GLOBAL_INT, AMSL; the vehicle's own position
        where it has none), with the commanded velocity and yaw rate."""
        target = tuple(t if math.isfinite(t) else p for t, p in zip(v.target_ned, v.pos,
                                                                      strict=True))
        lat, lon, alt_mm = self.to_global(*target)
        vn, ve, vd, rate = v.command
        return self.codec.position_target_global_int_encode(
            _ms(v.time_s), mavlink2.MAV_FRAME_GLOBAL_INT, 0, lat, lon, alt_mm / 1000.0,
            vn, ve, vd, 0.0, 0.0, 0.0, v.yaw, rate)

    def ping_request(self, now_s: float, seq: int):
        """PX4 pings every link once a second (target 0/0: a request)."""
        return self.codec.ping_encode(_us(now_s), seq & 0xFFFFFFFF, 0, 0)

    def position_target_local_ned(self, v: VehicleView):
        sp = v.setpoint
        if v.mode is FlightMode.OFFBOARD and sp is not None:
            mask = IGNORE_AX | IGNORE_AY | IGNORE_AZ
            for value, bit in zip(sp.pos_ned_m + sp.vel_ned_m_s,
                                  (IGNORE_X, IGNORE_Y, IGNORE_Z, IGNORE_VX, IGNORE_VY,
                                   IGNORE_VZ), strict=True):
                if math.isnan(value):
                    mask |= bit
            if math.isnan(sp.yaw_rad):
                mask |= IGNORE_YAW
            if math.isnan(sp.yaw_rate_rad_s):
                mask |= IGNORE_YAW_RATE
            return self.codec.position_target_local_ned_encode(
                _ms(v.time_s), mavlink2.MAV_FRAME_LOCAL_NED, mask,
                *self._local(sp.pos_ned_m), *sp.vel_ned_m_s, math.nan, math.nan, math.nan,
                sp.yaw_rad, sp.yaw_rate_rad_s,
            )
        vn, ve, vd, rate = v.command
        return self.codec.position_target_local_ned_encode(
            _ms(v.time_s), mavlink2.MAV_FRAME_LOCAL_NED, MASK_VELOCITY_YAW_RATE,
            math.nan, math.nan, math.nan, vn, ve, vd, math.nan, math.nan, math.nan,
            math.nan, rate,
        )

    # ------------------------------------------------------------------ ranges
    def obstacle_distance(self, time_s: float, fields: dict):
        return self.codec.obstacle_distance_encode(_us(time_s), **fields)

    def distance_sensors(
        self, time_s: float, current_cm: np.ndarray, quality: np.ndarray,
        orientations: tuple[int, ...], min_cm: int, max_cm: int, noise_std_m: float,
        fov_rad: float,
    ) -> list:
        cov = min(254, int(round((noise_std_m * 100.0) ** 2)))
        t = _ms(time_s)
        return [
            self.codec.distance_sensor_encode(
                t, min_cm, max_cm, int(current_cm[i]), mavlink2.MAV_DISTANCE_SENSOR_LASER,
                i, int(orientation), cov, fov_rad, 0.0, [0.0, 0.0, 0.0, 0.0],
                int(quality[i]),
            )
            for i, orientation in enumerate(orientations)
        ]

    # ------------------------------------------------------------------ on request
    def autopilot_version(self):
        uid = 0x7561760000000000 | self.system_id
        return self.codec.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, uid,
        )

    def statustexts(self, severity: int, text: str) -> list:
        """STATUSTEXT(s) for ``text``: one message up to 50 bytes, else 50-byte chunks with
        a shared non-zero id and increasing chunk_seq (MAVLink 2 statustext chunking)."""
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= STATUSTEXT_LEN:
            return [self.codec.statustext_encode(severity, raw, 0, 0)]
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
        if len(chunks[-1]) == STATUSTEXT_LEN:
            chunks.append(b"")  # the last chunk must carry the terminating NUL
        return [self.codec.statustext_encode(severity, c, self._statustext_id, k)
                for k, c in enumerate(chunks)]

    def named_value_int(self, now_s: float, name: str, value: int):
        return self.codec.named_value_int_encode(_ms(now_s), name.encode("ascii")[:10],
                                                 int(value))

    def named_value_float(self, now_s: float, name: str, value: float):
        return self.codec.named_value_float_encode(_ms(now_s), name.encode("ascii")[:10],
                                                   float(value))


def pressure_hpa(amsl_m: float) -> float:
    """ISA static pressure (hPa) at an altitude AMSL (m)."""
    return 1013.25 * (1.0 - 2.25577e-5 * amsl_m) ** 5.25588


def estimate_time(now_s: float) -> float:
    """The newest estimator output time at or before ``now_s`` (EKF_PERIOD_S grid)."""
    return math.floor(now_s / EKF_PERIOD_S + 1e-6) * EKF_PERIOD_S


def _ms(t_s: float) -> int:
    return int(t_s * 1000.0 + 1e-6) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return int(t_s * 1e6 + 1e-3)


def _ns(t_s: float) -> int:
    return int(t_s * 1e9 + 0.5)
