"""Content of the telemetry: ranges consistent with the lidar, health, geodesy, attitude."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar
from simvehicle.autopilot.telemetry import EARTH_RADIUS_M, SENSORS
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering

RANGES = {"OBSTACLE_DISTANCE": 10.0, "DISTANCE_SENSOR": 10.0, "ATTITUDE": 0.0}


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_range_messages_match_the_lidar(yaw):
    pair = make_pair(start=(27.0, 27.0), yaw=yaw, stream_rates_hz=RANGES)
    pair.advance(0.5)
    od = pair.of_type("OBSTACLE_DISTANCE")[-1]
    cfg = pair.ap.config.lidar
    expected = lidar.to_obstacle_distance(
        lidar.cast(pair.ap.scenario.geometry, np.array([[27.0, 27.0]]), np.array([yaw]), cfg),
        cfg)
    assert list(od.distances) == expected.distances_cm[0].tolist()
    assert od.frame == mavlink2.MAV_FRAME_BODY_FRD
    assert od.increment_f == pytest.approx(10.0)
    assert (od.min_distance, od.max_distance) == (10, 1000)
    free = od.max_distance + 1
    # 3 m to the north and east walls, 27 m (beyond range) to the others.
    north, east = (0, 9) if yaw == 0.0 else (27, 0)
    assert od.distances[north] == 300 and od.distances[east] == 300
    assert od.distances[(north + 18) % 36] == free
    assert all(d == lidar.UINT16_UNKNOWN for d in od.distances[36:])
    sensors = {m.orientation: m for m in pair.of_type("DISTANCE_SENSOR", since=0.45)}
    assert sorted(sensors) == [0, 2, 4, 6]
    scan = lidar.cast(pair.ap.scenario.geometry, np.array([[27.0, 27.0]]), np.array([yaw]), cfg)
    want = lidar.to_distance_sensors(scan, cfg, (0, 2, 4, 6))[0]
    assert [sensors[o].current_distance for o in (0, 2, 4, 6)] == want.tolist()
    # The sensor looking straight at the north wall (3 m away) reads 300 cm.
    facing_north = 0 if yaw == 0.0 else 6
    assert sensors[facing_north].current_distance == 300
    for m in sensors.values():
        assert (m.min_distance, m.max_distance, m.type, m.signal_quality) == (10, 1000, 0, 100)
        assert m.horizontal_fov == pytest.approx(math.radians(45.0))


def test_sys_status_reports_healthy_sensors_and_the_prearm_bit(pair):
    pair.advance(0.3)
    s = pair.of_type("SYS_STATUS")[-1]
    for bit in (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG, mavlink2.MAV_SYS_STATUS_SENSOR_GPS):
        assert s.onboard_control_sensors_present & bit and s.onboard_control_sensors_health & bit
    assert s.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert s.onboard_control_sensors_health & SENSORS == SENSORS
    pair.set_mode(6)  # Offboard without setpoints: not armable
    pair.advance(pair.t + 0.5)
    s = pair.of_type("SYS_STATUS")[-1]
    assert s.onboard_control_sensors_present & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert not s.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK


def test_global_position_is_the_local_position_on_a_flat_earth():
    pair = make_pair(start=(15.0, 15.0), stream_rates_hz={"GLOBAL_POSITION_INT": 5.0})
    armed_hovering(pair, until=8.0)
    g = pair.of_type("GLOBAL_POSITION_INT")[-1]
    cfg = pair.ap.config
    lat = cfg.home_lat_deg + math.degrees(15.0 / EARTH_RADIUS_M)
    lon = cfg.home_lon_deg + math.degrees(15.0 / EARTH_RADIUS_M) / math.cos(
        math.radians(cfg.home_lat_deg))
    assert g.lat == round(lat * 1e7) and g.lon == round(lon * 1e7)
    assert g.relative_alt == pytest.approx(2500, abs=60)
    assert g.alt == pytest.approx(cfg.home_alt_m * 1000 + 2500, abs=60)
    home = pair.of_type("HOME_POSITION")[-1]
    assert (home.latitude, home.longitude) == (g.lat, g.lon)
    assert home.altitude == round(cfg.home_alt_m * 1000)


def test_pose_messages_have_distinct_times_and_follow_the_motion():
    pair = make_pair(roundtrip=False, quiet=False)
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(1.0, 0, 0, 0.1, until_s=10.0)
    att = pair.of_type("ATTITUDE", since=9.0)
    times = [m.time_boot_ms for m in att]
    assert times == sorted(set(times)) and len(times) >= 99  # 100 Hz, none repeated
    yaws = [m.yaw for m in att]
    assert all(b > a for a, b in zip(yaws, yaws[1:], strict=False))  # turning clockwise
    lpos = pair.of_type("LOCAL_POSITION_NED", since=9.0)
    assert all(b.x > a.x for a, b in zip(lpos, lpos[1:], strict=False))
    # accelerating forward pitches the nose down
    assert pair.of_type("ATTITUDE", since=8.3)[0].pitch < 0.0


def test_battery_drains_while_armed_and_is_full_when_disarmed():
    pair = make_pair(stream_rates_hz={"BATTERY_STATUS": 1.0, "ATTITUDE": 0.0})
    pair.advance(1.0)
    assert pair.of_type("BATTERY_STATUS")[-1].battery_remaining == 100
    armed_hovering(pair, until=31.0)
    remaining = pair.of_type("BATTERY_STATUS")[-1].battery_remaining
    assert 45 < remaining < 60  # 30 s of SIM_BAT_DRAIN = 60 s, floor SIM_BAT_MIN_PCT 50 %
    assert pair.of_type("SYS_STATUS")[-1].battery_remaining == remaining


def test_long_statustexts_are_chunked():
    pair = make_pair()
    pair.setpoint(mavlink2.MAV_FRAME_GLOBAL_INT, 1479)
    chunks = pair.of_type("STATUSTEXT")
    assert len(chunks) == 2 and chunks[0].id == chunks[1].id != 0
    assert [c.chunk_seq for c in chunks] == [0, 1]
    assert pair.texts() == ["SET_POSITION_TARGET_LOCAL_NED coordinate frame 5 unsupported"]


def _noisy_run(seed: int) -> list:
    from simvehicle.disturbance import DisturbanceConfig
    from simvehicle.lidar import LidarConfig

    pair = make_pair(seed=seed, roundtrip=False,
                     lidar=LidarConfig(noise_std_m=0.05, dropout_prob=0.1),
                     disturbance=DisturbanceConfig(pos_noise_std_m=0.02),
                     stream_rates_hz={"OBSTACLE_DISTANCE": 10.0, "LOCAL_POSITION_NED": 10.0})
    pair.advance(2.0)
    return ([list(m.distances) for m in pair.of_type("OBSTACLE_DISTANCE")]
            + [(m.x, m.y) for m in pair.of_type("LOCAL_POSITION_NED")])


def test_noise_is_seeded():
    assert _noisy_run(3) == _noisy_run(3)
    assert _noisy_run(3) != _noisy_run(4)


def test_sim_lidar_parameters_change_the_range_messages():
    pair = make_pair(stream_rates_hz=RANGES)
    pair.send(pair.client.param_set_encode(1, 1, b"SIM_LIDAR_DROP", 1.0,
                                           mavlink2.MAV_PARAM_TYPE_REAL32))
    pair.advance(0.5)
    od = pair.of_type("OBSTACLE_DISTANCE")[-1]
    assert set(od.distances) == {lidar.UINT16_UNKNOWN}
    assert {m.signal_quality for m in pair.of_type("DISTANCE_SENSOR", since=0.45)} == {1}
