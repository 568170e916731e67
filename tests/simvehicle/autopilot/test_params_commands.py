"""Parameter protocol and command handling (acks, retries, targets) in memory."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import FlightMode
from simvehicle.autopilot.params import INT32, REAL32, decode_param_value, encode_param_value
from tests.simvehicle.autopilot.conftest import make_pair

ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED


def _param_values(pair, name=None):
    out = pair.of_type("PARAM_VALUE")
    return [m for m in out if name is None or m.param_id == name]


# ------------------------------------------------------------------------ parameters


def test_request_list_sends_every_parameter_once_in_index_order(pair):
    pair.send(pair.client.param_request_list_encode(1, 1))
    pair.advance(pair.t + 1.0)  # paced: LIST_BURST values every LIST_PERIOD_S
    values = _param_values(pair)
    hash_check = values.pop(0)  # PX4 sends _HASH_CHECK (index -1, UINT32) first
    assert (hash_check.param_id, hash_check.param_index) == ("_HASH_CHECK", 65535)
    assert hash_check.param_type == mavlink2.MAV_PARAM_TYPE_UINT32
    count = len(pair.ap.params)
    assert len(values) == count
    assert [m.param_index for m in values] == list(range(count))
    assert all(m.param_count == count for m in values)
    by_name = {m.param_id: m for m in values}
    assert by_name["COM_OBL_RC_ACT"].param_type == INT32
    assert decode_param_value(by_name["CAL_ACC0_ID"].param_value, INT32) == 1310988
    assert by_name["MIS_TAKEOFF_ALT"].param_type == REAL32
    assert by_name["MIS_TAKEOFF_ALT"].param_value == 2.5


def test_request_read_by_name_and_by_index(pair):
    pair.send(pair.client.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    (by_name,) = _param_values(pair)
    assert (by_name.param_id, by_name.param_value) == ("COM_OF_LOSS_T", 1.0)
    pair.clear()
    pair.send(pair.client.param_request_read_encode(1, 1, b"", by_name.param_index))
    (by_index,) = _param_values(pair)
    assert by_index.param_id == "COM_OF_LOSS_T"
    pair.clear()
    pair.send(pair.client.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    assert _param_values(pair) == []
    assert any("unknown param: NO_SUCH_PARAM" in t for t in pair.texts())


def test_set_int32_bytewise_is_stored_and_echoed(pair):
    wire = encode_param_value(5, INT32)
    pair.send(pair.client.param_set_encode(1, 1, b"COM_OBL_RC_ACT", wire, INT32))
    (echo,) = _param_values(pair, "COM_OBL_RC_ACT")
    assert echo.param_type == INT32
    assert decode_param_value(echo.param_value, INT32) == 5
    assert pair.ap.params.get("COM_OBL_RC_ACT") == 5


def test_set_with_the_wrong_type_is_rejected_and_not_applied(pair):
    # 5.0 as REAL32 into an INT32 parameter: PX4's "param types mismatch".
    pair.send(pair.client.param_set_encode(1, 1, b"COM_OBL_RC_ACT", 5.0, REAL32))
    assert _param_values(pair) == []
    assert pair.ap.params.get("COM_OBL_RC_ACT") == 0
    assert any(t.startswith("param types mismatch param: COM_OBL_RC_ACT") for t in pair.texts())


def test_set_out_of_range_or_nan_returns_the_unchanged_value(pair):
    pair.send(pair.client.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 1000.0, REAL32))
    pair.send(pair.client.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", math.nan, REAL32))
    echoes = _param_values(pair, "MIS_TAKEOFF_ALT")
    assert [m.param_value for m in echoes] == [2.5, 2.5]
    assert pair.ap.params.get("MIS_TAKEOFF_ALT") == 2.5
    assert any("unsupported param value: MIS_TAKEOFF_ALT" in t for t in pair.texts())


def test_parameter_changes_reach_every_link():
    pair = make_pair(links=("api", "gcs"))
    pair.send(pair.client.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 3.0, REAL32))
    echo = [r for r in pair.received if r.msg.get_type() == "PARAM_VALUE"]
    assert [r.link for r in echo] == ["*"]  # None: every link
    assert pair.ap.params.get("MPC_XY_VEL_MAX") == 3.0


# ------------------------------------------------------------------------ commands


def test_every_command_copy_gets_exactly_one_final_ack_and_executes_once(pair):
    pair.command(ARM, 1)
    pair.advance(0.5)
    pair.command(ARM, 1)  # MAVSDK-style retry: identical copy
    pair.advance(1.0)
    pair.command(ARM, 1, confirmation=1)  # pymavlink-style retry
    acks = pair.acks(ARM)
    assert [a.result for a in acks] == [ACCEPTED] * 3
    assert all(a.target_system == 245 and a.target_component == 190 for a in acks)
    assert pair.ap.events().count("armed by external command") == 1
    assert pair.ap.counters.command_retries == 2


def test_a_retry_after_a_state_change_executes_again():
    pair = make_pair()
    pair.command(ARM, 1)
    pair.command(ARM, 0)
    pair.command(ARM, 1)  # same params as the first, but the state changed in between
    assert pair.ap.armed
    assert [a.result for a in pair.acks(ARM)] == [ACCEPTED] * 3
    assert pair.ap.events().count("armed by external command") == 2


def test_unknown_command_is_unsupported(pair):
    pair.command(12345, 1, 2, 3)
    assert pair.last_ack(12345).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_commands_for_another_system_or_component_are_ignored(pair):
    pair.command(ARM, 1, target_system=2)
    pair.command(ARM, 1, target_component=42)
    assert pair.acks() == []
    assert not pair.ap.armed
    assert pair.ap.counters.foreign_target_ignored == 2
    pair.command(ARM, 1, target_system=0, target_component=0)  # broadcast is ours
    assert pair.ap.armed


def test_request_message_autopilot_version_then_ack(pair):
    pair.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    kinds = [r.msg.get_type() for r in pair.received if r.msg.get_type() in
             ("AUTOPILOT_VERSION", "COMMAND_ACK")]
    assert kinds == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    (version,) = pair.of_type("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert pair.last_ack(mavlink2.MAV_CMD_REQUEST_MESSAGE).result == ACCEPTED
    pair.command(mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, target_component=99)
    assert len(pair.of_type("AUTOPILOT_VERSION")) == 2  # any component, like PX4
    pair.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
    home = pair.of_type("HOME_POSITION")[-1]
    assert (home.x, home.y, home.z) == (15.0, 15.0, 0.0)
    pair.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 397)  # COMPONENT_METADATA: not here
    assert pair.last_ack(mavlink2.MAV_CMD_REQUEST_MESSAGE).result == mavlink2.MAV_RESULT_DENIED


def test_takeoff_over_command_int(pair):
    pair.command(ARM, 1)
    pair.send(pair.client.command_int_encode(
        1, 1, mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0,
        math.nan, math.nan, math.nan, math.nan, 0, 0, math.nan))
    assert pair.last_ack(mavlink2.MAV_CMD_NAV_TAKEOFF).result == ACCEPTED
    assert pair.ap.mode is FlightMode.AUTO_TAKEOFF


def test_set_mode_message_is_acked_as_do_set_mode(pair):
    pair.send(pair.client.set_mode_encode(1, 1, FlightMode.POSCTL.custom_mode))
    assert pair.ap.mode is FlightMode.POSCTL
    assert pair.last_ack(mavlink2.MAV_CMD_DO_SET_MODE).result == ACCEPTED


def test_unsupported_modes_and_arm_params_are_refused(pair):
    pair.set_mode(2)  # Altitude
    assert pair.last_ack(mavlink2.MAV_CMD_DO_SET_MODE).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert pair.ap.mode is FlightMode.AUTO_LOITER
    pair.command(ARM, 2)
    assert pair.last_ack(ARM).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert any(t.startswith("Unsupported ARM_DISARM param") for t in pair.texts())
    assert any("Altitude is not supported" in t for t in pair.texts())


def test_ping_and_timesync_replies(pair):
    pair.send(pair.client.ping_encode(123456, 7, 0, 0))
    (ping,) = [m for m in pair.of_type("PING") if m.target_system != 0]  # not our 1 Hz pings
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (
        123456, 7, 245, 190)
    pair.advance(2.0)
    pair.send(pair.client.timesync_encode(0, 987654321))
    replies = [m for m in pair.of_type("TIMESYNC") if m.tc1 != 0]
    assert [(m.tc1, m.ts1) for m in replies] == [(2_000_000_000, 987654321)]


def test_replies_go_to_the_requesting_link_and_foreign_setpoints_are_ignored():
    pair = make_pair(links=("api", "gcs"))
    pair.send(pair.client.ping_encode(1, 2, 0, 0), link="gcs")
    pair.send(pair.client.param_request_read_encode(1, 1, b"SIM_COLLIDE", -1), link="gcs")
    replies = [(r.link, r.msg.get_type()) for r in pair.received
               if r.msg.get_type() in ("PING", "PARAM_VALUE")
               and getattr(r.msg, "target_system", 1) != 0]  # replies, not PING requests
    assert replies == [("gcs", "PING"), ("gcs", "PARAM_VALUE")]
    pair.velocity_body(1.0, 0.0, 0.0, 0.0, target_system=7)
    assert pair.ap.counters.setpoints_accepted == 0
    assert pair.ap.counters.foreign_target_ignored == 1
