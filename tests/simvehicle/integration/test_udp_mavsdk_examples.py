"""The MAVSDK examples' offboard flows (native 4.x binding) in the ``open`` scenario, as a
PX4 user runs them first against ``uavnav sim --scenario open``: offboard_position_ned
(from the ground: arm, initial setpoint, start, climb and fly a square in local NED),
offboard_velocity_ned, offboard_velocity_body, set_position_global (the
SET_POSITION_TARGET_GLOBAL_INT path), all_params. The local frame starts where the
vehicle booted (as PX4's), so the examples' local positions are metres around the spawn
and nothing is hit. 4x real time: MAVSDK streams setpoints at 20 Hz wall = 5 Hz simulated,
above PX4's 2 Hz proof of life.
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
    PositionGlobalYaw,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from simvehicle.autopilot import EstimateErrorConfig  # noqa: E402
from simvehicle.sim_cli import PX4_SITL_HOME  # noqa: E402

from .streams import first_match  # noqa: E402

pytestmark = [pytest.mark.timeout(150), pytest.mark.mavsdk]

SPEED = 4.0


async def _sim_sleep(sim_s: float) -> None:
    await asyncio.sleep(sim_s / SPEED)


async def _ned(telemetry) -> tuple[float, float, float]:
    pv = await telemetry.position_velocity_ned()
    return pv.position.north_m, pv.position.east_m, pv.position.down_m


async def _settled_ned(telemetry, min_sim_s: float, timeout_sim_s: float = 40.0,
                       calm_sim_s: float = 1.0, speed_m_s: float = 0.1
                       ) -> tuple[float, float, float]:
    """The local NED position once the vehicle has come to rest: after at least
    ``min_sim_s`` simulated seconds, the first sample that ends ``calm_sim_s`` of samples
    all slower than ``speed_m_s``. The sleeps are wall-timed (sim seconds / SPEED), so on
    a loaded machine the simulation falls behind them; waiting for rest instead of reading
    at a fixed mark keeps a slow run from being read mid-overshoot."""
    await _sim_sleep(min_sim_s)
    loop = asyncio.get_running_loop()
    calm_since = None

    def still(pv) -> bool:
        nonlocal calm_since
        v = pv.velocity
        now = loop.time()
        if math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) >= speed_m_s:
            calm_since = None
            return False
        calm_since = now if calm_since is None else calm_since
        return now - calm_since >= calm_sim_s / SPEED

    pv = await first_match(telemetry.subscribe_position_velocity_ned(), still,
                           timeout_sim_s / SPEED, "the vehicle at rest")
    return pv.position.north_m, pv.position.east_m, pv.position.down_m


async def _script(port: int, log: dict) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        drone = await mavsdk.first_autopilot(timeout_s=10.0)
        assert drone is not None
        telemetry, action = TelemetryAsync(drone), ActionAsync(drone)
        offboard, param = OffboardAsync(drone), ParamAsync(drone)
        await first_match(telemetry.subscribe_health_all_ok(), bool, 15.0, "health_all_ok")
        log["boot"] = await _ned(telemetry)
        params = await param.get_all_params()
        log["params"] = {p.name for p in params.float_params} | {p.name for p in params.int_params}

        # offboard_position_ned
        await action.arm()
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        square = [(0.0, 0.0, -5.0, 0.0), (5.0, 0.0, -5.0, 90.0), (5.0, 10.0, -5.0, 180.0),
                  (0.0, 10.0, -5.0, 270.0)]
        log["square"] = []
        for n, e, d, yaw in square:
            await offboard.set_position_ned(PositionNedYaw(n, e, d, yaw))
            log["square"].append(await _settled_ned(telemetry, 10.0))

        # offboard_velocity_ned: 2 m/s north for 4 s, then east
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        start = await _ned(telemetry)
        await _sim_sleep(4.0)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await _sim_sleep(2.0)
        log["vel_ned"] = (start, await _ned(telemetry))

        # offboard_velocity_body: forward 1 m/s, heading 0 (north)
        start = await _ned(telemetry)
        await offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
        await _sim_sleep(4.0)
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await _sim_sleep(2.0)
        log["vel_body"] = (start, await _ned(telemetry))

        # set_position_global: 20 m east of home, 4 m above it
        lat0, lon0, _ = PX4_SITL_HOME
        lon = lon0 + math.degrees(20.0 / (6371000.0 * math.cos(math.radians(lat0))))
        await offboard.set_position_global(PositionGlobalYaw(
            lat0, lon, 4.0, 0.0, PositionGlobalYaw.AltitudeType.REL_HOME))
        log["global"] = await _settled_ned(telemetry, 12.0)

        await offboard.stop()
        await action.land()
        await first_match(telemetry.subscribe_in_air(), lambda v: not v, 30.0, "landed")


def test_mavsdk_offboard_examples_fly_in_the_open_scenario(sim_factory):
    sim = sim_factory(scenario="open", spawn=("safe",), speed_factor=SPEED,
                      estimate_error=EstimateErrorConfig.preset("off"))
    log: dict = {}
    asyncio.run(asyncio.wait_for(_script(sim.api_port(), log), 120.0))

    assert log["boot"] == pytest.approx((0.0, 0.0, 0.0), abs=0.01)  # PX4: origin at boot
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "RTL_RETURN_ALT", "COM_OBL_RC_ACT"} <= log["params"]
    for got, (n, e, d, _) in zip(log["square"], [(0, 0, -5, 0), (5, 0, -5, 0), (5, 10, -5, 0),
                                                 (0, 10, -5, 0)], strict=True):
        # each corner read once the vehicle is at rest (10 s at least): the offboard
        # position loop (P with a braking profile, up to MPC_XY_VEL_MAX) has settled there
        assert got == pytest.approx((n, e, d), abs=0.3)
    (s0, s1) = log["vel_ned"]
    assert 5.0 < s1[0] - s0[0] < 10.0  # about 4 s (wall-timed) at 2 m/s north, then stopped
    assert abs(s1[1] - s0[1]) < 0.3 and abs(s1[2] - s0[2]) < 0.3
    (b0, b1) = log["vel_body"]
    assert b1[0] - b0[0] > 3.0 and abs(b1[1] - b0[1]) < 0.3  # heading 0 after set_velocity_ned
    assert log["global"] == pytest.approx((0.0, 20.0, -4.0), abs=0.3)
    assert sim.call(lambda: sim.endpoint.core.crash_count) == 0
    room = sim.call(lambda: sim.endpoint.core.position)
    assert math.hypot(room[0] - 2000.0, room[1] - 2020.0) < 0.5  # landed where the global point is
