"""A link with more than the autopilot on it, over real UDP, for both backends: other
components of the vehicle's system speaking from their own addresses (a bridge-like onboard
computer, a camera that acks commands), a ground station, a second route, and the runtime
flying to its goals through all of it (``uavnav sim --component ... --duplicate-route``)."""

from __future__ import annotations

import asyncio
import json
import socket
from importlib.util import find_spec
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autonomy.link import open_link
from autonomy.link.base import PX4_MODE_HOLD, PX4_MODE_OFFBOARD
from autonomy.policy import Policy
from autonomy.runtime import FLIGHT_LOG, PolicyRuntime, RuntimeConfig
from autonomy.safety import SafetyConfig, SafetyShield
from tests.autonomy.runtime.conftest import running_sim

pytestmark = pytest.mark.timeout(90)
BACKENDS = ("pymavlink", "mavsdk")
ALL_COMPONENTS = ("--component", "camera", "--component", "gimbal", "--component", "companion",
                  "--component", "gcs", "--duplicate-route")


def _records(log_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (log_dir / FLIGHT_LOG).read_text().splitlines()]


class _Intruder(asyncio.DatagramProtocol):
    """Another component of system 1 on its own UDP socket, speaking to the runtime's port:
    the heartbeat an obstacle-avoidance computer sends (component 196, ONBOARD_CONTROLLER,
    autopilot INVALID, custom_mode 0: what the bridge sends), and as component 100 a
    COMMAND_ACK DENIED for every command it receives. Counts the commands that reach it."""

    def __init__(self, runtime_port: int) -> None:
        self.runtime = ("127.0.0.1", runtime_port)
        self.codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=196)
        self.camera = mavlink2.MAVLink(None, srcSystem=1, srcComponent=100)
        self.parser = mavlink2.MAVLink(None)
        self.commands: list[int] = []
        self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                self.commands.append(int(msg.command))
                self.send(self.camera, self.camera.command_ack_encode(
                    msg.command, mavlink2.MAV_RESULT_DENIED, 0, 0, msg.get_srcSystem(),
                    msg.get_srcComponent()))

    def send(self, codec, msg) -> None:
        self.transport.sendto(msg.pack(codec), self.runtime)
        codec.seq = (codec.seq + 1) % 256

    async def chatter(self) -> None:
        while True:
            self.send(self.codec, self.codec.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink2.MAV_STATE_ACTIVE))
            # and a camera's ack of the commands the runtime uses, unasked
            for cmd in (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_CMD_DO_SET_MODE,
                        mavlink2.MAV_CMD_NAV_TAKEOFF):
                self.send(self.camera, self.camera.command_ack_encode(
                    cmd, mavlink2.MAV_RESULT_DENIED, 0, 0, 0, 0))
            await asyncio.sleep(0.05)


@pytest.mark.parametrize("backend", BACKENDS)
def test_mode_and_acks_come_from_the_autopilot_and_commands_go_to_it(backend):
    """A second endpoint speaks as system 1 (a component-196 heartbeat with mode 0 twenty
    times a second, DENIED acks as component 100): the link still reads the autopilot's mode
    and acks, arms, takes off and enters offboard, and not one command goes to the second
    endpoint. On the code before, the pymavlink link read mode 0 from component 196, and
    MAVSDK's own UDP connection sent every command to the second endpoint too."""

    async def main(port: int):
        loop = asyncio.get_running_loop()
        intruder = _Intruder(port)
        await loop.create_datagram_endpoint(lambda: intruder, local_addr=("127.0.0.1", 0),
                                            family=socket.AF_INET)
        link = open_link(f"udpin://127.0.0.1:{port}", backend)
        chatter = None
        try:
            await link.connect(15.0)
            chatter = asyncio.create_task(intruder.chatter())
            await asyncio.sleep(0.5)
            await link.arm()
            await link.takeoff()
            for _ in range(200):
                lp = link.latest("LOCAL_POSITION_NED")
                if lp is not None and -lp.z > 2.0:
                    break
                await asyncio.sleep(0.05)
            await link.start_offboard()
            for _ in range(100):  # the autopilot's next heartbeat shows the mode change
                if link.flight_mode == PX4_MODE_OFFBOARD:
                    break
                await asyncio.sleep(0.05)
            modes = []
            for _ in range(40):  # two autopilot heartbeats, forty of component 196
                await asyncio.sleep(0.05)
                modes.append(link.flight_mode)
            armed = link.armed
            await link.stop_offboard()
            for _ in range(100):
                if link.flight_mode == PX4_MODE_HOLD:
                    break
                await asyncio.sleep(0.05)
            summary = link.topology.summary()
            return modes, armed, summary, list(intruder.commands), link.flight_mode
        finally:
            if chatter is not None:
                chatter.cancel()
            await link.close()
            intruder.transport.close()

    with running_sim() as sim:
        modes, armed, summary, intruded, final = asyncio.run(main(sim.api_port))
    assert armed
    assert set(modes) == {PX4_MODE_OFFBOARD}, modes  # never (0, 0) from component 196
    assert final == PX4_MODE_HOLD
    assert intruded == [], f"commands sent to the second endpoint: {intruded}"
    comps = {(c["system_id"], c["component_id"]): c for c in summary["components"]}
    assert summary["autopilot_component"] == 1
    assert (1, 196) in comps and (1, 100) in comps
    assert summary["dropped"]["component"] > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_flies_to_its_goals_with_a_camera_gimbal_companion_gcs_and_a_second_route(
        backend, steer_bundle, tmp_path):
    """``uavnav sim --component camera --component gimbal --component companion --component
    gcs --duplicate-route``: the runtime reaches both goals; the flight log names the ground
    station; every frame of the second route is dropped as a copy; the companion's depth
    camera is a second range source merged into the scan."""
    log_dir = tmp_path / "log"
    goals = [(10.0, 5.0), (5.0, 8.0)]

    async def main(port: int):
        link = open_link(f"udpin://127.0.0.1:{port}", backend)
        await link.connect(15.0)
        try:
            runtime = PolicyRuntime(
                link, Policy.load(steer_bundle), goals, log_dir=log_dir,
                shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                config=RuntimeConfig(goal_radius_m=0.5, max_flight_s=80.0))
            result = await runtime.run(takeoff=True)
            return result, link.topology.summary(), link.ranges.sources
        finally:
            await link.close()

    with running_sim(extra_args=ALL_COMPONENTS) as sim:
        result, summary, sources = asyncio.run(main(sim.api_port))
    assert result.status == "goals_reached", result
    assert result.goals_reached == 2
    comps = {(c["system_id"], c["component_id"]) for c in summary["components"]}
    assert {(1, 1), (1, 100), (1, 154), (1, 196), (255, 190)} <= comps, comps
    assert summary["dropped"]["duplicate"] > 100  # the second route: every frame twice
    assert (1, 196) in sources and (1, 1) in sources
    events = [r["event"] for r in _records(log_dir) if "event" in r]
    assert any(e.startswith("ground station on the link: system 255") for e in events), events


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_gcs_mode_switch_still_ends_the_flight_with_offboard_lost(
        backend, steer_bundle, tmp_path):
    """With the same crowd on the link, a ground station on the GCS link switches the
    vehicle to Hold mid-flight: the flight ends with offboard_lost, as without the crowd."""
    log_dir = tmp_path / "log"

    async def main(sim):
        loop = asyncio.get_running_loop()
        gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", sim.gcs_port))
        sock.setblocking(False)
        link = open_link(f"udpin://127.0.0.1:{sim.api_port}", backend)
        await link.connect(15.0)
        try:
            data, vehicle = await loop.sock_recvfrom(sock, 2048)  # the vehicle's GCS link
            runtime = PolicyRuntime(link, Policy.load(steer_bundle), [(25.0, 3.0)],
                                    log_dir=log_dir, config=RuntimeConfig(max_flight_s=120.0))
            task = asyncio.create_task(runtime.run(takeoff=True, land_at_end=True))
            while runtime.decisions < 6:
                assert not task.done(), task
                await asyncio.sleep(0.02)
            cmd = gcs.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0,
                                          mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          *PX4_MODE_HOLD, 0, 0, 0, 0)
            await loop.sock_sendto(sock, cmd.pack(gcs), vehicle)
            return await asyncio.wait_for(task, 30.0)
        finally:
            await link.close()
            sock.close()

    with running_sim(extra_args=ALL_COMPONENTS, gcs=True) as sim:
        result = asyncio.run(main(sim))
    assert result.status == "offboard_lost", result
    ends = [r for r in _records(log_dir) if "left offboard" in r.get("event", "")]
    assert len(ends) == 1 and "Hold" in ends[0]["event"]


@pytest.mark.skipif(find_spec("MAVProxy") is None,
                    reason="MAVProxy (test extra) is not installed")
def test_mavproxy_beside_a_flight_loads_the_parameters_and_its_mode_switch_ends_it(
        steer_bundle, tmp_path):
    """MAVProxy on the GCS link while the runtime flies (pymavlink link) with the crowd of
    components on the API link: MAVProxy loads all parameters, shows Offboard, and its
    Hold ends the flight with offboard_lost."""
    from tests.simvehicle.integration.test_udp_gcs import MavProxy

    log_dir = tmp_path / "log"

    async def main(sim, mp):
        link = open_link(f"udpin://127.0.0.1:{sim.api_port}", "pymavlink")
        await link.connect(15.0)
        try:
            runtime = PolicyRuntime(link, Policy.load(steer_bundle), [(25.0, 3.0)],
                                    log_dir=log_dir, config=RuntimeConfig(max_flight_s=120.0))
            task = asyncio.create_task(runtime.run(takeoff=True, land_at_end=True))
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, mp.wait_for, "Mode OFFBOARD", 40.0)
            while runtime.decisions < 4:
                assert not task.done(), task
                await asyncio.sleep(0.02)
            mp.send("long DO_SET_MODE 1 4 3")  # Hold, as MAVProxy's operator would
            return await asyncio.wait_for(task, 30.0)
        finally:
            await link.close()

    with running_sim(extra_args=ALL_COMPONENTS, gcs=True) as sim:
        mp = MavProxy(sim.gcs_port)
        try:
            mp.wait_for("Received 907 parameters", 30.0)
            result = asyncio.run(main(sim, mp))
            mp.wait_for("Mode LOITER", 10.0)
        finally:
            mp.close()
    assert result.status == "offboard_lost", result
    assert not any("Traceback" in line for line in mp.lines), "\n".join(mp.lines)
    ends = [r for r in _records(log_dir) if "left offboard" in r.get("event", "")]
    assert len(ends) == 1 and "Hold" in ends[0]["event"]
