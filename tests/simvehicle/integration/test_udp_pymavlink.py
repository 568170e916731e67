"""The simulated vehicle over real loopback UDP with a pymavlink (mavutil) client.

Each test starts its own simulator on free ports. Flight tests run at 2x real time with
setpoints streamed at 20 Hz wall (10 Hz simulated, well above PX4's 2 Hz proof of life).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar
from simvehicle.autopilot import EstimateErrorConfig
from simvehicle.endpoint import SigningConfig
from simvehicle.sim_cli import SimSettings
from simvehicle.world import load_scenario

from .mavclient import (
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_SUB_LAND,
    PX4_SUB_LOITER,
    Client,
    px4_mode,
)

pytestmark = pytest.mark.timeout(90)

KEY = bytes.fromhex("a1" * 32)


@pytest.fixture
def clients():
    made: list[Client] = []

    def make(port: int, **kw) -> Client:
        c = Client(port, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def _int32_wire(value: int) -> float:
    """PX4 carries an INT32 parameter bytewise in PARAM_SET/PARAM_VALUE's float field."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _rate_hz(client: Client, msg_type: str, wall_s: float) -> float:
    """Messages of ``msg_type`` per simulated second, from their time_boot_ms."""
    stamps: list[int] = []
    prev = client.on_message
    client.on_message = lambda m: stamps.append(m.time_boot_ms) if m.get_type() == msg_type else None
    try:
        client.pump(wall_s)
    finally:
        client.on_message = prev
    assert len(stamps) > 2, f"too few {msg_type}"
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


def test_identity_streams_and_message_interval(sim_factory, clients):
    sim = sim_factory(speed_factor=5.0)
    c = clients(sim.api_port())
    hb = c.connect()
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert px4_mode(hb.custom_mode) == (PX4_MAIN_AUTO, PX4_SUB_LOITER)  # boots in Hold
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED

    # PX4's onboard rates, per simulated second.
    assert _rate_hz(c, "ATTITUDE", 1.0) == pytest.approx(100.0, rel=0.1)
    assert _rate_hz(c, "LOCAL_POSITION_NED", 0.6) == pytest.approx(30.0, rel=0.1)
    for name in ("SYS_STATUS", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT", "ODOMETRY",
                 "OBSTACLE_DISTANCE", "DISTANCE_SENSOR", "ATTITUDE_QUATERNION"):
        assert c.counts[name] > 0, name

    # The vehicle latched on to this client's address like PX4 ("partner IP").
    peer = sim.call(lambda: sim.endpoint.links["api"].peer)
    assert peer[1] == sim.api_port()

    ack = c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                    mavlink2.MAVLINK_MSG_ID_ATTITUDE, 100_000)  # 10 Hz
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    c.pump(0.2)
    assert _rate_hz(c, "ATTITUDE", 1.0) == pytest.approx(10.0, rel=0.15)


def test_arm_takeoff_and_fly_offboard_body_velocity_and_yaw_rate(sim_factory, clients):
    # Body-frame direction to 0.3 m across 4 m (frame conventions): exact telemetry, since
    # PX4's velocity-estimate error drifts the vehicle by ~0.2 m/s across.
    sim = sim_factory(speed_factor=2.0, estimate_error=EstimateErrorConfig.preset("off"))
    c = clients(sim.api_port())
    c.connect()
    c.take_off()
    z = c.local_position().z
    assert z == pytest.approx(-2.5, abs=0.3)  # MIS_TAKEOFF_ALT

    c.start_offboard()
    p0, yaw0 = c.local_position(), c.attitude().yaw
    c.stream_body_velocity(forward_m_s=1.0)  # BODY_NED, mask 1479
    c.pump(2.0)  # 4 s simulated
    p1 = c.local_position()
    d = np.array([p1.x - p0.x, p1.y - p0.y])
    along = d @ np.array([math.cos(yaw0), math.sin(yaw0)])
    across = d @ np.array([-math.sin(yaw0), math.cos(yaw0)])
    assert along > 1.5, (along, across)
    assert abs(across) < 0.3
    assert p1.z == pytest.approx(z, abs=0.3)

    # Positive yaw rate turns clockwise seen from above: yaw grows.
    c.stream_body_velocity(yaw_rate_rad_s=0.5)
    c.pump(1.5)  # 3 s simulated
    turned = math.remainder(c.attitude().yaw - yaw0, 2 * math.pi)
    assert 0.8 < turned < 1.6
    lines = sim.event_lines()
    assert any(line.startswith("armed") for line in lines)
    assert "takeoff" in lines and "mode OFFBOARD" in lines


def test_offboard_refused_without_a_stream_then_accepted_once_streaming(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0)
    c = clients(sim.api_port())
    c.connect()
    c.take_off()
    ack = c.set_mode(PX4_MAIN_OFFBOARD)
    assert ack.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Offboard is currently not available" in t for _s, t in c.statustexts)
    c.start_offboard()


def test_offboard_loss_failsafe_then_land_action_from_param(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0)
    c = clients(sim.api_port())
    c.connect()
    c.take_off()
    c.start_offboard()

    # Default COM_OBL_RC_ACT 0: Position, after COM_OF_LOSS_T = 1 s without setpoints.
    last = c.attitude().time_boot_ms
    c.stop_setpoints()
    c.wait("STATUSTEXT", lambda m: "Failsafe" in m.text, timeout_s=3.0)
    lost_after_s = (c.attitude().time_boot_ms - last) / 1000.0
    assert 0.9 < lost_after_s < 1.5  # the STATUSTEXT goes out at once; HEARTBEAT is 1 Hz
    hb = c.wait_mode(PX4_MAIN_POSCTL, timeout_s=3.0)
    assert hb.system_status == mavlink2.MAV_STATE_CRITICAL
    # The stream comes back: PX4 falls back into Offboard.
    c.stream_body_velocity()
    c.wait_mode(PX4_MAIN_OFFBOARD, timeout_s=3.0)

    # COM_OBL_RC_ACT = 4 (Land), sent the PX4 way: INT32 bytewise in the float field.
    c.mav.param_set_send(c.target_system, 1, b"COM_OBL_RC_ACT", _int32_wire(4),
                         mavlink2.MAV_PARAM_TYPE_INT32)
    pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert pv.param_type == mavlink2.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
    c.stop_setpoints()
    c.wait_mode(PX4_MAIN_AUTO, PX4_SUB_LAND, timeout_s=3.0)
    c.wait("EXTENDED_SYS_STATE",
           lambda m: m.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND, timeout_s=8.0)
    # Auto-disarm COM_DISARM_LAND (2 s) after touchdown.
    c.wait("HEARTBEAT", lambda m: not m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
           timeout_s=4.0)


def test_range_messages_match_the_lidar_at_the_reported_pose(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0, scenario="paper-room", sim_control=True)
    c = clients(sim.api_port())
    c.connect()
    # Landed 2 m west of the central block (east face at e = 13.5 m), turned 23 deg.
    ack = c.command(mavlink2.MAV_CMD_USER_1, 15.0, 11.5, 0.4, 0)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    c.pump(0.3)
    od = c.wait("OBSTACLE_DISTANCE")
    pos, att = c.local_position(), c.attitude()
    t_ms = od.time_usec // 1000
    ds = {}
    while len(ds) < 4:
        m = c.wait("DISTANCE_SENSOR")
        if m.time_boot_ms >= t_ms:
            ds[m.orientation] = m

    cfg = lidar.LidarConfig(rays_per_beam=SimSettings().lidar_rays_per_beam)  # the sim's
    geo = load_scenario("paper-room").geometry
    ranges = lidar.cast(geo, np.array([[pos.x, pos.y]]), np.array([att.yaw]), cfg)
    expect = lidar.to_obstacle_distance(ranges, cfg)
    got = np.array(od.distances)
    want = expect.distances_cm[0].astype(int)
    assert od.frame == mavlink2.MAV_FRAME_BODY_FRD
    assert od.increment_f == pytest.approx(10.0)
    assert (od.min_distance, od.max_distance) == (10, 1000)
    assert np.all(got[36:] == 65535)
    # The pose travels as float32: allow 1 cm of truncation difference.
    assert np.max(np.abs(got[:36] - want[:36])) <= 1, (got, want)
    assert np.min(got[:36]) < 250  # the block is close

    orients = (0, 2, 4, 6)
    want_ds = lidar.to_distance_sensors(ranges, cfg, orients)[0]
    for k, o in enumerate(orients):
        m = ds[o]
        assert (m.min_distance, m.max_distance) == (10, 1000)
        assert abs(int(m.current_distance) - int(want_ds[k])) <= 1, (o, m, want_ds)


def test_three_instances_side_by_side(sim_factory, clients):
    sim = sim_factory(instances=3, speed_factor=2.0)
    cs = [clients(sim.api_port(i)) for i in range(3)]
    for i, c in enumerate(cs):
        hb = c.connect()
        assert hb.get_srcSystem() == 1 + i  # PX4 SITL: MAV_SYS_ID = instance + 1
    assert cs[1].arm().result == mavlink2.MAV_RESULT_ACCEPTED
    for c in cs:
        c.pump(0.7)
    assert [c.armed() for c in cs] == [False, True, False]
    for i, c in enumerate(cs):
        senders = {sys for sys, _comp in c.by_component}
        assert senders == {1 + i}, senders
    assert sim.call(lambda: [ep.core.armed for ep in sim.runners]) == [False, True, False]


def test_crash_is_reported_and_counted_with_sim_control(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0, sim_control=True)
    c = clients(sim.api_port())
    c.connect()
    # Hover 1.5 m north of the south wall (n = 0), facing it (yaw = pi).
    ack = c.command(mavlink2.MAV_CMD_USER_1, 1.5, 15.0, math.pi, 1)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    c.start_offboard(forward_m_s=1.0)
    c.wait("STATUSTEXT", lambda m: m.severity == mavlink2.MAV_SEVERITY_CRITICAL
           and "rash" in m.text, timeout_s=5.0)
    c.wait("HEARTBEAT", lambda m: not m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
    c.stop_setpoints()
    ack = c.command(mavlink2.MAV_CMD_USER_3)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert ack.result_param2 == 1
    assert c.latest["NAMED_VALUE_INT"].value == 1
    assert any(line.startswith("crash #1") for line in sim.event_lines())


def test_sim_control_is_refused_unless_enabled(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0)
    c = clients(sim.api_port())
    c.connect()
    for cmd in (mavlink2.MAV_CMD_USER_1, mavlink2.MAV_CMD_USER_3):
        assert c.command(cmd, 5.0, 5.0).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_signed_client_is_obeyed_unsigned_and_wrongly_signed_commands_are_ignored(
        sim_factory, clients):
    sim = sim_factory(speed_factor=2.0, endpoint={"signing": SigningConfig(KEY)})
    c = clients(sim.api_port(), signing_key=KEY)
    hb = c.connect()
    assert c.mav.signing.goodsig_count > 0  # the vehicle signs what it sends
    assert hb.get_srcSystem() == 1

    c.mav.signing.sign_outgoing = False
    with pytest.raises(TimeoutError):
        c.arm(timeout_s=0.6)
    c.mav.signing.sign_outgoing = True
    c.mav.signing.secret_key = bytes(32)  # wrong key
    with pytest.raises(TimeoutError):
        c.arm(timeout_s=0.6)
    stats = sim.call(lambda: vars(sim.endpoint.links["api"].stats).copy())
    assert stats["rejected_unsigned"] >= 1
    assert stats["rejected_bad_signature"] >= 1
    assert sim.call(lambda: sim.endpoint.core.armed) is False

    c.mav.signing.secret_key = KEY
    assert c.arm().result == mavlink2.MAV_RESULT_ACCEPTED


def test_commands_for_another_system_are_ignored(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0)
    c = clients(sim.api_port())
    c.connect()
    c.mav.command_long_send(42, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    c.pump(0.5)
    assert not c.acks
    assert sim.call(lambda: sim.endpoint.core.armed) is False
    assert sim.call(lambda: sim.endpoint.core.counters.foreign_target_ignored) >= 1


def test_ground_station_link_runs_normal_mode_rates(sim_factory, clients):
    sim = sim_factory(speed_factor=2.0, gcs=True)
    gcs = clients(sim.settings.endpoint.ports.gcs_remote_port)
    gcs.connect()
    assert _rate_hz(gcs, "ATTITUDE", 1.0) == pytest.approx(15.0, rel=0.15)
    assert gcs.arm().result == mavlink2.MAV_RESULT_ACCEPTED
