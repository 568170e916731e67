"""Simulation control (MAV_CMD_USER_1..5): refused unless enabled; place, scenario, report."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import FlightMode, LandedState
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering

PLACE = mavlink2.MAV_CMD_USER_1
SCENARIO = mavlink2.MAV_CMD_USER_2
REPORT = mavlink2.MAV_CMD_USER_3
GOAL = mavlink2.MAV_CMD_USER_4
FREEZE = mavlink2.MAV_CMD_USER_5
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
DENIED = mavlink2.MAV_RESULT_DENIED


@pytest.mark.parametrize("command", [PLACE, SCENARIO, REPORT, GOAL, FREEZE])
def test_sim_control_is_unsupported_unless_enabled(command):
    pair = make_pair()
    pair.command(command, 5.0, 5.0, 0.0, 0.0)
    assert pair.last_ack(command).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert pair.ap.position == (15.0, 15.0, 0.0)


def test_place_landed_and_hovering():
    pair = make_pair(sim_control=True)
    pair.command(PLACE, 5.0, 6.0, math.pi / 2, 0)
    assert pair.last_ack(PLACE).result == ACCEPTED
    assert pair.ap.position == (5.0, 6.0, 0.0) and not pair.ap.armed
    assert pair.ap.yaw_rad == pytest.approx(math.pi / 2)
    pair.command(PLACE, 20.0, 10.0, 0.0, 1)
    assert pair.ap.armed and pair.ap.landed_state == LandedState.IN_AIR
    assert pair.ap.mode is FlightMode.AUTO_LOITER
    assert pair.ap.position == pytest.approx((20.0, 10.0, -1.5))  # scenario altitude
    pair.advance(pair.t + 5.0)
    assert pair.ap.position == pytest.approx((20.0, 10.0, -1.5), abs=0.01)  # holds there
    pair.command(PLACE, 10.0, 10.0, 0.0, 1, 2.0)
    assert pair.ap.position == pytest.approx((10.0, 10.0, -2.0))


def test_place_into_an_obstacle_or_outside_the_room_is_denied():
    pair = make_pair("paper-room", start=(3.0, 3.0), sim_control=True)
    pair.command(PLACE, 15.0, 15.0, 0.0, 0)  # the central block
    assert pair.last_ack(PLACE).result == DENIED
    pair.command(PLACE, -1.0, 5.0, 0.0, 0)
    assert pair.last_ack(PLACE).result == DENIED
    assert pair.ap.position == (3.0, 3.0, 0.0)
    assert any("place denied" in t for t in pair.texts())


def test_place_resets_a_crash_so_the_vehicle_can_fly_again():
    pair = make_pair(start=(27.0, 15.0), sim_control=True)
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(1.0, 0, 0, 0, until_s=16.0)
    assert pair.ap.crash_count == 1
    pair.command(PLACE, 15.0, 15.0, 0.0, 0)
    pair.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert pair.ap.armed  # Offboard is the mode after disarm; setpoints are fresh
    pair.command(REPORT)
    ack = pair.last_ack(REPORT)
    assert ack.result == ACCEPTED and ack.result_param2 == 1
    values = {m.name: m.value for m in pair.of_type("NAMED_VALUE_INT")}
    assert values == {"crash_cnt": 1}
    pair.command(GOAL, 1, 25.0, 5.0)
    assert pair.last_ack(GOAL).result_param2 == 0 and pair.ap.crash_count == 0


def test_scenario_start_and_goal_by_index():
    pair = make_pair(sim_control=True)
    pair.command(SCENARIO, 1, math.nan, 2, 7, 1)  # paper-room, start point 2, goal point 7
    ack = pair.last_ack(SCENARIO)
    assert ack.result == ACCEPTED and ack.result_param2 == 16
    assert pair.ap.scenario.name == "paper-room"
    start, goal = pair.ap.scenario.points_ne_m[2], pair.ap.scenario.points_ne_m[7]
    assert pair.ap.position[:2] == pytest.approx(tuple(start))
    assert pair.ap.in_air
    bearing = math.atan2(goal[1] - start[1], goal[0] - start[0])
    assert pair.ap.yaw_rad == pytest.approx(bearing)
    pair.command(REPORT)
    floats = {m.name: m.value for m in pair.of_type("NAMED_VALUE_FLOAT")}
    assert floats == pytest.approx({"goal_n": goal[0], "goal_e": goal[1]})
    pair.command(SCENARIO, math.nan, math.nan, 99)
    assert pair.last_ack(SCENARIO).result == DENIED


def test_procedural_scenario_and_refusal_in_flight_without_a_start():
    pair = make_pair(sim_control=True)
    armed_hovering(pair, until=8.0)
    pair.command(SCENARIO, -1, 3)
    assert pair.last_ack(SCENARIO).result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    pair.command(SCENARIO, -1, 3, 0)
    assert pair.last_ack(SCENARIO).result == ACCEPTED
    assert pair.ap.scenario.boxes or pair.ap.scenario.cylinders


def _frozen_in_offboard_at_1_m_s():
    """A vehicle flying forward at 1 m/s in OFFBOARD, just frozen."""
    pair = make_pair(sim_control=True)
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(1.0, 0, 0, 0, until_s=10.0)
    pair.command(FREEZE, 1)
    return pair


def test_freeze_stops_the_vehicle_and_its_timers():
    pair = _frozen_in_offboard_at_1_m_s()
    assert pair.last_ack(FREEZE).result_param2 == 1
    frozen_at = pair.ap.position
    pair.advance(pair.t + 5.0)  # no setpoints, but the loss timer does not run
    assert pair.ap.position == frozen_at and pair.ap.mode is FlightMode.OFFBOARD
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 0.2)
    pair.command(FREEZE, 0)
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 1.0)
    assert pair.ap.position[0] > frozen_at[0] + 0.5


def test_run_for_steps_exactly_that_long_then_freezes_by_itself():
    pair = _frozen_in_offboard_at_1_m_s()
    steps0, t0 = pair.ap.flight.counters.steps, pair.t
    pair.command(FREEZE, 0, 0.5)  # lockstep: half a second of flight, then frozen again
    ack = pair.last_ack(FREEZE)
    assert ack.result == ACCEPTED
    end_s = ack.result_param2 / 1000.0
    assert end_s == pytest.approx(t0 + 0.5, abs=1e-3)
    # however late the next command comes, the vehicle flew 0.5 s and no more
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 3.0)
    stepped = pair.ap.flight.counters.steps - steps0
    assert pair.ap.frozen and pair.ap.mode is FlightMode.OFFBOARD
    assert stepped == pytest.approx(0.5 * pair.ap.config.physics_rate_hz, abs=1)
    at = pair.ap.position
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 1.0)
    assert pair.ap.position == at
    # the same command again is the next step, not a retry of the last one
    steps1 = pair.ap.flight.counters.steps
    pair.command(FREEZE, 0, 0.5)  # the vehicle's clock stood still while frozen
    assert pair.last_ack(FREEZE).result_param2 / 1000.0 == pytest.approx(
        pair.ap.time_s + 0.5, abs=1e-9)
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 2.0)
    assert pair.ap.flight.counters.steps - steps1 == pytest.approx(stepped, abs=1)
    at = pair.ap.position
    # a numbered run sent again (its ack was late) is answered with the same end, runs nothing
    pair.command(FREEZE, 0, 0.5, 7)
    end7 = pair.last_ack(FREEZE).result_param2
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 2.0)
    at = pair.ap.position
    pair.command(FREEZE, 0, 0.5, 7, confirmation=1)
    assert pair.last_ack(FREEZE).result_param2 == end7
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 2.0)
    assert pair.ap.frozen and pair.ap.position == at
    pair.command(FREEZE, 0, 0.5, 8)  # the next number is the next step
    assert pair.last_ack(FREEZE).result_param2 > end7
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 2.0)
    assert pair.ap.position != at
    at = pair.ap.position
    # a freeze (or a plain resume) cancels a pending run; bad durations are refused
    pair.command(FREEZE, 0, 10.0)
    pair.command(FREEZE, 1)
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 1.0)
    assert pair.ap.frozen and pair.ap.position == at
    for bad in (-1.0, 1e6):
        pair.command(FREEZE, 0, bad)
        assert pair.last_ack(FREEZE).result == DENIED
    pair.command(FREEZE, 0, 0.0)  # 0: resume until told otherwise
    assert pair.last_ack(FREEZE).result_param2 == 0
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 1.0)
    assert not pair.ap.frozen and pair.ap.position[0] > at[0] + 0.5


def test_frozen_vehicle_clock_stands_still_and_a_run_ends_with_one_frame():
    # as PX4 in lockstep with a paused simulator: nothing a client sees ages while frozen
    pair = _frozen_in_offboard_at_1_m_s()
    t_frozen, vel = pair.ap.time_s, pair.of_type("LOCAL_POSITION_NED")[-1].vx
    assert vel > 0.5  # flying when frozen
    pair.clear()
    pair.advance(pair.t + 5.0)
    kinds = {r.msg.get_type() for r in pair.received}
    assert kinds == {"HEARTBEAT"}, kinds
    assert len(pair.received) == 5  # once a second
    assert pair.ap.time_s == t_frozen and pair.ap.frozen_s == pytest.approx(5.0)
    # a lockstep run: the clock runs 0.5 s, then stops; the last frame is stamped the end
    pair.clear()
    x0 = pair.ap.position[0]
    pair.command(FREEZE, 0, 0.5, 1)
    end_ms = pair.last_ack(FREEZE).result_param2
    pair.stream_body(1.0, 0, 0, 0, until_s=pair.t + 3.0)
    assert pair.ap.frozen and pair.ap.time_boot_ms == end_ms
    for kind in ("LOCAL_POSITION_NED", "ATTITUDE"):  # (the in-the-loop env needs the scan's)
        assert pair.of_type(kind)[-1].time_boot_ms == end_ms, kind
    stamps = [m.time_boot_ms for m in pair.of_type("LOCAL_POSITION_NED")]
    assert stamps == sorted(stamps) and max(stamps) == end_ms
    assert min(stamps) > int(t_frozen * 1000)  # the run went on from where it stopped
    # the position reported over the run is the vehicle's: it moved ~0.5 m, not 3.5 m
    lp = pair.of_type("LOCAL_POSITION_NED")
    assert 0.3 < lp[-1].x - x0 < 0.6
    assert abs(lp[-1].x - pair.ap.position[0]) < 0.06
