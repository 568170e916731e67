"""The API link against a real PX4 SITL's: message types, rates, ODOMETRY, timestamps.

The reference is ``tests/simvehicle/data/px4_sitl_flight1_streams.json``: what
``bench/px4_streams.py`` reads from the shared recording ``px4-sitl-flight-1`` (PX4 SITL,
SIH quadrotor, default parameters, flown by the runtime). The first test re-derives it
from the recording when that is present; the others fly the simulated autopilot in memory
(42 s: boot, takeoff, offboard body velocity + yaw rate, as the runtime flies) and compare.
"""

from __future__ import annotations

import json
import math
import runpy
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
REFERENCE = REPO / "tests" / "simvehicle" / "data" / "px4_sitl_flight1_streams.json"
BENCH = runpy.run_path(str(REPO / "bench" / "px4_streams.py"), run_name="px4_streams_bench")

NOT_STREAMS = {"COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT"}
"""Replies and events, not streams: they depend on what the client asked."""
PX4_ONLY = {
    "OPEN_DRONE_ID_LOCATION": "Remote ID broadcast (for regulators' receivers): no offboard "
                              "client reads it and the simulated vehicle has no transponder",
    "OPEN_DRONE_ID_SYSTEM": "Remote ID, as OPEN_DRONE_ID_LOCATION",
}
SIM_ONLY = {
    "OBSTACLE_DISTANCE": "the simulated lidar; with PX4 the bridge (component 196) sends it",
    "GPS_GLOBAL_ORIGIN": "PX4 configures it at 1 Hz but sends it only when the origin "
                         "changes (none in the recording); the simulator streams it at 1 Hz",
}
RATE_EXCEPTIONS = {
    "HIGHRES_IMU": "10 Hz instead of 50 Hz on purpose (CPU at high speed factors; "
                   "docs/mavlink.md)",
}
PER_SENSOR = {"DISTANCE_SENSOR": 4}
"""The simulator sends one DISTANCE_SENSOR per lidar cone (4), PX4 SITL one (downward)."""
SIM_SECONDS = 42.0


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(REFERENCE.read_text())


@pytest.fixture(scope="module")
def sim() -> dict:
    return BENCH["summarise"](BENCH["fly_simulator"](SIM_SECONDS, seed=0, roundtrip=True))


def test_reference_figures_are_the_recordings():
    tlog = BENCH["DEFAULT_TLOG"]
    if not tlog.is_file():
        pytest.skip("shared PX4 SITL flight recording not present; the snapshot stands")
    fresh = json.loads(json.dumps(BENCH["summarise"](BENCH["read_recording"](tlog)),
                                  default=float))
    ref = json.loads(REFERENCE.read_text())
    assert fresh["rates_hz"] == pytest.approx(ref["rates_hz"], rel=1e-9)
    assert fresh["odometry"] == ref["odometry"]
    assert fresh["velocity_error"]["d_std_m_s"] == pytest.approx(
        ref["velocity_error"]["d_std_m_s"], rel=1e-9)


def test_same_message_types_as_px4(reference, sim):
    px4 = set(reference["rates_hz"]) - NOT_STREAMS
    ours = set(sim["rates_hz"]) - NOT_STREAMS
    assert px4 - ours == set(PX4_ONLY), "PX4 streams the simulator does not send"
    assert ours - px4 == set(SIM_ONLY), "simulator streams PX4 does not send"


def test_rates_within_ten_percent_of_px4(reference, sim):
    for name, px4_hz in reference["rates_hz"].items():
        if name in NOT_STREAMS or name in PX4_ONLY or name in RATE_EXCEPTIONS:
            continue
        ours = sim["rates_hz"][name] / PER_SENSOR.get(name, 1)
        assert ours == pytest.approx(px4_hz, rel=0.1), name
    assert sim["rates_hz"]["HIGHRES_IMU"] == pytest.approx(10.0, rel=0.05)


def test_odometry_frames_estimator_and_covariances_as_px4(reference, sim):
    ref, ours = reference["odometry"], sim["odometry"]
    for key in ("frame_id", "child_frame_id", "estimator_type", "quality"):
        assert ours[key] == ref[key], key
    assert ref["frame_id"] == ref["child_frame_id"] == [1]  # MAV_FRAME_LOCAL_NED: NED velocity
    assert ref["estimator_type"] == [8]  # MAV_ESTIMATOR_TYPE_AUTOPILOT
    for field in ("pose_covariance_median", "velocity_covariance_median"):
        for k, px4 in ref[field].items():
            value = ours[field][k]
            assert math.isfinite(value) and value > 0.0, (field, k)
            assert value == pytest.approx(px4, rel=0.5), (field, k, value, px4)


def test_odometry_is_sampled_before_local_position_ned(reference, sim):
    lo, p5, median, p95, hi = reference["odometry"]["minus_lpos_ms_percentiles_0_5_50_95_100"]
    ours = sim["odometry"]["minus_lpos_ms_percentiles_0_5_50_95_100"]
    assert ours[2] == median == -4.0
    assert lo <= ours[0] and ours[-1] <= hi


def test_every_odometry_covariance_field_is_finite_and_positive_on_its_diagonal():
    msgs = [m for _, m in BENCH["fly_simulator"](
        12.0, roundtrip=True, stream_rates_hz={"ATTITUDE": 0.0, "ODOMETRY": 30.0})
        if m.get_type() == "ODOMETRY"]
    assert len(msgs) >= 300
    for m in msgs:
        for cov, diag in ((m.pose_covariance, (0, 6, 11, 15, 18, 20)),
                          (m.velocity_covariance, (0, 6, 11))):
            assert all(math.isfinite(c) for c in cov)
            assert all(cov[k] > 0.0 for k in diag)
            assert all(c == 0.0 for k, c in enumerate(cov) if k not in diag)
