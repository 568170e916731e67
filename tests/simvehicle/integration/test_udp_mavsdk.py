"""An unmodified MAVSDK (4.x native API) script flies the simulated vehicle over real UDP.

The script is what a MAVSDK user writes for PX4 SITL: connect on ``udpin://0.0.0.0:PORT``,
wait for health, arm, take off, start offboard with ``set_velocity_body``, fly a square,
stop offboard (Hold), land. The vehicle runs at 2x real time: MAVSDK's own timers (20 Hz
setpoints, 0.5 s command timeouts, 3 s heartbeat timeout) are wall-clock, and 2x keeps
every one of them well inside PX4's simulated-time rules.
"""

from __future__ import annotations

import asyncio
import math

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    OffboardError,
    OffboardResult,
    VelocityBodyYawspeed,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

from simvehicle.autopilot import EstimateErrorConfig  # noqa: E402

from .streams import first_match  # noqa: E402

pytestmark = [pytest.mark.timeout(150), pytest.mark.mavsdk]


async def _until(pred, timeout_s: float, what: str, period_s: float = 0.05):
    """Poll an async predicate until it returns a truthy value."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while True:
        value = await pred()
        if value:
            return value
        if loop.time() > end:
            raise TimeoutError(f"timed out waiting for {what}")
        await asyncio.sleep(period_s)


async def _mavsdk_script(port: int, log: dict) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        drone = await mavsdk.first_autopilot(timeout_s=10.0)
        assert drone is not None, "no autopilot discovered"
        telemetry = TelemetryAsync(drone)
        action = ActionAsync(drone)
        offboard = OffboardAsync(drone)

        await first_match(telemetry.subscribe_health_all_ok(), bool, 15.0, "health_all_ok")
        health = await telemetry.health()
        log["health"] = health
        assert health.is_armable
        assert health.is_global_position_ok and health.is_home_position_ok

        await action.set_takeoff_altitude(2.0)  # PARAM_SET MIS_TAKEOFF_ALT
        assert await action.get_takeoff_altitude() == pytest.approx(2.0)
        await action.arm()
        await action.takeoff()
        await first_match(telemetry.subscribe_in_air(), bool, 10.0, "in_air")

        async def at_altitude():
            pv = await telemetry.position_velocity_ned()
            mode = await telemetry.flight_mode()
            return pv.position.down_m < -1.7 and mode == FlightMode.HOLD

        await _until(at_altitude, 15.0, "takeoff altitude and Hold")
        log["takeoff_down_m"] = (await telemetry.position_velocity_ned()).position.down_m
        log["position"] = await telemetry.position()

        # MAVSDK refuses to start offboard before a setpoint is set (its own check).
        with pytest.raises(OffboardError) as err:
            await offboard.start()
        assert err.value.args[0] == OffboardResult.NO_SETPOINT_SET

        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        assert await telemetry.flight_mode() == FlightMode.OFFBOARD or await _until(
            lambda: _is_mode(telemetry, FlightMode.OFFBOARD), 3.0, "OFFBOARD")

        legs = []
        for _ in range(4):
            start = (await telemetry.position_velocity_ned()).position
            yaw0 = (await telemetry.attitude_euler()).yaw_deg
            await offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(1.5)  # 3 s simulated
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.5)
            end = (await telemetry.position_velocity_ned()).position
            legs.append((yaw0, end.north_m - start.north_m, end.east_m - start.east_m))

            # Turn right (positive yaw speed = clockwise) until the heading moved about
            # 90 deg, then let the yaw settle.
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))

            async def turned(yaw0=yaw0):
                yaw = (await telemetry.attitude_euler()).yaw_deg
                return math.remainder(yaw - yaw0, 360.0) >= 80.0

            await _until(turned, 10.0, "a 90 deg right turn", period_s=0.01)
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.7)
        log["legs"] = legs

        await offboard.stop()
        await _until(lambda: _is_mode(telemetry, FlightMode.HOLD), 3.0, "Hold after stop")
        log["after_stop"] = await telemetry.flight_mode()

        ds = await first_match(telemetry.subscribe_distance_sensor(),
                          lambda d: math.isfinite(d.current_distance_m), 5.0, "distance sensor")
        log["distance_sensor"] = ds
        log["attitude"] = await telemetry.attitude_euler()

        await action.land()
        await first_match(telemetry.subscribe_in_air(), lambda v: not v, 20.0, "landed")
        await first_match(telemetry.subscribe_armed(), lambda v: not v, 10.0, "auto-disarm")


async def _is_mode(telemetry, mode) -> bool:
    return await telemetry.flight_mode() == mode


def test_unmodified_mavsdk_script_flies_a_square(sim_factory):
    # The legs are checked against the heading to 10 deg (frame conventions): exact
    # telemetry, since PX4's velocity-estimate error drifts a 2 m leg by ~0.5 m.
    sim = sim_factory(speed_factor=2.0, estimate_error=EstimateErrorConfig.preset("off"))
    log: dict = {}
    asyncio.run(asyncio.wait_for(_mavsdk_script(sim.api_port(), log), 120.0))

    assert log["takeoff_down_m"] == pytest.approx(-2.0, abs=0.3)
    # Global position: PX4 SITL's home at the room corner, the start point 3 m N, 3 m E.
    pos = log["position"]
    assert pos.latitude_deg == pytest.approx(47.397742 + math.degrees(3.0 / 6371000.0), abs=2e-6)
    assert pos.longitude_deg == pytest.approx(8.545594, abs=1e-4)
    assert pos.relative_altitude_m == pytest.approx(2.0, abs=0.3)
    assert pos.absolute_altitude_m == pytest.approx(488.0 + 2.0, abs=0.3)
    # Each leg went along the heading at its start; in between the heading turned about
    # 90 deg right (clockwise), so the legs head north, east, south, west in turn.
    legs = log["legs"]
    for k, (yaw_deg, dn, de) in enumerate(legs):
        assert math.hypot(dn, de) > 1.5, (k, legs)
        course = math.degrees(math.atan2(de, dn))
        assert abs(math.remainder(course - yaw_deg, 360.0)) < 10.0, (k, legs)
        assert abs(math.remainder(course - 90.0 * k, 360.0)) < 45.0, (k, legs)
    for k in range(3):
        turn = math.remainder(legs[k + 1][0] - legs[k][0], 360.0)
        assert 75.0 < turn < 120.0, (k, legs)
    assert log["after_stop"] == FlightMode.HOLD
    ds = log["distance_sensor"]
    assert ds.minimum_distance_m == pytest.approx(0.1)
    assert ds.maximum_distance_m == pytest.approx(10.0)
    assert 0.1 <= ds.current_distance_m <= 10.011  # 10.01 m = max + 1 cm: nothing in range
    lines = sim.event_lines()
    assert "mode OFFBOARD" in lines and "mode AUTO.LOITER" in lines and "landed" in lines
