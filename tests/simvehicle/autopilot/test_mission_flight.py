"""AUTO.MISSION, Return, DO_REPOSITION and global offboard setpoints, flown in memory
(empty room, start at N 15 E 15, exact telemetry)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import FlightMode, LandedState
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering
from tests.simvehicle.autopilot.missions import do_item, item, upload

M = mavlink2
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def _fly(pair, until_s: float, step_s: float = 0.1):
    """Advance in small steps, recording (t, true position, mode) each step."""
    track = []
    while pair.t < until_s:
        pair.advance(pair.t + step_s)
        track.append((pair.t, pair.ap.position, pair.ap.mode))
    return track


def _reached(pair):
    return [(r.t_s, r.msg.seq) for r in pair.received if r.msg.get_type() == "MISSION_ITEM_REACHED"]


def _at(track, t):
    return min(track, key=lambda s: abs(s[0] - t))[1]


def test_three_waypoints_then_rtl_item_fly_the_path_and_land_at_home():
    pair = make_pair()
    wps = [(20.0, 15.0, 3.0), (20.0, 20.0, 3.0), (15.0, 20.0, 3.0)]
    plan = [item(pair, k, n, e, alt) for k, (n, e, alt) in enumerate(wps)]
    plan.append(do_item(pair, 3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    assert upload(pair, plan).type == M.MAV_MISSION_ACCEPTED
    pair.command(ARM, 1)
    pair.set_mode(4, 4)
    assert pair.last_ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    track = _fly(pair, 45.0)
    reached = _reached(pair)
    assert [seq for _, seq in reached] == [0, 1, 2, 3]
    for (t, seq), (n, e, alt) in zip(reached, wps, strict=False):
        pn, pe, pd = _at(track, t)
        assert math.hypot(pn - n, pe - e) <= 2.0 + 0.1, (seq, pn, pe)  # NAV_ACC_RAD
        assert abs(-pd - alt) <= 0.8 + 0.05, (seq, pd)  # NAV_MC_ALT_RAD
    # took off vertically before moving sideways
    first_up = next(p for _, p, _ in track if p[2] < -0.3)
    assert math.hypot(first_up[0] - 15.0, first_up[1] - 15.0) < 0.05
    # the path stays near the legs: never beyond the square's corners
    assert max(p[0] for _, p, _ in track) < 20.8 and max(p[1] for _, p, _ in track) < 20.8
    # the RTL item hands over to Return, which lands at home and disarms
    modes = [m for _, _, m in track]
    assert FlightMode.AUTO_RTL in modes
    assert pair.ap.position == pytest.approx((15.0, 15.0, 0.0), abs=0.35)
    assert not pair.ap.armed
    assert "Returning to launch" in pair.texts()
    currents = [(m.seq, m.mission_state) for m in pair.of_type("MISSION_CURRENT")]
    assert [s for s, _ in currents][:1] == [0] and {1, 2, 3} <= {s for s, _ in currents}
    assert (3, M.MISSION_STATE_COMPLETE) in currents  # reported during the Return
    # disarmed after a finished mission: it is reset to item 0, as PX4 does
    pair.advance(pair.t + 1.1)
    cur = pair.of_type("MISSION_CURRENT")[-1]
    assert (cur.seq, cur.total, cur.mission_state) == (0, 4, M.MISSION_STATE_NOT_STARTED)


def test_hold_time_acceptance_radius_and_yaw_of_a_waypoint():
    pair = make_pair()
    plan = [item(pair, 0, 15.0, 15.0, 3.0),
            item(pair, 1, 25.0, 15.0, 3.0, radius_m=4.0),
            item(pair, 2, 25.0, 25.0, 3.0, hold_s=3.0, radius_m=0.3, yaw_deg=180.0)]
    upload(pair, plan)
    pair.command(ARM, 1)
    pair.set_mode(4, 4)
    track = _fly(pair, 30.0)
    reached = dict((seq, t) for t, seq in _reached(pair))
    assert set(reached) == {0, 1, 2}
    n1, e1, _ = _at(track, reached[1])
    assert 3.3 <= math.hypot(n1 - 25.0, e1 - 15.0) <= 4.05  # its own radius, not NAV_ACC_RAD
    arrive = next(t for t, p, _ in track if math.hypot(p[0] - 25.0, p[1] - 25.0) <= 0.3
                  and t > reached[1])
    assert reached[2] - arrive >= 3.0  # held 3 s inside the radius (after turning)
    assert abs(math.remainder(pair.ap.yaw_rad - math.pi, 2 * math.pi)) < math.radians(12.0)
    # finished: holds at the last waypoint, still in Mission
    assert pair.ap.mode is FlightMode.AUTO_MISSION and pair.ap.armed
    assert pair.ap.position[:2] == pytest.approx((25.0, 25.0), abs=0.35)


def test_do_change_speed_limits_the_following_legs():
    pair = make_pair()
    plan = [item(pair, 0, 15.0, 15.0, 2.5), do_item(pair, 1, M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.0, -1),
            item(pair, 2, 25.0, 15.0, 2.5)]
    upload(pair, plan)
    pair.command(ARM, 1)
    pair.set_mode(4, 4)
    speeds = []
    for _ in range(200):
        pair.advance(pair.t + 0.1)
        if pair.ap.flight.mission.current == 2:
            speeds.append(math.hypot(*pair.ap.velocity[:2]))
    assert speeds and max(speeds) <= 1.05
    assert max(speeds) >= 0.9


def test_takeoff_and_land_items_land_at_the_land_point_and_disarm():
    pair = make_pair()
    plan = [item(pair, 0, 15.0, 15.0, 2.0, command=M.MAV_CMD_NAV_TAKEOFF),
            item(pair, 1, 18.0, 12.0, 2.0),
            item(pair, 2, 18.0, 18.0, 0.0, command=M.MAV_CMD_NAV_LAND)]
    upload(pair, plan)
    pair.set_mode(4, 4)  # select Mission while disarmed, then arm: it starts
    pair.command(ARM, 1)
    _fly(pair, 40.0)
    assert [seq for _, seq in _reached(pair)] == [0, 1, 2]
    assert pair.ap.position == pytest.approx((18.0, 18.0, 0.0), abs=0.3)
    assert pair.ap.landed_state == LandedState.ON_GROUND and not pair.ap.armed
    assert "Disarmed by landing" in pair.texts()


def test_a_finished_mission_starts_again_from_item_0_on_the_ground():
    pair = make_pair()
    plan = [item(pair, 0, 17.0, 15.0, 2.0),
            item(pair, 1, 17.0, 15.0, 0.0, command=M.MAV_CMD_NAV_LAND)]
    upload(pair, plan)
    pair.set_mode(4, 4)
    pair.command(ARM, 1)
    _fly(pair, 25.0)
    assert not pair.ap.armed and pair.ap.flight.mission.finished
    pair.command(ARM, 1)
    pair.advance(pair.t + 0.1)
    assert pair.ap.flight.mission.current == 0 and not pair.ap.flight.mission.finished
    _fly(pair, 28.0)
    assert pair.ap.in_air


def test_reposition_flies_to_a_global_point_and_holds_there():
    pair = make_pair()
    armed_hovering(pair, until=8.0)
    lat, lon, _ = pair.ap.geo.to_global(22.0, 10.0, 0.0)
    pair.send(pair.client.command_int_encode(
        1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
        lat, lon, 488.0 + 4.0))
    assert pair.last_ack(M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    assert pair.ap.mode is FlightMode.AUTO_LOITER
    pair.advance(14.0)
    heading = math.degrees(pair.ap.yaw_rad)
    assert abs(math.remainder(heading - math.degrees(math.atan2(-5.0, 7.0)), 360)) < 5.0
    pair.advance(25.0)
    assert pair.ap.position == pytest.approx((22.0, 10.0, -4.0), abs=0.2)
    # COMMAND_LONG: param7 AMSL as well; relative frame over COMMAND_INT: above home
    pair.command(M.MAV_CMD_DO_REPOSITION, 2.0, 1, 0, 90.0, lat * 1e-7, lon * 1e-7 + 1e-5,
                 488.0 + 3.0)
    assert pair.last_ack(M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    speeds = []
    for _ in range(100):
        pair.advance(pair.t + 0.1)
        speeds.append(math.hypot(*pair.ap.velocity[:2]))
    assert max(speeds) <= 2.05  # param1 ground speed
    pair.advance(pair.t + 5.0)
    e_target = 10.0 + 1e-5 * pair.ap.geo.m_per_deg_lon
    assert pair.ap.position == pytest.approx((22.0, e_target, -3.0), abs=0.2)
    assert abs(math.remainder(math.degrees(pair.ap.yaw_rad) - 90.0, 360)) < 3.0
    pair.send(pair.client.command_int_encode(
        1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0,
        math.nan, lat, lon, 1.5))
    pair.advance(pair.t + 10.0)
    assert pair.ap.position == pytest.approx((22.0, 10.0, -1.5), abs=0.2)


def test_reposition_outside_the_room_or_in_a_local_frame_is_refused():
    pair = make_pair()
    armed_hovering(pair, until=8.0)
    lat, lon, _ = pair.ap.geo.to_global(-5.0, 10.0, 0.0)
    pair.send(pair.client.command_int_encode(
        1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
        lat, lon, 490.0))
    assert pair.last_ack(M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_DENIED
    assert any(t.startswith("Reposition command rejected: ") for t in pair.texts())
    pair.send(pair.client.command_int_encode(
        1, 1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
        0, 0, 2.0))
    assert pair.last_ack(M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_UNSUPPORTED
    pair.advance(12.0)
    assert pair.ap.position == pytest.approx((15.0, 15.0, -2.5), abs=0.2)


def test_return_climbs_to_rtl_return_alt_flies_home_and_lands():
    pair = make_pair()
    pair.send(pair.client.param_set_encode(1, 1, b"RTL_RETURN_ALT", 5.0,
                                           M.MAV_PARAM_TYPE_REAL32))
    armed_hovering(pair, until=8.0)
    lat, lon, _ = pair.ap.geo.to_global(25.0, 15.0, 0.0)
    pair.send(pair.client.command_int_encode(
        1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
        lat, lon, 488.0 + 2.5))
    pair.advance(22.0)
    assert pair.ap.position[0] == pytest.approx(25.0, abs=0.2)
    pair.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    track = _fly(pair, 60.0)
    assert min(p[2] for _, p, _ in track) == pytest.approx(-5.0, abs=0.2)
    up = next(p for _, p, _ in track if p[2] <= -4.8)
    assert up[0] > 24.5  # climbed over the point where Return started, then flew home
    assert pair.ap.position == pytest.approx((15.0, 15.0, 0.0), abs=0.35)
    assert not pair.ap.armed


def test_global_int_setpoints_steer_offboard_to_the_converted_point():
    pair = make_pair()
    armed_hovering(pair, until=8.0)
    lat, lon, _ = pair.ap.geo.to_global(18.0, 19.0, 0.0)

    def send(_t):
        pair.send(pair.client.set_position_target_global_int_encode(
            int(pair.t * 1000), 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2552, lat, lon, 3.0,
            0, 0, 0, 0, 0, 0, 0.0, 0))

    pair.advance(8.5, send, 0.05)
    pair.set_mode(6)
    assert pair.ap.mode is FlightMode.OFFBOARD
    pair.advance(25.0, send, 0.05)
    assert pair.ap.position == pytest.approx((18.0, 19.0, -3.0), abs=0.15)
    pair.send(pair.client.set_position_target_global_int_encode(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 2552, lat, lon, 3.0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert "SET_POSITION_TARGET_GLOBAL_INT coordinate frame 1 unsupported" in pair.texts()
