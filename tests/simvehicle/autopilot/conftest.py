"""Fixtures: an autopilot and an in-memory client, with explicit simulated time."""

from __future__ import annotations

import pytest

from simvehicle.autopilot import Autopilot, AutopilotConfig, EstimateErrorConfig
from tests.simvehicle.autopilot.harness import Pair

QUIET_RATES = {
    "ATTITUDE": 10.0,
    "ATTITUDE_QUATERNION": 0.0,
    "GLOBAL_POSITION_INT": 0.0,
    "ODOMETRY": 0.0,
    "DISTANCE_SENSOR": 0.0,
    "OBSTACLE_DISTANCE": 0.0,
    "LOCAL_POSITION_NED": 5.0,
    "POSITION_TARGET_LOCAL_NED": 0.0,
    "TIMESYNC": 0.0,
    "GPS_GLOBAL_ORIGIN": 0.0,
}
"""Fewer messages for flight tests that only need state and acks (keeps tests fast)."""


EXACT = EstimateErrorConfig.preset("off")
"""The flight and protocol tests check the mode logic to centimetres: they fly with the
estimate error off (exact telemetry) unless they pass ``estimate_error``; the error model
has its own tests (test_estimate.py, test_px4_recording.py)."""


def make_pair(scenario: str = "empty-room", start=(15.0, 15.0), yaw: float = 0.0,
              quiet: bool = True, roundtrip: bool = True, seed: int = 0, **config) -> Pair:
    config.setdefault("links", ("api",))
    config.setdefault("estimate_error", EXACT)
    if quiet:  # explicit rates override the quiet ones
        config["stream_rates_hz"] = {**QUIET_RATES, **config.get("stream_rates_hz", {})}
    ap = Autopilot(scenario, AutopilotConfig(**config), seed=seed, start_pos_ne_m=start,
                   start_yaw_rad=yaw)
    return Pair(ap, roundtrip=roundtrip)


@pytest.fixture
def pair() -> Pair:
    return make_pair()
