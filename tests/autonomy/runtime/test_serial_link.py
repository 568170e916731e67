"""The serial link (``serial://DEVICE:BAUD``, what a companion computer wired to a Pixhawk's
TELEM2 uses) over a real pseudo-terminal: the simulated vehicle's UDP stream is relayed
byte for byte onto one end of a pty pair, and the runtime flies through the other end."""

from __future__ import annotations

import asyncio
import os
import select
import socket
import subprocess
import sys
import threading
import tty

import pytest

from autonomy.link.pymavlink_link import PymavlinkLink
from autonomy.policy import Policy
from autonomy.runtime import PolicyRuntime, RuntimeConfig
from autonomy.safety import SafetyConfig, SafetyShield
from tests.autonomy.runtime.conftest import REPO, _free_port_pair, write_steer_bundle

pytest.importorskip("serial", reason="pyserial is part of the test and companion extras")
pytestmark = pytest.mark.timeout(90)


class PtyUdpRelay:
    """Forwards datagrams from the vehicle onto a pty master and the master's bytes back to
    the vehicle; the pty slave is the 'serial port' the link opens."""

    def __init__(self, listen_port: int, vehicle_port: int) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.device = os.ttyname(self.slave)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", listen_port))
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.bytes_to_link = self.bytes_to_vehicle = 0
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            ready, _, _ = select.select([self.sock, self.master], [], [], 0.05)
            if self.sock in ready:
                data, _ = self.sock.recvfrom(65536)
                os.write(self.master, data)
                self.bytes_to_link += len(data)
            if self.master in ready:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    return
                self.sock.sendto(data, self.vehicle)
                self.bytes_to_vehicle += len(data)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)


def test_runtime_flies_over_a_serial_port(tmp_path):
    remote, local = _free_port_pair()
    sim = subprocess.Popen(
        [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", "first", "--scenario", "empty-room",
         "--speed-factor", "5", "--no-gcs", "--port-api-remote", str(remote),
         "--port-api-local", str(local)],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    relay = PtyUdpRelay(remote, local)
    bundle = write_steer_bundle(tmp_path / "bundle")

    async def main():
        link = PymavlinkLink(f"serial://{relay.device}:921600")
        await link.connect(15.0)
        try:
            alt = await link.get_param("MIS_TAKEOFF_ALT")
            runtime = PolicyRuntime(link, Policy.load(bundle), [(8.0, 4.0)],
                                    shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                                    config=RuntimeConfig(max_flight_s=60.0))
            return alt, await runtime.run(takeoff=True)
        finally:
            await link.close()

    try:
        alt, result = asyncio.run(main())
    finally:
        relay.close()
        sim.terminate()
        sim.wait(timeout=10)
    assert alt == pytest.approx(2.5)
    assert result.status == "goals_reached", result
    assert relay.bytes_to_vehicle > 1000 and relay.bytes_to_link > 10000
