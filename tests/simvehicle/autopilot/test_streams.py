"""Stream rates per link: PX4 defaults, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import Autopilot, AutopilotConfig
from simvehicle.autopilot.streams import NORMAL_RATES_HZ, ONBOARD_RATES_HZ, STREAM_IDS
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import Pair

SET_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
WINDOW_S = 10.0


def _counts(pair: Pair, link: str, t0: float, t1: float) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in pair.received:
        if r.link == link and t0 <= r.t_s < t1:
            kind = r.msg.get_type()
            out[kind] = out.get(kind, 0) + 1
    return out


@pytest.fixture(scope="module")
def ten_seconds() -> Pair:
    ap = Autopilot("paper-room", AutopilotConfig(), start_pos_ne_m=(3.0, 3.0))
    pair = Pair(ap)
    pair.advance(WINDOW_S + 0.5)
    return pair


@pytest.mark.parametrize("name", sorted(ONBOARD_RATES_HZ))
def test_api_link_streams_at_px4_onboard_rates(ten_seconds, name):
    counts = _counts(ten_seconds, "api", 0.0, WINDOW_S)
    per_message = 4 if name == "DISTANCE_SENSOR" else 1  # one per configured orientation
    expected = ONBOARD_RATES_HZ[name] * WINDOW_S * per_message
    assert abs(counts.get(name, 0) - expected) <= per_message


@pytest.mark.parametrize("name", sorted(NORMAL_RATES_HZ))
def test_gcs_link_streams_at_px4_normal_rates(ten_seconds, name):
    counts = _counts(ten_seconds, "gcs", 0.0, WINDOW_S)
    per_message = 4 if name == "DISTANCE_SENSOR" else 1
    expected = NORMAL_RATES_HZ[name] * WINDOW_S * per_message
    assert abs(counts.get(name, 0) - expected) <= per_message


def test_gcs_link_has_no_onboard_only_streams(ten_seconds):
    counts = _counts(ten_seconds, "gcs", 0.0, WINDOW_S)
    assert "ODOMETRY" not in counts and "TIMESYNC" not in counts


def test_set_message_interval_changes_disables_and_restores_a_stream():
    pair = make_pair(quiet=False, roundtrip=False)
    att = mavlink2.MAVLINK_MSG_ID_ATTITUDE
    pair.command(SET_INTERVAL, att, 50_000)  # 20 Hz
    assert pair.last_ack(SET_INTERVAL).result == mavlink2.MAV_RESULT_ACCEPTED
    t0 = pair.t
    pair.advance(t0 + 10.0)
    assert abs(_counts(pair, "api", t0, t0 + 10.0)["ATTITUDE"] - 200) <= 1
    pair.command(SET_INTERVAL, att, -1)
    t1 = pair.t
    pair.advance(t1 + 5.0)
    assert _counts(pair, "api", t1 + 1e-9, t1 + 5.0).get("ATTITUDE", 0) == 0
    pair.command(SET_INTERVAL, att, 0)  # default again
    t2 = pair.t
    pair.advance(t2 + 2.0)
    assert abs(_counts(pair, "api", t2, t2 + 2.0)["ATTITUDE"] - 200) <= 1
    assert pair.ap.stream_rate_hz("ATTITUDE") == 100.0


def test_set_message_interval_for_an_unstreamed_message_fails(pair):
    pair.command(SET_INTERVAL, mavlink2.MAVLINK_MSG_ID_SCALED_IMU2, 20_000)
    assert pair.last_ack(SET_INTERVAL).result == mavlink2.MAV_RESULT_FAILED
    pair.command(SET_INTERVAL, 0, 20_000)
    assert pair.last_ack(SET_INTERVAL).result == mavlink2.MAV_RESULT_FAILED


def test_intervals_are_per_link():
    pair = make_pair(links=("api", "gcs"), quiet=False, roundtrip=False)
    pair.command(SET_INTERVAL, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1_000_000)
    assert pair.ap.stream_rate_hz("EXTENDED_SYS_STATE", "api") == 1.0
    assert pair.ap.stream_rate_hz("EXTENDED_SYS_STATE", "gcs") == 1.0  # its own default
    pair.send(pair.client.command_long_encode(
        1, 1, SET_INTERVAL, 0, mavlink2.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0), link="gcs")
    assert pair.ap.stream_rate_hz("ATTITUDE", "gcs") == 0.0
    assert pair.ap.stream_rate_hz("ATTITUDE", "api") == 100.0


def test_get_message_interval_reports_us_or_stopped(pair):
    get = mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL
    pair.command(get, mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
    pair.command(SET_INTERVAL, mavlink2.MAVLINK_MSG_ID_ODOMETRY, -1)
    pair.command(get, mavlink2.MAVLINK_MSG_ID_ODOMETRY)
    pair.command(get, mavlink2.MAVLINK_MSG_ID_SCALED_IMU2)
    intervals = [(m.message_id, m.interval_us) for m in pair.of_type("MESSAGE_INTERVAL")]
    assert intervals == [(0, 1_000_000), (mavlink2.MAVLINK_MSG_ID_ODOMETRY, -1),
                         (mavlink2.MAVLINK_MSG_ID_SCALED_IMU2, 0)]


def test_config_rate_overrides_are_validated():
    with pytest.raises(ValueError, match="unknown stream 'SCALED_IMU2'"):
        AutopilotConfig(stream_rates_hz={"SCALED_IMU2": 50.0})
    with pytest.raises(ValueError, match="must be a finite number >= 0"):
        AutopilotConfig(stream_rates_hz={"ATTITUDE": -1.0})
    assert set(ONBOARD_RATES_HZ) <= set(STREAM_IDS)


def test_hud_altitude_and_imu_streams_describe_the_hovering_vehicle():
    import math

    from tests.simvehicle.autopilot.harness import armed_hovering

    pair = make_pair(quiet=False, roundtrip=True)
    armed_hovering(pair, until=14.0)
    hud = pair.of_type("VFR_HUD", since=13.0)
    alt = pair.of_type("ALTITUDE", since=13.0)
    imu = pair.of_type("HIGHRES_IMU", since=13.0)
    assert len(hud) == pytest.approx(10, abs=1) and len(alt) == pytest.approx(10, abs=1)
    assert len(imu) == pytest.approx(10, abs=1)
    height = -pair.ap.position[2]
    assert height > 2.0  # MIS_TAKEOFF_ALT 2.5 m
    assert alt[-1].altitude_local == pytest.approx(height, abs=0.05)
    assert alt[-1].altitude_amsl == pytest.approx(488.0 + height, abs=0.05)
    assert hud[-1].alt == pytest.approx(488.0 + height, abs=0.05)
    assert hud[-1].heading == round(math.degrees(pair.ap.yaw_rad)) % 360
    assert hud[-1].throttle == 50 and abs(hud[-1].groundspeed) < 0.2
    # hovering level: the accelerometer reads -g on the body z axis (FRD)
    assert imu[-1].zacc == pytest.approx(-9.81, abs=0.2)
    assert abs(imu[-1].xacc) < 0.3 and abs(imu[-1].yacc) < 0.3
