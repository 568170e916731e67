"""The MAVSDK examples' mission and goto flows (native 4.x binding, unmodified API use)
against the simulated vehicle over real UDP.

mission: three waypoints uploaded with ``Mission.upload_mission`` and
``set_return_to_launch_after_mission(True)`` (MAVSDK appends the RTL item itself, client
side), arm, ``start_mission``, progress to the end, Return lands at home. goto:
``Action.goto_location`` (MAV_CMD_DO_REPOSITION, AMSL altitude) after a takeoff. 4x real
time: no offboard stream here, and MAVSDK's wall-clock command retries (0.5 s) fall inside
the vehicle's retry window (2 F simulated s); exact telemetry so the path is asserted to
the acceptance radius.
"""

from __future__ import annotations

import asyncio
import math

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simvehicle.autopilot import EstimateErrorConfig  # noqa: E402
from simvehicle.autopilot.geo import FlatEarth  # noqa: E402
from simvehicle.sim_cli import PX4_SITL_HOME  # noqa: E402

from .streams import first_match  # noqa: E402

pytestmark = [pytest.mark.timeout(150), pytest.mark.mavsdk]

GEO = FlatEarth(*PX4_SITL_HOME)
NAN = float("nan")
WAYPOINTS = [(8.0, 3.0), (8.0, 8.0), (3.0, 8.0)]  # the vehicle boots at N 3 E 3
ALT_M = 3.0


def _item(n: float, e: float) -> MissionItem:
    lat, lon, _ = GEO.to_global_deg(n, e, 0.0)
    return MissionItem(
        latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M, speed_m_s=2.0,
        is_fly_through=True, gimbal_pitch_deg=NAN, gimbal_yaw_deg=NAN,
        camera_action=MissionItem.CameraAction.NONE, loiter_time_s=NAN,
        camera_photo_interval_s=NAN, acceptance_radius_m=1.0, yaw_deg=NAN,
        camera_photo_distance_m=NAN, vehicle_action=MissionItem.VehicleAction.NONE)


async def _track(telemetry, out: list, stop: asyncio.Event) -> None:
    async for pv in telemetry.subscribe_position_velocity_ned():
        out.append((pv.position.north_m, pv.position.east_m, pv.position.down_m))
        if stop.is_set():
            return


async def _script(port: int, log: dict) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        drone = await mavsdk.first_autopilot(timeout_s=10.0)
        assert drone is not None
        telemetry, action, mission = TelemetryAsync(drone), ActionAsync(drone), MissionAsync(drone)
        await first_match(telemetry.subscribe_health_all_ok(), bool, 15.0, "health_all_ok")

        # --- the mission example
        await mission.set_return_to_launch_after_mission(True)
        await mission.upload_mission(MissionPlan([_item(n, e) for n, e in WAYPOINTS]))
        track: list = []
        stop = asyncio.Event()
        tracker = asyncio.create_task(_track(telemetry, track, stop))
        await action.arm()
        await mission.start_mission()
        progress: list = []

        async def follow():
            async for p in mission.subscribe_mission_progress():
                progress.append((p.current, p.total, track[-1] if track else None))
                if p.current == p.total:
                    return

        await asyncio.wait_for(follow(), 40.0)
        log["finished"] = await mission.is_mission_finished()
        await first_match(telemetry.subscribe_in_air(), lambda v: not v, 40.0, "landed after RTL")
        await first_match(telemetry.subscribe_armed(), lambda v: not v, 10.0, "disarmed")
        stop.set()
        await asyncio.wait_for(tracker, 5.0)
        log["track"], log["progress"] = track, progress
        log["mode_after"] = await telemetry.flight_mode()

        # --- the goto example
        await action.arm()
        await action.takeoff()
        await first_match(telemetry.subscribe_in_air(), bool, 10.0, "in air")
        await first_match(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 15.0,
                     "Hold after takeoff")
        lat, lon, _ = GEO.to_global_deg(10.0, 12.0, 0.0)
        await action.goto_location(lat, lon, PX4_SITL_HOME[2] + 4.0, NAN)
        pv = await first_match(telemetry.subscribe_position_velocity_ned(),
                          lambda p: math.hypot(p.position.north_m - 10.0,
                                               p.position.east_m - 12.0) < 0.2, 20.0, "goto point")
        log["goto"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        log["goto_mode"] = await telemetry.flight_mode()
        await action.land()
        await first_match(telemetry.subscribe_in_air(), lambda v: not v, 20.0, "landed")


def test_mavsdk_mission_with_rtl_after_mission_and_goto(sim_factory):
    sim = sim_factory(speed_factor=4.0, estimate_error=EstimateErrorConfig.preset("off"))
    log: dict = {}
    asyncio.run(asyncio.wait_for(_script(sim.api_port(), log), 120.0))

    # MAVSDK appended the RTL item client-side; the vehicle stored it with the rest
    items = sim.call(lambda: sim.endpoint.core.flight.mission.items)
    assert items[-1].command == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
    assert sum(i.command == mavlink2.MAV_CMD_NAV_WAYPOINT for i in items) == 3
    assert log["finished"] is True
    assert log["progress"][-1][:2] == (3, 3)
    currents = [c for c, _, _ in log["progress"]]
    assert currents == sorted(currents) and {1, 2, 3} <= set(currents)
    track = log["track"]
    # the path visits each waypoint within its acceptance radius, at altitude
    for n, e in WAYPOINTS:
        closest = min(math.hypot(p[0] - n, p[1] - e) for p in track)
        assert closest <= 1.1, (n, e, closest)
    assert min(p[2] for p in track) == pytest.approx(-ALT_M, abs=0.3)
    assert max(math.hypot(p[0] - 2.0, p[1] - 2.0) for p in track) < 9.5  # no wide swings
    assert track[-1] == pytest.approx((3.0, 3.0, 0.0), abs=0.4)  # Return landed at home
    lines = sim.event_lines()
    for k in range(4):
        assert f"mission item {k} reached" in lines
    assert "mode AUTO.RTL" in lines
    assert log["goto"][2] == pytest.approx(-4.0, abs=0.3)
    assert log["goto_mode"] == FlightMode.HOLD
