"""Snapshots of the vehicle and the stream / requested messages built from them.

One :class:`VehicleView` is taken per sample time (cached until time moves on): the last
physics step's state moved on to that time with its velocity and yaw rate, so pose
messages between steps are smooth and every one carries its own time. Sample times are
PX4's: the newest estimator output at or before now, on PX4 SITL's 4 ms (250 Hz) grid
(``telemetry.estimate_time``); ODOMETRY carries the sample one output earlier (PX4 sends
its ``timestamp_sample``: 4 ms before LOCAL_POSITION_NED's time, the recording's median),
each message its own pose at its own time. The lidar is cast at the true pose once per
sample time (OBSTACLE_DISTANCE and DISTANCE_SENSOR share the scan). With sensor noise
configured, the state comes from the physics' noisy ``measured()``. In the air the pose
messages report the estimate (:mod:`simvehicle.autopilot.estimate`): the position plus
white jitter, the velocity plus the flight's velocity error b and jitter; on the ground
the estimate is exact.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar as lidar_mod
from simvehicle.autopilot.commander import Commander
from simvehicle.autopilot.estimate import Jitter
from simvehicle.autopilot.flight import Flight
from simvehicle.autopilot.modes import FlightMode
from simvehicle.autopilot.params import ParamStore
from simvehicle.autopilot.streams import STREAM_NAMES
from simvehicle.autopilot.telemetry import EKF_PERIOD_S, Telemetry, VehicleView, estimate_time
from simvehicle.lidar import LidarConfig


class Reporter:
    """Builds outgoing messages from the flight and commander state (one vehicle)."""

    def __init__(self, flight: Flight, commander: Commander, params: ParamStore,
                 telemetry: Telemetry, *, lidar: LidarConfig,
                 orientations: tuple[int, ...], sensor_noise: bool,
                 rng: np.random.Generator, jitter: Jitter | None = None) -> None:
        self.flight = flight
        self.commander = commander
        self.params = params
        self.telemetry = telemetry
        self.lidar = lidar
        self.orientations = orientations
        self.sensor_noise = sensor_noise
        self.rng = rng
        self.jitter = jitter
        self.reset_counter = 0
        """ODOMETRY.reset_counter: the estimate jumps when sim control moves the vehicle."""
        self._ping_seq = 0
        self.mission_status = None
        """Callable -> MISSION_CURRENT's (seq, total, state); set by the autopilot core."""
        self._views: dict[float, VehicleView] = {}
        self._views_at = -1.0
        self._scan: tuple[tuple, LidarConfig, np.ndarray] | None = None

    def invalidate(self) -> None:
        """Forget cached snapshots (the vehicle was moved or the room changed)."""
        self._views = {}
        self._scan = None
        self.reset_counter += 1

    def view(self, t_s: float, sample_s: float, now_s: float | None = None) -> VehicleView:
        """Snapshot at sample time ``t_s`` taken at ``now_s`` (default ``t_s``);
        ``sample_s`` is the time of the last physics step. Cached while now stays."""
        now = t_s if now_s is None else now_s
        if now != self._views_at:
            self._views = {}
            self._views_at = now
        cached = self._views.get(t_s)
        if cached is not None:
            return cached
        f = self.flight
        phys = f.physics
        state = phys.measured() if self.sensor_noise else phys.state
        pos = state.pos_ned_m[0]
        vel = state.vel_ned_m_s[0]
        acc = state.acc_ned_m_s2[0]
        lag = 0.0 if f.idle else t_s - sample_s  # frozen: the clock stopped at t_s
        rate = float(state.yaw_rate_rad_s[0])
        yaw = (float(state.yaw_rad[0]) + rate * lag + math.pi) % (2 * math.pi) - math.pi
        com = self.commander
        true_pos = (float(pos[0] + vel[0] * lag), float(pos[1] + vel[1] * lag),
                    min(float(pos[2] + vel[2] * lag), 0.0))
        true_vel = (float(vel[0]), float(vel[1]), float(vel[2]))
        in_air = not com.landed
        b = f.bias.value
        est_pos, est_vel = true_pos, true_vel
        if in_air:
            (jn, je, jd), (wn, we, wd) = (self.jitter.draw() if self.jitter is not None
                                          else Jitter.ZERO)
            est_pos = (true_pos[0] + jn, true_pos[1] + je, min(true_pos[2] + jd, 0.0))
            est_vel = (true_vel[0] + b[0] + wn, true_vel[1] + b[1] + we,
                       true_vel[2] + b[2] + wd)
        view = VehicleView(
            time_s=t_s,
            pos=est_pos,
            vel=est_vel,
            acc=(float(acc[0]), float(acc[1]), float(acc[2])),
            yaw=yaw,
            yaw_rate=rate,
            armed=com.armed,
            mode=com.mode,
            landed_state=com.landed_state(f.descending),
            failsafe=com.failsafe is not None,
            offboard_known=f.setpoint is not None,
            prearm_ok=None,
            battery_frac=f.battery_frac,
            home_ned=f.home_ned,
            command=f.command_ned,
            setpoint=f.setpoint,
            true_pos=true_pos,
            true_vel=true_vel,
            vel_bias=b,
            vel_bias_std=f.bias.config.vel_std_m_s,
            target_ned=self._target(),
            in_air=in_air,
            home_time_s=f.home_time_s,
            reset_counter=self.reset_counter,
        )
        self._views[t_s] = view
        return view

    def _target(self) -> tuple[float, float, float]:
        """Where the current mode steers (NaN per axis where it steers no position)."""
        f = self.flight
        if self.commander.mode is FlightMode.OFFBOARD:
            sp = f.setpoint
            return sp.pos_ned_m if sp is not None else (math.nan, math.nan, math.nan)
        return f.nav.target_ned

    def lidar_config(self) -> LidarConfig:
        """The configured lidar with SIM_LIDAR_NOISE / SIM_LIDAR_DROP applied."""
        cfg = self.lidar
        noise, drop = self.params.get("SIM_LIDAR_NOISE"), self.params.get("SIM_LIDAR_DROP")
        if noise != cfg.noise_std_m or drop != cfg.dropout_prob:
            cfg = replace(cfg, noise_std_m=noise, dropout_prob=drop)
        return cfg

    def scan(self, view: VehicleView) -> tuple[np.ndarray, LidarConfig]:
        """Lidar ranges (1, B) at the view's pose, cast once per instant."""
        cfg = self.lidar_config()
        cached = self._scan
        key = (view.time_s, view.true_pos[0], view.true_pos[1], view.yaw)
        if cached is not None and cached[0] == key and cached[1] == cfg:
            return cached[2], cfg
        people = self.flight.people
        ranges = lidar_mod.cast(self.flight.scenario.geometry, np.array([view.true_pos[:2]]),
                                np.array([view.yaw]), cfg, self.rng,
                                movers=None if people is None else people.movers())
        self._scan = (key, cfg, ranges)
        return ranges, cfg

    def requested(self, msg_id: int, now_s: float, sample_s: float) -> list | None:
        """Messages a MAV_CMD_REQUEST_MESSAGE asks for (None: not available -> DENIED)."""
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self.telemetry.autopilot_version()]
        name = STREAM_NAMES.get(msg_id)
        if name is None:
            return None
        return self.stream_messages(name, now_s, sample_s)

    def stream_messages(self, name: str, now_s: float, sample_s: float) -> list:
        """The message(s) of stream ``name`` now (DISTANCE_SENSOR: one per sensor)."""
        t = self.telemetry
        if name == "TIMESYNC":
            return [t.timesync_request(now_s)]
        if name == "PING":
            self._ping_seq += 1
            return [t.ping_request(now_s, self._ping_seq - 1)]
        stamp = estimate_time(now_s)
        if name == "ODOMETRY":
            stamp = max(stamp - EKF_PERIOD_S, 0.0)
        v = self.view(stamp, sample_s, now_s)
        builder = _SIMPLE.get(name)
        if builder is not None:
            return [builder(t, v)]
        if name == "MISSION_CURRENT":
            status = self.mission_status() if self.mission_status is not None else (
                0, 0, mavlink2.MISSION_STATE_NO_MISSION)
            return [t.mission_current_of(status)]
        if name == "SYS_STATUS":
            if v.prearm_ok is None:
                v.prearm_ok = not self.flight.prearm_failures(now_s)
            return [t.sys_status(v)]
        if name == "SYSTEM_TIME":
            return [t.system_time(v, now_s)]
        scan, cfg = self.scan(v)
        if name == "OBSTACLE_DISTANCE":
            od = lidar_mod.to_obstacle_distance(scan, cfg)
            return [t.obstacle_distance(now_s, od.message_fields(0))]
        if name == "DISTANCE_SENSOR":
            orient = self.orientations
            cm = lidar_mod.to_distance_sensors(scan, cfg, orient)[0]
            if cfg.dropout_prob > 0.0:
                quality = lidar_mod.distance_sensor_signal_quality(scan, cfg, orient)[0]
            else:  # no dropouts: every cone has returns
                quality = (lidar_mod.SIGNAL_QUALITY_GOOD,) * len(orient)
            return t.distance_sensors(
                now_s, cm, quality, orient, cfg.min_distance_cm, cfg.max_distance_cm,
                cfg.noise_std_m, math.radians(lidar_mod.DISTANCE_SENSOR_FOV_DEG),
            )
        raise KeyError(f"no builder for stream {name}")


_SIMPLE = {
    "HEARTBEAT": Telemetry.heartbeat,
    "ATTITUDE": Telemetry.attitude,
    "ATTITUDE_QUATERNION": Telemetry.attitude_quaternion,
    "LOCAL_POSITION_NED": Telemetry.local_position_ned,
    "GLOBAL_POSITION_INT": Telemetry.global_position_int,
    "ODOMETRY": Telemetry.odometry,
    "EXTENDED_SYS_STATE": Telemetry.extended_sys_state,
    "HOME_POSITION": Telemetry.home_position,
    "BATTERY_STATUS": Telemetry.battery_status,
    "POSITION_TARGET_LOCAL_NED": Telemetry.position_target_local_ned,
    "GPS_GLOBAL_ORIGIN": Telemetry.gps_global_origin,
    "VFR_HUD": Telemetry.vfr_hud,
    "ALTITUDE": Telemetry.altitude,
    "HIGHRES_IMU": Telemetry.highres_imu,
    "ESTIMATOR_STATUS": Telemetry.estimator_status,
    "ATTITUDE_TARGET": Telemetry.attitude_target,
    "GPS_RAW_INT": Telemetry.gps_raw_int,
    "SCALED_PRESSURE": Telemetry.scaled_pressure,
    "SERVO_OUTPUT_RAW": Telemetry.servo_output_raw,
    "VIBRATION": Telemetry.vibration,
    "POSITION_TARGET_GLOBAL_INT": Telemetry.position_target_global_int,
}
