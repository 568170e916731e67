"""The mission protocol in memory (PX4's MavlinkMissionManager rules): upload, download,
clear, set current, malformed plans and their MAV_MISSION_RESULT, retries and timeouts."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.missions import REL, do_item, download, item, upload

M = mavlink2
NAN = math.nan


def _good_plan(pair):
    return [
        item(pair, 0, 20.0, 15.0, 3.0, hold_s=1.0, radius_m=0.5, current=1),
        item(pair, 1, 20.0, 20.0, 3.5, yaw_deg=90.0),
        do_item(pair, 2, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 2.0, -1.0),
        do_item(pair, 3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]


FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4",
          "x", "y", "z", "mission_type")


def _fields(m):
    """The item's fields, floats as their float32 bytes (NaN compares equal to NaN)."""
    return tuple(struct.pack("<f", v) if isinstance(v := getattr(m, f), float) else v
                 for f in FIELDS)


def _current(pair):
    return pair.of_type("MISSION_CURRENT")[-1]


def test_upload_then_download_gives_the_items_back_field_for_field():
    pair = make_pair()
    plan = _good_plan(pair)
    ack = upload(pair, plan)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert (ack.target_system, ack.target_component) == (245, 190)
    requests = pair.of_type("MISSION_REQUEST_INT")
    assert [r.seq for r in requests] == [0, 1, 2, 3]
    got = download(pair)
    # the vehicle-side parser round-trips every message; compare what the client decoded
    sent = [pair._vehicle_rx.parse_buffer(pair.wire(m))[0] for m in plan]
    assert [_fields(m) for m in got] == [_fields(m) for m in sent]
    assert [m.current for m in got] == [1, 0, 0, 0]
    (count,) = pair.of_type("MISSION_COUNT")
    assert count.count == 4
    pair.advance(pair.t + 1.1)  # the 1 Hz MISSION_CURRENT stream
    cur = _current(pair)
    assert (cur.seq, cur.total, cur.mission_state) == (0, 4, M.MISSION_STATE_NOT_STARTED)


def test_download_with_mission_request_float_answers_mission_item_in_degrees():
    pair = make_pair()
    upload(pair, _good_plan(pair))
    pair.send(pair.client.mission_request_list_encode(1, 1, 0))
    pair.send(pair.client.mission_request_encode(1, 1, 0, 0))
    (m,) = pair.of_type("MISSION_ITEM")
    lat, lon, _ = pair.ap.geo.to_global(20.0, 15.0, 0.0)
    assert m.x == pytest.approx(lat * 1e-7, abs=1e-6) and m.y == pytest.approx(lon * 1e-7, abs=1e-6)
    assert (m.frame, m.z) == (REL, 3.0)


BAD_ITEMS = [
    ("unsupported command", lambda p: do_item(p, 1, M.MAV_CMD_DO_JUMP, 0, 1),
     M.MAV_MISSION_UNSUPPORTED),
    ("unsupported position command", lambda p: item(p, 1, 20, 20, 3, command=M.MAV_CMD_NAV_LOITER_TURNS),
     M.MAV_MISSION_UNSUPPORTED),
    ("local frame", lambda p: item(p, 1, 20, 20, 3, frame=M.MAV_FRAME_LOCAL_NED),
     M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("NaN altitude", lambda p: item(p, 1, 20, 20, NAN), M.MAV_MISSION_INVALID_PARAM7),
    ("latitude out of range", lambda p: p.client.mission_item_int_encode(
        1, 1, 1, REL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 910_000_000, 0, 3.0, 0),
     M.MAV_MISSION_INVALID_PARAM5_X),
    ("NaN latitude (float item)", lambda p: p.client.mission_item_encode(
        1, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
        NAN, 8.5, 3.0, 0), M.MAV_MISSION_INVALID_PARAM5_X),
    ("fence vertex inside a mission", lambda p: item(
        p, 1, 20, 20, 3, command=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION), M.MAV_MISSION_ERROR),
    ("speed NaN", lambda p: do_item(p, 1, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, NAN),
     M.MAV_MISSION_INVALID_PARAM2),
]


@pytest.mark.parametrize("what,make_bad,result", BAD_ITEMS, ids=[b[0] for b in BAD_ITEMS])
def test_a_bad_item_is_refused_with_its_result_and_the_old_mission_stays(what, make_bad, result):
    pair = make_pair()
    good = _good_plan(pair)
    assert upload(pair, good).type == M.MAV_MISSION_ACCEPTED
    before = [_fields(m) for m in download(pair)]
    bad_plan = [item(pair, 0, 25.0, 25.0, 4.0), make_bad(pair), item(pair, 2, 5.0, 5.0, 2.0)]
    ack = upload(pair, bad_plan)
    assert ack.type == result, what
    assert "IGN MISSION_ITEM: Invalid item" in pair.texts()
    assert [_fields(m) for m in download(pair)] == before
    assert pair.ap.flight.mission.items[0].x == good[0].x  # the flying side kept it too


def test_too_many_items_is_no_space_and_nothing_is_stored():
    pair = make_pair()
    upload(pair, _good_plan(pair))
    pair.send(pair.client.mission_count_encode(1, 1, 5000, 0))
    assert pair.of_type("MISSION_ACK")[-1].type == M.MAV_MISSION_NO_SPACE
    assert len(download(pair)) == 4


def test_out_of_order_items_are_ignored_the_request_is_resent_then_the_transfer_times_out():
    pair = make_pair()
    upload(pair, _good_plan(pair))
    plan = [item(pair, k, 10.0 + k, 10.0, 2.0) for k in range(3)]
    t0 = pair.t
    start = len(pair.received)
    pair.send(pair.client.mission_count_encode(1, 1, 3, 0))
    n_acks = len(pair.of_type("MISSION_ACK"))
    pair.send(plan[1])  # seq 1 while 0 was asked for: ignored
    assert len(pair.of_type("MISSION_ACK")) == n_acks

    def requests():
        return [r for r in pair.received[start:] if r.msg.get_type() == "MISSION_REQUEST_INT"]

    assert [r.msg.seq for r in requests()] == [0]
    pair.advance(t0 + 1.0)  # retries every 0.25 s, always for seq 0
    reqs = requests()
    assert len(reqs) >= 4 and {r.msg.seq for r in reqs} == {0}
    gaps = [b.t_s - a.t_s for a, b in zip(reqs, reqs[1:], strict=False)]
    assert all(0.25 <= g <= 0.3 for g in gaps), gaps
    pair.advance(t0 + 5.2)  # no message from the partner for 5 s: abort
    assert "Operation timeout" in pair.texts()
    count = len(pair.of_type("MISSION_REQUEST_INT"))
    pair.advance(t0 + 7.0)
    assert len(pair.of_type("MISSION_REQUEST_INT")) == count  # no more retries
    pair.send(plan[0])
    assert pair.of_type("MISSION_ACK")[-1].type == M.MAV_MISSION_ERROR
    assert "IGN MISSION_ITEM: No transfer" in pair.texts()
    assert len(download(pair)) == 4  # the old mission


def test_fewer_items_than_counted_never_store_a_partial_plan():
    pair = make_pair()
    upload(pair, _good_plan(pair))
    plan = [item(pair, k, 10.0 + k, 10.0, 2.0) for k in range(2)]
    assert upload(pair, plan, count=3) is None  # vehicle asks for seq 2, client has none
    pair.advance(pair.t + 6.0)
    assert "Operation timeout" in pair.texts()
    assert len(download(pair)) == 4


def test_a_repeated_count_before_item_0_resends_request_0_and_later_is_busy():
    pair = make_pair()
    plan = [item(pair, k, 10.0 + k, 10.0, 2.0) for k in range(2)]
    pair.send(pair.client.mission_count_encode(1, 1, 2, 0))
    pair.send(pair.client.mission_count_encode(1, 1, 2, 0))
    assert [m.seq for m in pair.of_type("MISSION_REQUEST_INT")] == [0, 0]
    pair.send(plan[0])
    pair.send(pair.client.mission_count_encode(1, 1, 2, 0))
    assert pair.of_type("MISSION_ACK")[-1].type == M.MAV_MISSION_ERROR
    assert "WPM: REJ. CMD: Busy" in pair.texts()


def test_a_repeat_of_the_last_item_after_the_ack_is_acked_again():
    pair = make_pair()
    plan = _good_plan(pair)
    upload(pair, plan)
    pair.send(plan[-1])
    acks = pair.of_type("MISSION_ACK")
    assert [a.type for a in acks[-2:]] == [M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_ACCEPTED]


def test_an_item_from_another_client_during_an_upload_is_rejected():
    pair = make_pair()
    pair.send(pair.client.mission_count_encode(1, 1, 2, 0))
    intruder = mavlink2.MAVLink(None, srcSystem=200, srcComponent=190)
    data = intruder.mission_item_int_encode(1, 1, 0, REL, 16, 0, 1, 0, 0, 0, 0, 1, 1,
                                            2.0).pack(intruder)
    for m in pair._vehicle_rx.parse_buffer(data):
        pair.ap.handle(m, pair.t, "api")
    pair.drain()
    assert "REJ. MIS ITEM: partner id mismatch" in pair.texts()


@pytest.mark.parametrize("mission_type", [M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_plans_answer_at_once(mission_type):
    pair = make_pair()
    assert download(pair, mission_type) == []
    (count,) = pair.of_type("MISSION_COUNT")
    assert (count.count, count.mission_type) == (0, mission_type)
    assert upload(pair, [], mission_type).type == M.MAV_MISSION_ACCEPTED  # empty: QGC sends it
    ack = upload(pair, [item(pair, 0, 10, 10, 2, mission_type=mission_type)], mission_type)
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, mission_type)
    assert any("upload is not supported by the simulator" in t for t in pair.texts())
    # nothing hangs: a mission upload works straight after
    assert upload(pair, _good_plan(pair)).type == M.MAV_MISSION_ACCEPTED


def test_an_unknown_mission_type_is_invalid():
    pair = make_pair()
    pair.send(pair.client.mission_count_encode(1, 1, 1, M.MAV_MISSION_TYPE_ALL))
    assert pair.of_type("MISSION_ACK")[-1].type == M.MAV_MISSION_INVALID


def test_clear_all_and_count_zero_clear_the_mission():
    pair = make_pair()
    upload(pair, _good_plan(pair))
    pair.send(pair.client.mission_clear_all_encode(1, 1, 0))
    assert pair.of_type("MISSION_ACK")[-1].type == M.MAV_MISSION_ACCEPTED
    assert download(pair) == []
    pair.advance(pair.t + 1.1)
    cur = _current(pair)
    assert (cur.seq, cur.total, cur.mission_state) == (0, 0, M.MISSION_STATE_NO_MISSION)
    upload(pair, _good_plan(pair))
    assert upload(pair, []).type == M.MAV_MISSION_ACCEPTED
    assert download(pair) == []


def test_set_current_by_message_and_by_command():
    pair = make_pair()
    upload(pair, _good_plan(pair))
    pair.send(pair.client.mission_set_current_encode(1, 1, 2))
    assert _current(pair).seq == 2
    assert [m.current for m in download(pair)] == [0, 0, 1, 0]
    pair.send(pair.client.mission_set_current_encode(1, 1, 9))
    assert "WPM: WP CURR CMD: Not in list" in pair.texts()
    assert pair.ap.flight.mission.current == 2
    pair.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert pair.last_ack(M.MAV_CMD_DO_SET_MISSION_CURRENT).result == M.MAV_RESULT_ACCEPTED
    assert _current(pair).seq == 1
    pair.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 7)
    assert pair.last_ack(M.MAV_CMD_DO_SET_MISSION_CURRENT).result == M.MAV_RESULT_DENIED


def test_mission_mode_needs_a_mission_to_arm_or_to_switch_to_in_the_air():
    pair = make_pair()
    pair.set_mode(4, 4)
    assert pair.last_ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED  # disarmed
    pair.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert pair.last_ack(M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Preflight Fail: No valid mission" in pair.texts()
    assert "Arming denied: Resolve system health failures first" in pair.texts()
    pair.set_mode(4, 3)
    pair.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    pair.command(M.MAV_CMD_NAV_TAKEOFF)
    pair.advance(6.0)
    pair.set_mode(4, 4)
    assert pair.last_ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Switching to Mission is currently not available" in pair.texts()
    assert pair.ap.mode.name == "AUTO_LOITER"


def test_mission_time_scale_stretches_the_retry_and_the_timeout():
    pair = make_pair(mission_time_scale=4.0)  # a transport at 4x real time
    start = len(pair.received)
    pair.send(pair.client.mission_count_encode(1, 1, 2, 0))
    pair.advance(pair.t + 3.5)
    reqs = [r.t_s for r in pair.received[start:] if r.msg.get_type() == "MISSION_REQUEST_INT"]
    assert len(reqs) == 4  # at 0 and every 1.0 s (4 x 0.25 s)
    assert all(0.99 <= b - a <= 1.1 for a, b in zip(reqs, reqs[1:], strict=False))
    pair.advance(19.9)
    assert "Operation timeout" not in pair.texts()
    pair.advance(21.0)
    t_out = next(r.t_s for r in pair.received if r.msg.get_type() == "STATUSTEXT"
                 and r.msg.text == "Operation timeout")
    assert 20.0 <= t_out <= 20.2  # 4 x 5 s
