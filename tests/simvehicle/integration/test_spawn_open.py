"""Where the vehicle boots (``uavnav sim --spawn``, the safe default) and the ``open``
scenario for PX4 clients (local origin at the spawn, as PX4 reports it), over real UDP
with a pymavlink client."""

from __future__ import annotations

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import EstimateErrorConfig
from simvehicle.autopilot.geo import FlatEarth
from simvehicle.sim_cli import PX4_SITL_HOME, SimSettings, build_core, load_room
from simvehicle.world import load_scenario, safest_point

from .conftest import make_settings
from .mavclient import PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, Client

pytestmark = pytest.mark.timeout(60)

M = mavlink2
EXACT = EstimateErrorConfig.preset("off")
MASK_POSITION_YAW = 2552  # MAVSDK set_position_ned


@pytest.fixture
def clients():
    made: list[Client] = []

    def make(port: int) -> Client:
        c = Client(port)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def test_safe_spawn_is_the_point_with_most_clearance_not_a_corner():
    assert safest_point(load_scenario("empty-room")) == (15.0, 15.0)
    room = load_scenario("paper-room")
    n, e = safest_point(room)
    clearance = float(room.geometry.clearance([[n, e]])[0])
    first = float(room.geometry.clearance(room.points_ne_m[:1])[0])
    assert clearance > 4.0 and clearance > first  # the first candidate point: 3 m
    assert safest_point(load_scenario("open")) == (2000.0, 2000.0)


def test_spawn_settings_per_instance_and_the_default():
    settings = make_settings(3, spawn=((5.0, 6.0, math.radians(90.0)), "safe"))
    room = load_room("empty-room")
    cores = [build_core(settings, room, i) for i in range(3)]
    assert cores[0].position == pytest.approx((5.0, 6.0, 0.0))
    assert cores[0].yaw_rad == pytest.approx(math.pi / 2)
    assert cores[1].position == pytest.approx((15.0, 15.0, 0.0))
    assert cores[2].position == pytest.approx((15.0, 15.0, 0.0))  # the last entry repeats
    assert SimSettings().spawn == ("safe",)  # the default of `uavnav sim`
    default = dataclasses.replace(make_settings(1), spawn=SimSettings().spawn)
    assert build_core(default, room, 0).position[:2] == (15.0, 15.0)
    assert build_core(make_settings(1, spawn=("first",)), room, 0).position[:2] == (3.0, 3.0)


def test_spawn_over_udp_reports_the_room_frame_in_the_curriculum_rooms(sim_factory, clients):
    sim = sim_factory(spawn=((12.0, 20.0, math.radians(-90.0)),), estimate_error=EXACT)
    c = clients(sim.api_port())
    c.connect()
    p = c.local_position()
    assert (p.x, p.y, p.z) == pytest.approx((12.0, 20.0, 0.0), abs=1e-3)  # room corner origin
    assert math.degrees(c.attitude().yaw) == pytest.approx(-90.0, abs=0.1)
    origin = c.wait("GPS_GLOBAL_ORIGIN")
    assert (origin.latitude, origin.longitude) == (
        round(PX4_SITL_HOME[0] * 1e7), round(PX4_SITL_HOME[1] * 1e7))


def test_open_scenario_boots_at_its_centre_with_px4s_local_origin(sim_factory, clients):
    sim = sim_factory(scenario="open", spawn=("safe",), speed_factor=5.0, estimate_error=EXACT)
    c = clients(sim.api_port())
    c.connect()
    p = c.local_position()
    assert (p.x, p.y, p.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    home = c.wait("HOME_POSITION")
    assert (home.x, home.y) == pytest.approx((0.0, 0.0), abs=1e-3)
    g = c.wait("GLOBAL_POSITION_INT")
    assert (g.lat, g.lon) == (round(PX4_SITL_HOME[0] * 1e7), round(PX4_SITL_HOME[1] * 1e7))
    assert sim.call(lambda: sim.endpoint.core.position) == pytest.approx((2000.0, 2000.0, 0.0))

    # offboard_position_ned's flow: from the ground, a position setpoint, Offboard, climb
    assert c.arm().result == M.MAV_RESULT_ACCEPTED
    c.setpoint = (M.MAV_FRAME_LOCAL_NED, MASK_POSITION_YAW,
                  (0.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    c.pump(0.2)
    assert c.set_mode(PX4_MAIN_OFFBOARD).result == M.MAV_RESULT_ACCEPTED
    c.setpoint = (M.MAV_FRAME_LOCAL_NED, MASK_POSITION_YAW,
                  (5.0, 10.0, -5.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    # arrived and holding there (a report taken while flying through the target's 0.1 m
    # would be followed by the vehicle still moving: a clean-clone run saw it 2.2 m on)
    c.pump(6.0, until=lambda: (q := c.latest_from_autopilot("LOCAL_POSITION_NED")) is not None
           and math.hypot(q.x - 5.0, q.y - 10.0) < 0.1 and abs(q.z + 5.0) < 0.1
           and math.hypot(q.vx, q.vy, q.vz) < 0.1)
    p = c.local_position()
    assert (p.x, p.y, p.z) == pytest.approx((5.0, 10.0, -5.0), abs=0.15)
    assert sim.call(lambda: sim.endpoint.core.position) == pytest.approx(
        (2005.0, 2010.0, -5.0), abs=0.15)
    assert sim.call(lambda: sim.endpoint.core.crash_count) == 0

    # goto 30 m north of home (a global point): local (30, 0)
    c.stop_setpoints()
    lat, lon, _ = FlatEarth(*PX4_SITL_HOME).to_global(30.0, 0.0, 0.0)
    c.mav.command_int_send(c.target_system, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION,
                           0, 0, -1.0, 1.0, 0.0, math.nan, lat, lon, PX4_SITL_HOME[2] + 5.0)
    ack = c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    c.pump(8.0, until=lambda: (q := c.latest_from_autopilot("LOCAL_POSITION_NED")) is not None
           and math.hypot(q.x - 30.0, q.y) < 0.15)
    p = c.local_position()
    assert (p.x, p.y) == pytest.approx((30.0, 0.0), abs=0.2)
    assert c.mode() == (PX4_MAIN_AUTO, 3)
