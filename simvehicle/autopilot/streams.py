"""Telemetry stream rates per link and the scheduler that says which message is due.

Default rates are PX4's (mavlink_main.cpp, configure_streams_to_default) for the streams
this simulator produces: the API link uses PX4's "onboard" mode (what PX4 SITL runs on its
offboard API port 14540), the ground-station link PX4's "normal" mode (port 14550).
HEARTBEAT is always 1 Hz. DISTANCE_SENSOR's rate applies to each configured sensor.
Where PX4 sends a message only on new data, the rate is the one a PX4 SITL sent (see
docs/mavlink.md: GPS_RAW_INT, POSITION_TARGET_GLOBAL_INT); MISSION_CURRENT (PX4's mission
manager) and SCALED_PRESSURE are streamed at the 1 Hz PX4 SITL sent them at.

MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2 interval in us) changes one stream
on the link the command came from: interval > 0 sets it, -1 stops the stream, 0 restores
the default. Streams not produced by the simulator, and HEARTBEAT (message id 0, fixed at
1 Hz), are refused with MAV_RESULT_FAILED, as PX4 does.

Wake-ups: the core asks to be woken on a tick of 10 ms (or the shortest active interval if
that is shorter), so streams whose periods do not fall on it (30 Hz) share wake-ups with
the others; each keeps its own phase, so its average rate is exact.

Scheduling: a stream with interval T due at t emits one message at the first poll at or
after t and is next due at t + T; if that is already past (the poll came a whole interval
or more late: the caller fell behind), it is next due at poll time + T, so missed messages
are dropped rather than sent in a burst.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mavlink2

STREAM_IDS: dict[str, int] = {
    "HEARTBEAT": mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ODOMETRY": mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "HOME_POSITION": mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
    "BATTERY_STATUS": mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
    "SYSTEM_TIME": mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
    "TIMESYNC": mavlink2.MAVLINK_MSG_ID_TIMESYNC,
    "OBSTACLE_DISTANCE": mavlink2.MAVLINK_MSG_ID_OBSTACLE_DISTANCE,
    "DISTANCE_SENSOR": mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    "POSITION_TARGET_LOCAL_NED": mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "GPS_GLOBAL_ORIGIN": mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    "VFR_HUD": mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    "ALTITUDE": mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    "HIGHRES_IMU": mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
    "ESTIMATOR_STATUS": mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    "ATTITUDE_TARGET": mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "GPS_RAW_INT": mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    "SCALED_PRESSURE": mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE,
    "SERVO_OUTPUT_RAW": mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "VIBRATION": mavlink2.MAVLINK_MSG_ID_VIBRATION,
    "MISSION_CURRENT": mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT,
    "PING": mavlink2.MAVLINK_MSG_ID_PING,
    "POSITION_TARGET_GLOBAL_INT": mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
}
STREAM_NAMES: dict[int, str] = {v: k for k, v in STREAM_IDS.items()}

ONBOARD_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "TIMESYNC": 10.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "DISTANCE_SENSOR": 10.0,
    "OBSTACLE_DISTANCE": 10.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_QUATERNION": 50.0,
    "BATTERY_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_GLOBAL_ORIGIN": 1.0,
    "HOME_POSITION": 0.5,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 10.0,
    "ALTITUDE": 10.0,
    # PX4 sends HIGHRES_IMU at 50 Hz; scaled down to 10 Hz here (it is the costliest stream
    # at high speed factors and nothing in the offboard use case reads it);
    # MAV_CMD_SET_MESSAGE_INTERVAL restores any rate.
    "HIGHRES_IMU": 10.0,
    "ESTIMATOR_STATUS": 1.0,
    "ATTITUDE_TARGET": 10.0,
    # PX4 sends GPS_RAW_INT on every GPS sample ("unlimited"): SITL's GPS gives 8 Hz.
    "GPS_RAW_INT": 8.0,
    "SCALED_PRESSURE": 1.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "VIBRATION": 0.5,
    "MISSION_CURRENT": 1.0,
    "PING": 1.0,
    # Configured at 10 Hz, but PX4 sends it only when its setpoint triplet changes:
    # 0.5 Hz in the PX4 SITL recording.
    "POSITION_TARGET_GLOBAL_INT": 0.5,
}
"""PX4 "onboard" mode (API link)."""

NORMAL_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "BATTERY_STATUS": 0.5,
    "DISTANCE_SENSOR": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_GLOBAL_ORIGIN": 1.0,
    "HOME_POSITION": 0.5,
    "LOCAL_POSITION_NED": 1.0,
    "OBSTACLE_DISTANCE": 1.0,
    "POSITION_TARGET_LOCAL_NED": 1.5,
    "SYS_STATUS": 1.0,
    "VFR_HUD": 4.0,
    "ALTITUDE": 1.0,
    "ATTITUDE_TARGET": 2.0,
    "ESTIMATOR_STATUS": 0.5,
    "GPS_RAW_INT": 1.0,
    "MISSION_CURRENT": 1.0,
    "PING": 0.1,
    "POSITION_TARGET_GLOBAL_INT": 1.0,
    "SERVO_OUTPUT_RAW": 1.0,
    "VIBRATION": 0.1,
}
"""PX4 "normal" mode (ground-station link)."""


def check_rates(rates_hz: Mapping[str, float], what: str) -> dict[str, float]:
    """Validate a {message name: Hz} mapping (0 disables a stream)."""
    out = {}
    for name, hz in rates_hz.items():
        if name not in STREAM_IDS:
            raise ValueError(
                f"{what}: unknown stream {name!r}; the simulator streams "
                f"{', '.join(sorted(STREAM_IDS))}"
            )
        if not (isinstance(hz, int | float) and math.isfinite(hz) and hz >= 0.0):
            raise ValueError(f"{what}: rate of {name} must be a finite number >= 0 Hz, got {hz!r}")
        out[name] = float(hz)
    return out


class StreamScheduler:
    """Message intervals and due times of one link (simulated seconds)."""

    def __init__(self, default_rates_hz: Mapping[str, float], start_s: float = 0.0) -> None:
        self.defaults = dict(default_rates_hz)
        self._interval: dict[str, float] = {}
        self._due: dict[str, float] = {}
        for name in STREAM_IDS:
            self._configure(name, self.defaults.get(name, 0.0), start_s)

    def _configure(self, name: str, rate_hz: float, now_s: float) -> None:
        if rate_hz > 0.0:
            interval = 1.0 / rate_hz
            was = self._interval.get(name)
            self._interval[name] = interval
            # A new or faster stream starts now; a slower one keeps its phase.
            if was is None or name not in self._due or self._due[name] > now_s + interval:
                self._due[name] = now_s
        else:
            self._interval.pop(name, None)
            self._due.pop(name, None)

    def set_interval_us(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics; False if the message is not streamable here."""
        name = STREAM_NAMES.get(int(msg_id))
        if name is None or name == "HEARTBEAT" or not math.isfinite(interval_us):
            return False  # PX4 refuses message id 0: HEARTBEAT stays at 1 Hz
        if interval_us < 0:
            self._configure(name, 0.0, now_s)
        elif interval_us == 0:
            self._configure(name, self.defaults.get(name, 0.0), now_s)
        else:
            self._configure(name, 1e6 / interval_us, now_s)
        return True

    def interval_us(self, msg_id: int) -> int | None:
        """Current interval for MESSAGE_INTERVAL: us, -1 when stopped, None if unknown."""
        name = STREAM_NAMES.get(int(msg_id))
        if name is None:
            return None
        interval = self._interval.get(name)
        return -1 if interval is None else int(round(interval * 1e6))

    def rate_hz(self, name: str) -> float:
        interval = self._interval.get(name)
        return 0.0 if interval is None else 1.0 / interval

    def due(self, now_s: float) -> list[str]:
        """Streams due at ``now_s`` (each once), advancing their due times."""
        out = []
        for name, t in self._due.items():
            if t <= now_s + 1e-9:
                out.append(name)
                interval = self._interval[name]
                nxt = t + interval
                if nxt <= now_s + 1e-9:
                    nxt = now_s + interval
                self._due[name] = nxt
        return out

    def next_due_s(self) -> float:
        return min(self._due.values(), default=math.inf)

    def min_interval_s(self) -> float:
        """The shortest active interval (inf when every stream is off)."""
        return min(self._interval.values(), default=math.inf)
