"""Snapshots of the vehicle and the stream / requested messages built from them.

One :class:`VehicleView` is taken per instant (cached until time moves on): the last
physics step's state moved on to the current time with its velocity and yaw rate, so pose
messages between steps are smooth and every one carries its own ``time_boot_ms``. The
lidar is cast at that pose once per instant (OBSTACLE_DISTANCE and DISTANCE_SENSOR share
the scan). With sensor noise configured, the state comes from the physics' noisy
``measured()``.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar as lidar_mod
from simvehicle.autopilot.commander import Commander
from simvehicle.autopilot.flight import Flight
from simvehicle.autopilot.params import ParamStore
from simvehicle.autopilot.streams import STREAM_NAMES
from simvehicle.autopilot.telemetry import Telemetry, VehicleView
from simvehicle.lidar import LidarConfig


class Reporter:
    """Builds outgoing messages from the flight and commander state (one vehicle)."""

    def __init__(self, flight: Flight, commander: Commander, params: ParamStore,
                 telemetry: Telemetry, *, lidar: LidarConfig,
                 orientations: tuple[int, ...], sensor_noise: bool,
                 rng: np.random.Generator) -> None:
        self.flight = flight
        self.commander = commander
        self.params = params
        self.telemetry = telemetry
        self.lidar = lidar
        self.orientations = orientations
        self.sensor_noise = sensor_noise
        self.rng = rng
        self._view: tuple[float, VehicleView] | None = None
        self._scan: tuple[float, LidarConfig, np.ndarray] | None = None

    def invalidate(self) -> None:
        """Forget cached snapshots (the vehicle was moved or the room changed)."""
        self._view = None
        self._scan = None

    def view(self, now_s: float, sample_s: float) -> VehicleView:
        """Snapshot at ``now_s``; ``sample_s`` is the time of the last physics step."""
        cached = self._view
        if cached is not None and cached[0] == now_s:
            return cached[1]
        f = self.flight
        phys = f.physics
        state = phys.measured() if self.sensor_noise else phys.state
        pos = state.pos_ned_m[0]
        vel = state.vel_ned_m_s[0]
        acc = state.acc_ned_m_s2[0]
        lag = 0.0 if f.frozen or f.idle else now_s - sample_s
        rate = float(state.yaw_rate_rad_s[0])
        yaw = (float(state.yaw_rad[0]) + rate * lag + math.pi) % (2 * math.pi) - math.pi
        com = self.commander
        view = VehicleView(
            time_s=now_s,
            pos=(float(pos[0] + vel[0] * lag), float(pos[1] + vel[1] * lag),
                 min(float(pos[2] + vel[2] * lag), 0.0)),
            vel=(float(vel[0]), float(vel[1]), float(vel[2])),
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
        )
        self._view = (now_s, view)
        return view

    def lidar_config(self) -> LidarConfig:
        """The configured lidar with SIM_LIDAR_NOISE / SIM_LIDAR_DROP applied."""
        cfg = self.lidar
        noise, drop = self.params.get("SIM_LIDAR_NOISE"), self.params.get("SIM_LIDAR_DROP")
        if noise != cfg.noise_std_m or drop != cfg.dropout_prob:
            cfg = LidarConfig(cfg.num_beams, cfg.max_range_m, cfg.min_range_m, noise, drop)
        return cfg

    def scan(self, view: VehicleView) -> tuple[np.ndarray, LidarConfig]:
        """Lidar ranges (1, B) at the view's pose, cast once per instant."""
        cfg = self.lidar_config()
        cached = self._scan
        if cached is not None and cached[0] == view.time_s and cached[1] == cfg:
            return cached[2], cfg
        ranges = lidar_mod.cast(self.flight.scenario.geometry, np.array([view.pos[:2]]),
                                np.array([view.yaw]), cfg, self.rng)
        self._scan = (view.time_s, cfg, ranges)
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
        v = self.view(now_s, sample_s)
        builder = _SIMPLE.get(name)
        if builder is not None:
            return [builder(t, v)]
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
}
