"""Arming, takeoff, hold, landing, auto-disarm and crashes, in memory with explicit time."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import FlightMode, LandedState
from simvehicle.autopilot.params import REAL32
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering

ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED


def _landed_states(pair):
    return [m.landed_state for m in pair.of_type("EXTENDED_SYS_STATE")]


@pytest.mark.parametrize("takeoff_alt", [1.5, 4.0])
def test_takeoff_climbs_to_mis_takeoff_alt_then_holds(takeoff_alt):
    pair = make_pair()
    armed_hovering(pair, alt_param=takeoff_alt, until=1.0)
    assert pair.ap.mode is FlightMode.AUTO_TAKEOFF
    assert pair.ap.landed_state == LandedState.TAKEOFF
    pair.advance(10.0)
    n, e, d = pair.ap.position
    assert pair.ap.mode is FlightMode.AUTO_LOITER
    assert -d == pytest.approx(takeoff_alt, abs=0.05)
    assert (n, e) == pytest.approx((15.0, 15.0), abs=0.02)
    assert pair.ap.landed_state == LandedState.IN_AIR
    assert "Takeoff detected" in pair.texts()
    states = _landed_states(pair)
    assert states[0] == LandedState.ON_GROUND and LandedState.TAKEOFF in states
    assert states[-1] == LandedState.IN_AIR


def test_takeoff_command_altitude_overrides_the_parameter():
    pair = make_pair()
    pair.command(ARM, 1)
    home_amsl = pair.ap.config.home_alt_m
    pair.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, home_amsl + 3.0)
    pair.advance(12.0)
    assert -pair.ap.position[2] == pytest.approx(3.0, abs=0.05)


def test_hold_and_position_mode_hold_position():
    pair = make_pair()
    armed_hovering(pair, until=8.0)
    start = pair.ap.position
    pair.set_mode(3)  # Position, no sticks
    pair.advance(20.0)
    assert pair.ap.mode is FlightMode.POSCTL
    assert pair.ap.position == pytest.approx(start, abs=0.02)


def test_land_touches_down_and_auto_disarms_after_com_disarm_land():
    pair = make_pair(stream_rates_hz={"EXTENDED_SYS_STATE": 5.0, "ATTITUDE": 0.0})
    armed_hovering(pair, until=8.0)
    pair.command(mavlink2.MAV_CMD_NAV_LAND)
    assert pair.last_ack(mavlink2.MAV_CMD_NAV_LAND).result == ACCEPTED
    assert "Landing at current position" in pair.texts()
    pair.advance(9.0)
    assert pair.ap.landed_state == LandedState.LANDING
    # 2.5 m at MPC_LAND_SPEED 0.7 m/s: about 3.6 s
    pair.advance(13.0)
    assert pair.ap.landed_state == LandedState.ON_GROUND and pair.ap.armed
    touchdown = next(r.t_s for r in pair.received if r.msg.get_type() == "STATUSTEXT"
                     and r.msg.text == "Landing detected")
    pair.advance(touchdown + 1.9)
    assert pair.ap.armed  # COM_DISARM_LAND = 2 s
    pair.advance(touchdown + 2.1)
    assert not pair.ap.armed
    assert "Disarmed by landing" in pair.texts()
    assert pair.ap.mode is FlightMode.AUTO_LOITER  # back to the mode before Land
    assert pair.ap.position[2] == 0.0


def test_armed_without_takeoff_disarms_after_com_disarm_prflt(pair):
    pair.command(ARM, 1)
    pair.advance(9.9)
    assert pair.ap.armed
    pair.advance(10.1)
    assert not pair.ap.armed
    assert "Disarmed by auto preflight disarming" in pair.texts()


def test_disarm_in_the_air_needs_force_and_then_the_vehicle_falls():
    pair = make_pair()
    armed_hovering(pair, until=8.0)
    pair.command(ARM, 0)
    assert pair.last_ack(ARM).result == REJECTED
    assert "Disarming denied: not landed" in pair.texts()
    assert pair.ap.armed
    pair.command(ARM, 0, 21196)
    assert pair.last_ack(ARM).result == ACCEPTED and not pair.ap.armed
    pair.advance(10.0)
    assert pair.ap.position[2] == 0.0
    assert pair.ap.crash_count == 1  # 2.5 m free fall hits at ~7 m/s


def test_arming_is_refused_in_land_mode_and_forced_arm_skips_checks(pair):
    pair.command(mavlink2.MAV_CMD_NAV_LAND)
    pair.command(ARM, 1)
    assert pair.last_ack(ARM).result == REJECTED
    assert "Preflight Fail: Mode not suitable for arming" in pair.texts()
    pair.command(ARM, 1, 21196)
    assert pair.ap.armed


def test_flying_into_a_wall_is_a_crash():
    pair = make_pair(start=(27.0, 15.0))
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(1.0, 0, 0, 0, until_s=16.0)  # north wall at 30 m, radius 0.3 m
    assert pair.ap.crash_count == 1
    assert not pair.ap.armed
    assert pair.ap.landed_state == LandedState.ON_GROUND
    n, _, d = pair.ap.position
    # lies where it hit the wall (contact at 29.7 m), 5 cm clear of it
    assert n == pytest.approx(29.65, abs=0.011) and d == 0.0
    crash_texts = [m for m in pair.of_type("STATUSTEXT") if m.text.startswith("Crash")]
    assert crash_texts and crash_texts[0].severity == mavlink2.MAV_SEVERITY_CRITICAL
    assert "Crash: collision at N 29.70 E 15.00 m, motors stopped" in pair.texts()
    assert "Crash: vehicle landed and disarmed; arm to fly on" in pair.texts()
    assert any(e.startswith("crash #1") for e in pair.ap.events())
    # landed after the crash: it can be armed again and fly on (as in PX4 SITL)
    pair.command(ARM, 1)
    assert pair.last_ack(ARM).result == mavlink2.MAV_RESULT_ACCEPTED
    pair.command(mavlink2.MAV_CMD_NAV_TAKEOFF)
    pair.advance(pair.t + 6.0)
    assert pair.ap.in_air and pair.ap.crash_count == 1
    assert pair.ap.position[2] == pytest.approx(-2.5, abs=0.2)


def test_arming_is_refused_with_a_reason_while_touching_an_obstacle():
    pair = make_pair(start=(27.0, 15.0))
    pair.ap.flight.physics.reset(0, np.array([29.8, 15.0, 0.0]), 0.0)  # 0.2 m from the wall
    pair.command(ARM, 1)
    assert pair.last_ack(ARM).result == REJECTED
    assert any("touches a wall or obstacle" in t for t in pair.texts())
    assert "Arming denied: Resolve system health failures first" in pair.texts()


def test_sim_collide_zero_only_stops_the_vehicle():
    pair = make_pair(start=(27.0, 15.0))
    pair.send(pair.client.param_set_encode(1, 1, b"SIM_COLLIDE", 0.0, mavlink2.MAV_PARAM_TYPE_INT32))
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(1.0, 0, 0, 0, until_s=16.0)
    assert pair.ap.crash_count == 0 and pair.ap.armed
    assert pair.ap.flight.counters.collisions >= 1
    # stopped just clear of the wall (contact at 29.7 m, radius 0.3 m), still in the air
    assert 29.67 < pair.ap.position[0] < 29.7
    assert pair.ap.position[2] == pytest.approx(-2.5, abs=0.1)
    # a command away from the wall moves it again (it was pinned once: a step that starts
    # inside the radius band collides at once)
    hits = pair.ap.flight.counters.collisions
    pair.stream_body(-1.0, 0, 0, 0, until_s=20.0)
    assert pair.ap.position[0] < 27.5
    # (at most one more touch while the last forward setpoint is still in effect)
    assert pair.ap.flight.counters.collisions <= hits + 1


def test_mpc_xy_vel_max_limits_offboard_speed():
    pair = make_pair(start=(3.0, 15.0))
    pair.send(pair.client.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 0.5, REAL32))
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(3.0, 0, 0, 0, until_s=18.0)
    assert pair.ap.flight.command_ned[0] == pytest.approx(0.5)
    assert 0.4 < pair.ap.velocity[0] <= 0.5


def test_return_flies_home_at_altitude_and_lands():
    pair = make_pair(start=(10.0, 10.0))
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    pair.stream_body(1.0, 1.0, 0, 0, until_s=14.0)
    assert pair.ap.position[0] > 13.0
    pair.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert pair.ap.mode is FlightMode.AUTO_RTL
    pair.advance(40.0)
    n, e, d = pair.ap.position
    assert (n, e, d) == pytest.approx((10.0, 10.0, 0.0), abs=0.3)
    assert pair.ap.landed_state == LandedState.ON_GROUND
