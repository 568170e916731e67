"""The MAVSDK backend (mavsdk 4.x native binding) against the simulated vehicle over UDP."""

from __future__ import annotations

import asyncio
import json
import math

import pytest

from autonomy.link import BACKENDS, CommandError, ParamError, open_link
from autonomy.link.base import PX4_MODE_HOLD
from autonomy.link.mavsdk_link import MavsdkLink, check_mavsdk_url, decode_direct_message
from autonomy.observation import ObservationSpec
from autonomy.policy import Policy
from autonomy.runtime import FLIGHT_LOG, PolicyRuntime, RuntimeConfig
from autonomy.safety import SafetyConfig, SafetyShield

pytestmark = [pytest.mark.timeout(60), pytest.mark.mavsdk]


def _udpin(sim) -> str:
    return f"udpin://127.0.0.1:{sim.api_port}"


def test_backend_is_registered():
    assert "mavsdk" in BACKENDS
    assert isinstance(open_link("udpin://0.0.0.0:14540", backend="mavsdk"), MavsdkLink)


@pytest.mark.parametrize("url, word", [
    ("udpin://:14540", "0.0.0.0:14540"),
    ("http://x:1", "not supported"),
    ("udpin://0.0.0.0:0", "fixed port"),
    ("14540", "SCHEME://ADDRESS"),
])
def test_bad_urls_are_refused(url, word):
    with pytest.raises(ValueError, match=word):
        check_mavsdk_url(url)


def test_signing_and_unknown_messages_are_refused():
    with pytest.raises(ValueError, match="signing"):
        MavsdkLink("udpin://0.0.0.0:14540", signing_key=bytes(32))
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        MavsdkLink("udpin://0.0.0.0:14540", messages=("ATTITUDE", "NOT_A_MESSAGE"))


def test_direct_json_becomes_a_pymavlink_message():
    fields = {"message_id": 330, "message_name": "OBSTACLE_DISTANCE", "angle_offset": 0.0,
              "distances": [300] * 36 + [65535] * 36, "frame": 12, "increment": 0,
              "increment_f": 5.0, "max_distance": 1000, "min_distance": 10, "sensor_type": 0,
              "time_usec": 1234}
    msg = decode_direct_message("OBSTACLE_DISTANCE", 1, 1, json.dumps(fields))
    assert msg.get_type() == "OBSTACLE_DISTANCE" and msg.get_srcSystem() == 1
    assert msg.increment_f == 5.0 and list(msg.distances[:2]) == [300, 300]
    att = decode_direct_message("ATTITUDE", 1, 1, json.dumps(
        {"message_id": 30, "message_name": "ATTITUDE", "time_boot_ms": 10, "roll": None,
         "pitch": 0.0, "yaw": 1.5, "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": -0.1}))
    assert math.isnan(att.roll) and att.yaw == 1.5 and att.time_boot_ms == 10
    with pytest.raises(ValueError, match="common dialect"):
        decode_direct_message("ATTITUDE", 1, 1, json.dumps({"message_id": 999999}))


def test_connect_times_out_without_vehicle():
    from autonomy.link import ConnectionTimeoutError
    from tests.autonomy.runtime.conftest import _free_port_pair

    port, _ = _free_port_pair()

    async def main():
        link = MavsdkLink(f"udpin://127.0.0.1:{port}")
        try:
            await link.connect(0.5)
        finally:
            await link.close()

    with pytest.raises(ConnectionTimeoutError, match="no autopilot heartbeat"):
        asyncio.run(main())


def test_mavsdk_flies_to_goal_and_maps_errors(sim_vehicle, steer_bundle, tmp_path):
    goal = (10.0, 5.0)
    log_dir = tmp_path / "log"

    async def main():
        link = MavsdkLink(_udpin(sim_vehicle))
        await link.connect(15.0)
        try:
            alt = await link.set_param("MIS_TAKEOFF_ALT", 2.0)
            with pytest.raises(ParamError, match="NO_SUCH_PARAM_X"):
                await link.get_param("NO_SUCH_PARAM_X")
            with pytest.raises(CommandError) as unsupported:
                await link.command_long(31999, what="unknown command")
            runtime = PolicyRuntime(
                link, Policy.load(steer_bundle), [goal], log_dir=log_dir,
                shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                config=RuntimeConfig(goal_radius_m=0.5, max_flight_s=60.0))
            result = await runtime.run(takeoff=True)
            for _ in range(60):  # a heartbeat shows the final mode
                if link.flight_mode == PX4_MODE_HOLD:
                    break
                await asyncio.sleep(0.05)
            return alt, unsupported.value, result, link.flight_mode, link.armed
        finally:
            await link.close()

    alt, unsupported, result, mode, armed = asyncio.run(main())
    assert alt == pytest.approx(2.0)
    assert unsupported.result == 3 and "UNSUPPORTED" in str(unsupported)
    assert result.status == "goals_reached", result
    n, e = result.final_ne_m
    assert math.hypot(n - goal[0], e - goal[1]) < 1.0
    assert mode == PX4_MODE_HOLD and armed
    assert result.setpoints_sent > 20  # MAVSDK's 20 Hz stream over the flight
    records = [json.loads(line) for line in (log_dir / FLIGHT_LOG).read_text().splitlines()]
    events = [r["event"] for r in records if "event" in r]
    assert {"armed", "offboard started", "goal 0 reached", "hold"} <= set(events)
    flown = [r for r in records if "event" not in r and r["action"] is not None]
    assert flown and all(len(r["observation"]) == ObservationSpec().size() for r in flown)
    assert any(r["setpoint"][0] == 1.0 for r in flown)
