"""Offboard like PX4: proof of life, setpoint frames and masks, loss failsafe per action."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import FlightMode, LandedState
from simvehicle.autopilot.offboard import MASK_POSITION_YAW, MASK_VELOCITY_YAW
from simvehicle.autopilot.params import INT32, encode_param_value
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering

DO_SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
OFFBOARD_MAIN = 6


def _hovering(**kw):
    pair = make_pair(**kw)
    armed_hovering(pair, until=8.0)
    assert pair.ap.mode is FlightMode.AUTO_LOITER and pair.ap.landed_state == LandedState.IN_AIR
    return pair


def _offboard(pair, until: float = 10.0):
    pair.stream_body(0, 0, 0, 0, until_s=pair.t + 0.3)
    pair.set_mode(OFFBOARD_MAIN)
    assert pair.last_ack(DO_SET_MODE).result == ACCEPTED
    assert pair.ap.mode is FlightMode.OFFBOARD


def test_offboard_is_refused_without_proof_of_life():
    pair = _hovering()
    pair.set_mode(OFFBOARD_MAIN)
    assert pair.last_ack(DO_SET_MODE).result == REJECTED
    assert pair.ap.mode is FlightMode.AUTO_LOITER
    assert "Switching to Offboard is currently not available" in pair.texts()


def test_offboard_is_refused_when_the_last_setpoint_is_older_than_com_of_loss_t():
    pair = _hovering()
    pair.velocity_body(0, 0, 0, 0)
    pair.advance(pair.t + 1.05)  # COM_OF_LOSS_T = 1 s
    pair.set_mode(OFFBOARD_MAIN)
    assert pair.last_ack(DO_SET_MODE).result == REJECTED


def test_offboard_is_accepted_with_a_2_hz_stream_and_kept():
    pair = _hovering()
    pair.advance(pair.t + 2.0, lambda _t: pair.velocity_body(0, 0, 0, 0), period_s=0.5)
    pair.set_mode(OFFBOARD_MAIN)
    assert pair.last_ack(DO_SET_MODE).result == ACCEPTED
    pair.advance(pair.t + 5.0, lambda _t: pair.velocity_body(0, 0, 0, 0), period_s=0.5)
    assert pair.ap.mode is FlightMode.OFFBOARD
    assert not pair.ap.failsafe


def test_offboard_selected_while_disarmed_is_allowed_but_arming_then_needs_the_signal(pair):
    pair.set_mode(OFFBOARD_MAIN)
    assert pair.last_ack(DO_SET_MODE).result == ACCEPTED  # PX4: always allowed disarmed
    pair.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert pair.last_ack(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM).result == REJECTED
    assert "Preflight Fail: No offboard signal" in pair.texts()
    assert "Arming denied: Resolve system health failures first" in pair.texts()
    pair.velocity_body(0, 0, 0, 0)
    pair.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert pair.ap.armed


def test_body_velocity_moves_along_the_nose_and_positive_yaw_rate_turns_clockwise():
    pair = make_pair(yaw=math.pi / 2)  # facing east
    armed_hovering(pair, until=8.0)
    _offboard(pair)
    n0, e0, d0 = pair.ap.position
    pair.stream_body(1.0, 0.0, 0.0, 0.0, until_s=pair.t + 5.0)
    n1, e1, d1 = pair.ap.position
    assert e1 - e0 > 3.0 and abs(n1 - n0) < 0.05 and abs(d1 - d0) < 0.05
    pair.stream_body(0.0, 1.0, 0.0, 0.0, until_s=pair.t + 5.0)  # right of east = south
    n2, e2, _ = pair.ap.position
    assert n2 - n1 < -3.0
    yaw0 = pair.ap.yaw_rad
    pair.stream_body(0.0, 0.0, 0.0, 0.2, until_s=pair.t + 3.0)
    assert pair.ap.yaw_rad - yaw0 > 0.3  # clockwise seen from above: yaw increases


def test_local_ned_velocity_with_yaw_and_position_masks():
    pair = _hovering()
    _offboard(pair)
    pair.advance(pair.t + 6.0, lambda _t: pair.setpoint(
        mavlink2.MAV_FRAME_LOCAL_NED, MASK_VELOCITY_YAW, vel=(0.0, -1.0, 0.0),
        yaw=-math.pi / 2))
    _, e, _ = pair.ap.position
    assert e < 11.0
    assert pair.ap.yaw_rad == pytest.approx(-math.pi / 2, abs=0.05)
    pair.advance(pair.t + 20.0, lambda _t: pair.setpoint(
        mavlink2.MAV_FRAME_LOCAL_NED, MASK_POSITION_YAW, pos=(20.0, 18.0, -1.5), yaw=0.0))
    n, e, d = pair.ap.position
    assert (n, e, d) == pytest.approx((20.0, 18.0, -1.5), abs=0.1)
    assert pair.ap.yaw_rad == pytest.approx(0.0, abs=0.02)


@pytest.mark.parametrize("frame", [mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_BODY_FRD,
                                   mavlink2.MAV_FRAME_LOCAL_OFFSET_NED])
def test_other_frames_are_rejected_with_px4s_statustext(pair, frame):
    pair.setpoint(frame, 1479, vel=(1.0, 0.0, 0.0))
    assert pair.ap.counters.setpoints_rejected == 1
    assert pair.ap.counters.setpoints_accepted == 0
    assert f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported" in pair.texts()


def test_invalid_setpoints_are_rejected_and_do_not_count_as_proof_of_life(pair):
    body = mavlink2.MAV_FRAME_BODY_NED
    pair.setpoint(body, 0b0000_1111_1111_1111)  # nothing left
    pair.setpoint(body, 1479, vel=(math.nan, 0.0, 0.0))
    pair.setpoint(body, 1479, vel=(0.0, 0.0, 0.0), yaw_rate=math.inf)
    pair.setpoint(mavlink2.MAV_FRAME_LOCAL_NED, 0b0000_0010_0011_1111)  # force + accel
    assert pair.ap.counters.setpoints_rejected == 4
    assert "SET_POSITION_TARGET_LOCAL_NED invalid" in pair.texts()
    assert "SET_POSITION_TARGET_LOCAL_NED force not supported" in pair.texts()
    pair.set_mode(OFFBOARD_MAIN)
    pair.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert not pair.ap.armed


def _set_loss_action(pair, value: int) -> None:
    pair.send(pair.client.param_set_encode(1, 1, b"COM_OBL_RC_ACT",
                                           encode_param_value(value, INT32), INT32))
    assert pair.ap.params.get("COM_OBL_RC_ACT") == value


@pytest.mark.parametrize(("action", "mode"), [
    (0, FlightMode.POSCTL), (1, FlightMode.POSCTL), (3, FlightMode.AUTO_RTL),
    (4, FlightMode.AUTO_LAND), (5, FlightMode.AUTO_LOITER), (6, FlightMode.TERMINATION),
])
def test_offboard_loss_runs_com_obl_rc_act(action, mode):
    pair = _hovering(stream_rates_hz={"HEARTBEAT": 1.0, "ATTITUDE": 0.0, "TIMESYNC": 0.0,
                                      "LOCAL_POSITION_NED": 0.0, "DISTANCE_SENSOR": 0.0,
                                      "OBSTACLE_DISTANCE": 0.0, "ODOMETRY": 0.0,
                                      "ATTITUDE_QUATERNION": 0.0, "GLOBAL_POSITION_INT": 0.0,
                                      "POSITION_TARGET_LOCAL_NED": 0.0})
    _set_loss_action(pair, action)
    _offboard(pair)
    last = pair.t
    pair.advance(last + 0.95)
    assert pair.ap.mode is FlightMode.OFFBOARD and not pair.ap.failsafe
    pair.advance(last + 1.1)
    assert pair.ap.mode is mode
    assert any(t.startswith("Failsafe activated") for t in pair.texts())
    beats = pair.of_type("HEARTBEAT", since=last + 1.1)
    pair.advance(pair.t + 1.5)
    beats = pair.of_type("HEARTBEAT", since=last + 1.1)
    assert beats and beats[-1].custom_mode == mode.custom_mode
    expected = (mavlink2.MAV_STATE_FLIGHT_TERMINATION if mode is FlightMode.TERMINATION
                else mavlink2.MAV_STATE_CRITICAL)
    assert beats[-1].system_status == expected


def test_offboard_loss_disarm_action_drops_the_vehicle():
    pair = _hovering()
    _set_loss_action(pair, 7)
    _offboard(pair)
    pair.advance(pair.t + 1.1)
    assert not pair.ap.armed
    pair.advance(pair.t + 2.0)
    assert pair.ap.landed_state == LandedState.ON_GROUND
    assert pair.ap.crash_count == 1  # fell from 2.5 m


def test_offboard_resumes_when_the_signal_returns_and_a_mode_change_clears_failsafe():
    pair = _hovering()
    _set_loss_action(pair, 5)
    _offboard(pair)
    pair.advance(pair.t + 1.5)
    assert pair.ap.mode is FlightMode.AUTO_LOITER and pair.ap.failsafe
    pair.stream_body(0, 0, 0, 0, until_s=pair.t + 0.2)
    assert pair.ap.mode is FlightMode.OFFBOARD and not pair.ap.failsafe
    pair.advance(pair.t + 1.5)
    assert pair.ap.failsafe
    pair.set_mode(3)  # the user takes over in Position
    assert pair.ap.mode is FlightMode.POSCTL and not pair.ap.failsafe
