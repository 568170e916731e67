"""Missions and reposition over real loopback UDP with a pymavlink (mavutil) client, as a
ground-station script writes them for PX4: upload answering each MISSION_REQUEST_INT,
download, a 3-waypoint mission with an RTL item, MAV_CMD_DO_REPOSITION as COMMAND_INT.

The vehicle runs at 5x real time with exact telemetry (the path is asserted to the
mission's acceptance radii); the client answers on loopback within milliseconds, far
inside the vehicle's 0.25 s (simulated) request retry.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import EstimateErrorConfig
from simvehicle.autopilot.geo import FlatEarth
from simvehicle.sim_cli import PX4_SITL_HOME

from .mavclient import PX4_MAIN_AUTO, Client

pytestmark = pytest.mark.timeout(90)

M = mavlink2
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
GEO = FlatEarth(*PX4_SITL_HOME)
START = (3.0, 3.0)  # the empty room's first candidate point: where the vehicle boots


@pytest.fixture
def client(sim_factory):
    sim = sim_factory(speed_factor=5.0, estimate_error=EstimateErrorConfig.preset("off"))
    c = Client(sim.api_port())
    c.connect()
    yield sim, c
    c.close()


def _wp(c: Client, seq: int, n: float, e: float, alt: float, *, hold: float = 0.0,
        radius: float = 0.0, yaw: float = math.nan, command: int = M.MAV_CMD_NAV_WAYPOINT,
        frame: int = REL):
    lat, lon, _ = GEO.to_global(n, e, 0.0)
    return c.mav.mission_item_int_encode(c.target_system, 1, seq, frame, command,
                                         1 if seq == 0 else 0, 1, hold, radius, 0.0, yaw,
                                         lat, lon, alt, 0)


def _do(c: Client, seq: int, command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0):
    return c.mav.mission_item_int_encode(c.target_system, 1, seq, M.MAV_FRAME_MISSION,
                                         command, 0, 1, p1, p2, p3, 0.0, 0, 0, 0.0, 0)


def _upload(c: Client, items: list, timeout_s: float = 10.0):
    """Send MISSION_COUNT and answer every MISSION_REQUEST_INT; the final MISSION_ACK."""
    done: list = []
    requested: list[int] = []

    def on(m):
        if m.get_type() == "MISSION_REQUEST_INT":
            requested.append(m.seq)
            c.mav.send(items[m.seq])
        elif m.get_type() == "MISSION_ACK":
            done.append(m)

    c.on_message = on
    try:
        c.mav.mission_count_send(c.target_system, 1, len(items), 0)
        assert c.pump(timeout_s, until=lambda: bool(done)), f"no MISSION_ACK; asked {requested}"
    finally:
        c.on_message = None
    return done[0], requested


def _download(c: Client, timeout_s: float = 10.0) -> list:
    count = []
    got: dict[int, object] = {}

    def on(m):
        if m.get_type() == "MISSION_COUNT":
            count.append(m.count)
            if m.count:
                c.mav.mission_request_int_send(c.target_system, 1, 0, 0)
        elif m.get_type() == "MISSION_ITEM_INT" and m.seq not in got:
            got[m.seq] = m
            if m.seq + 1 < count[0]:
                c.mav.mission_request_int_send(c.target_system, 1, m.seq + 1, 0)

    c.on_message = on
    try:
        c.mav.mission_request_list_send(c.target_system, 1, 0)
        assert c.pump(timeout_s, until=lambda: bool(count) and len(got) == count[0])
    finally:
        c.on_message = None
    c.mav.mission_ack_send(c.target_system, 1, M.MAV_MISSION_ACCEPTED, 0)
    return [got[k] for k in sorted(got)]


def _payload(frame: bytes) -> bytes:
    """A MAVLink 2 frame's payload, zero-padded to MISSION_ITEM_INT's 38 bytes (MAVLink 2
    truncates trailing zeros on the wire)."""
    return frame[10:10 + frame[1]].ljust(38, b"\0")


def _without_targets(payload: bytes) -> bytes:
    """MISSION_ITEM_INT payload without target_system / target_component (bytes 32, 33),
    which name the receiver and so differ by direction."""
    return payload[:32] + payload[34:]


def test_mission_uploaded_with_pymavlink_reads_back_byte_for_byte(client):
    sim, c = client
    items = [
        _wp(c, 0, 10.0, 3.0, 3.0, hold=1.5, radius=0.7, yaw=45.0),
        _wp(c, 1, 10.0, 10.0, 2.5, frame=M.MAV_FRAME_GLOBAL_INT),
        _do(c, 2, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 3.0, -1.0),
        _wp(c, 3, 3.0, 10.0, 4.0, command=M.MAV_CMD_NAV_LOITER_TIME, hold=2.0),
        _do(c, 4, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]
    ack, requested = _upload(c, items)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert requested[:5] == [0, 1, 2, 3, 4]
    back = _download(c)
    assert len(back) == len(items)
    for sent, got in zip(items, back, strict=True):
        sent_bytes = _without_targets(_payload(sent.pack(M.MAVLink(None, 255, 190))))
        got_bytes = _without_targets(_payload(bytes(got.get_msgbuf())))
        assert got_bytes == sent_bytes, (sent.seq, sent_bytes.hex(), got_bytes.hex())
        assert (got.target_system, got.target_component) == (255, 190)
    # a malformed upload afterwards changes nothing
    bad = [_wp(c, 0, 5.0, 5.0, 2.0), _wp(c, 1, 6.0, 6.0, math.nan)]
    ack, _ = _upload(c, bad)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM7
    again = _download(c)
    assert [_payload(bytes(g.get_msgbuf())) for g in again] == [
        _payload(bytes(g.get_msgbuf())) for g in back]
    assert any("mission stored: 5 items" in line for line in sim.event_lines())


def test_three_waypoint_mission_with_rtl_flies_the_path_over_udp(client):
    sim, c = client
    wps = [(8.0, 3.0, 3.0), (8.0, 8.0, 3.0), (3.0, 8.0, 3.0)]
    items = [_wp(c, k, n, e, alt) for k, (n, e, alt) in enumerate(wps)]
    items.append(_do(c, 3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    assert _upload(c, items)[0].type == M.MAV_MISSION_ACCEPTED

    reached: list[tuple[int, tuple[float, float, float]]] = []
    track: list[tuple[float, float, float]] = []
    last_pos = [None]

    def on(m):
        t = m.get_type()
        if t == "LOCAL_POSITION_NED":
            last_pos[0] = (m.x, m.y, m.z)
            track.append(last_pos[0])
        elif t == "MISSION_ITEM_REACHED" and (not reached or reached[-1][0] != m.seq):
            reached.append((m.seq, last_pos[0]))

    assert c.arm().result == M.MAV_RESULT_ACCEPTED
    assert c.set_mode(PX4_MAIN_AUTO, 4).result == M.MAV_RESULT_ACCEPTED
    c.on_message = on
    start = time.monotonic()
    try:
        c.pump(40.0, until=lambda: len(reached) == 4 and track and track[-1][2] > -0.02
               and not c.armed())
    finally:
        c.on_message = None
    wall = time.monotonic() - start
    assert [seq for seq, _ in reached] == [0, 1, 2, 3]
    for (seq, pos), (n, e, alt) in zip(reached, wps, strict=False):
        assert math.hypot(pos[0] - n, pos[1] - e) <= 2.0 + 0.3, (seq, pos)  # NAV_ACC_RAD
        assert abs(-pos[2] - alt) <= 0.8 + 0.1, (seq, pos)  # NAV_MC_ALT_RAD
    assert max(p[0] for p in track) < 8.8 and max(p[1] for p in track) < 8.8
    assert min(p[2] for p in track) > -3.6
    n, e, d = track[-1]
    assert (n, e, d) == pytest.approx((*START, 0.0), abs=0.4)  # Return landed at home
    assert not c.armed()
    texts = [t for _, t in c.statustexts]
    assert "Returning to launch" in texts and "Disarmed by landing" in texts
    assert wall < 20.0
    lines = sim.event_lines()
    assert lines.index("mission item 3 reached") < lines.index("mode AUTO.RTL")


def test_do_reposition_command_int_moves_the_vehicle(client):
    sim, c = client
    c.take_off()
    lat, lon, _ = GEO.to_global(9.0, 6.0, 0.0)
    c.mav.command_int_send(c.target_system, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION,
                           0, 0, -1.0, 1.0, 0.0, math.nan, lat, lon, PX4_SITL_HOME[2] + 3.5)
    ack = c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    c.pump(6.0, until=lambda: (p := c.latest_from_autopilot("LOCAL_POSITION_NED")) is not None
           and math.hypot(p.x - 9.0, p.y - 6.0) < 0.15 and abs(p.z + 3.5) < 0.15)
    p = c.local_position()
    assert (p.x, p.y, p.z) == pytest.approx((9.0, 6.0, -3.5), abs=0.2)
    g = c.wait("GLOBAL_POSITION_INT")
    assert (g.lat, g.lon) == pytest.approx((lat, lon), abs=20)  # 20e-7 deg: 22 cm, 15 cm
    assert c.mode() == (PX4_MAIN_AUTO, 3)  # Hold
