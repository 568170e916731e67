"""Settings of one simulated autopilot (a typed, frozen dataclass; parsed at the edge)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from simvehicle.autopilot.estimate import EstimateErrorConfig
from simvehicle.autopilot.streams import check_rates
from simvehicle.disturbance import DisturbanceConfig
from simvehicle.lidar import LidarConfig
from simvehicle.physics import DynamicsConfig

LINK_API = "api"
LINK_GCS = "gcs"


@dataclass(frozen=True)
class AutopilotConfig:
    """Settings of one simulated autopilot (typed, frozen; parsed at the edge).

    home_lat_deg / home_lon_deg / home_alt_m: geodetic position (WGS84 deg, m AMSL) of the
    reported local NED origin on the floor; GLOBAL_POSITION_INT and HOME_POSITION are
    derived from it with a flat earth.
    local_origin_ne_m: room coordinates (north, east m) of the reported local NED origin:
      (0, 0) the room corner (the room frame itself, default); the spawn point makes the
      local frame PX4's (origin where the vehicle booted). Sim control stays in room
      coordinates.
    sim_control: accept MAV_CMD_USER_1..5 (else they are answered UNSUPPORTED).
    lidar: the planar lidar behind OBSTACLE_DISTANCE and DISTANCE_SENSOR.
    distance_sensor_orientations: one DISTANCE_SENSOR per MAV_SENSOR_ROTATION value 0..7
      (0 forward, 2 right, 4 back, 6 left).
    physics_rate_hz: rate of the fixed simulation step (controllers, timers, physics
      call). 25 Hz (40 ms; the physics sub-steps it at <= 25 ms) keeps one vehicle cheap
      enough for > 50x real time while setpoints arrive at 20 Hz; a new setpoint acts
      from the next step (<= 40 ms later). Pose messages between steps are extrapolated
      from the last step with its velocity and yaw rate.
    stream_rates_hz / gcs_stream_rates_hz: {message name: Hz} overrides of PX4's onboard
      (api link) / normal (gcs link) default rates; 0 disables a stream.
    links: the link names the transport serves; telemetry streams run on each.
    dynamics / disturbance: the physics' response model and its gusts / sensor noise.
    estimate_error: how the reported estimate differs from the truth, PX4-like by default
      (velocity error as a Gauss-Markov process that the velocity control also follows;
      see :mod:`simvehicle.autopilot.estimate`); ``EstimateErrorConfig.preset("off")``
      reports the true state.
    command_retry_window_s: how long (simulated s) an identical command copy counts as a
      retry (see :mod:`simvehicle.autopilot.commands`); a transport running F x real time
      against MAVSDK's 0.5 s wall-clock retries may want about 2 F.
    mission_time_scale: the mission protocol's retry (0.25 s) and timeout (5 s) are PX4's
      wall-clock times multiplied by this in simulated seconds; a transport running F x
      real time against wall-clock clients sets F.
    unix_time_at_boot_s: SYSTEM_TIME.time_unix_usec origin (None: report 0 = unknown).
    params: initial parameter values by PX4 name (validated like PARAM_SET).
    people_per_400m2: random walkers per 400 m^2 of free floor (0: the scenario's own
      ``people``); the scenario's hand-drawn ``[[person]]`` walkers always walk
      (:mod:`simvehicle.world.people`). They are only seen through the range messages.
    """

    system_id: int = 1
    component_id: int = 1
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    local_origin_ne_m: tuple[float, float] = (0.0, 0.0)
    sim_control: bool = False
    lidar: LidarConfig = LidarConfig()
    distance_sensor_orientations: tuple[int, ...] = (0, 2, 4, 6)
    physics_rate_hz: float = 25.0
    stream_rates_hz: Mapping[str, float] | None = None
    gcs_stream_rates_hz: Mapping[str, float] | None = None
    links: tuple[str, ...] = (LINK_API, LINK_GCS)
    dynamics: DynamicsConfig = DynamicsConfig()
    people_per_400m2: float = 0.0
    disturbance: DisturbanceConfig = DisturbanceConfig()
    estimate_error: EstimateErrorConfig = EstimateErrorConfig()
    command_retry_window_s: float = 3.0
    mission_time_scale: float = 1.0
    unix_time_at_boot_s: float | None = None
    params: Mapping[str, float] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.system_id, int) and 1 <= self.system_id <= 255):
            raise ValueError(f"system_id must be an int in 1..255, got {self.system_id!r}")
        if not (isinstance(self.component_id, int) and 1 <= self.component_id <= 255):
            raise ValueError(f"component_id must be an int in 1..255, got {self.component_id!r}")
        if not (-90.0 <= self.home_lat_deg <= 90.0 and -180.0 <= self.home_lon_deg <= 180.0):
            raise ValueError(
                f"home latitude/longitude ({self.home_lat_deg}, {self.home_lon_deg}) must be "
                "in [-90, 90] x [-180, 180] degrees"
            )
        if not math.isfinite(self.home_alt_m):
            raise ValueError(f"home_alt_m must be finite, got {self.home_alt_m!r}")
        if not (math.isfinite(self.physics_rate_hz) and 10.0 <= self.physics_rate_hz <= 1000.0):
            raise ValueError(
                f"physics_rate_hz must be in 10..1000 Hz, got {self.physics_rate_hz!r}"
            )
        orient = self.distance_sensor_orientations
        if not all(isinstance(o, int) and 0 <= o <= 7 for o in orient):
            raise ValueError(
                "distance_sensor_orientations must be MAV_SENSOR_ROTATION values 0..7 "
                f"(0 forward, 2 right, 4 back, 6 left), got {orient!r}"
            )
        if not self.links or len(set(self.links)) != len(self.links):
            raise ValueError(f"links must be distinct names, got {self.links!r}")
        for rates, what in ((self.stream_rates_hz, "stream_rates_hz"),
                            (self.gcs_stream_rates_hz, "gcs_stream_rates_hz")):
            if rates is not None:
                check_rates(rates, what)
        if not isinstance(self.estimate_error, EstimateErrorConfig):
            raise TypeError("estimate_error must be an EstimateErrorConfig, got "
                            f"{type(self.estimate_error).__name__}")
        if not (math.isfinite(self.mission_time_scale) and self.mission_time_scale > 0):
            raise ValueError(f"mission_time_scale must be > 0, got {self.mission_time_scale!r}")
        if not (math.isfinite(self.command_retry_window_s) and self.command_retry_window_s >= 0):
            raise ValueError(
                f"command_retry_window_s must be >= 0 s, got {self.command_retry_window_s!r}"
            )
