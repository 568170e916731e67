"""``uavnav sim`` as a process: state-change log lines, clean exit on signals, clear errors."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from .conftest import free_udp_base
from .mavclient import Client

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[3]


class SimProcess:
    def __init__(self, *args: str) -> None:
        self.api_local = free_udp_base(1)
        self.api_remote = free_udp_base(1)
        cmd = [sys.executable, "-m", "simvehicle.sim_cli", "--scenario", "empty-room",
               "--no-gcs", "--bind-host", "127.0.0.1",
               "--port-api-local", str(self.api_local),
               "--port-api-remote", str(self.api_remote), *args]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, text: str, timeout_s: float = 10.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in list(self.lines):
                if text in line:
                    return line
            time.sleep(0.02)
        raise TimeoutError(f"no log line with {text!r}; got {self.lines}")

    def stop(self, sig: int) -> tuple[int, str]:
        self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        self._reader.join(5)
        return rc, self.proc.stderr.read() if self.proc.stderr else ""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_logs_state_changes_and_exits_cleanly_on_signals(sig):
    sim = SimProcess("--speed-factor", "2")
    c = Client(sim.api_remote)
    try:
        c.connect(timeout_s=20.0)
        assert c.arm().result == 0
        line = sim.wait_line("armed")
        assert line.startswith("[inst 0 t=") and "s] armed" in line
    finally:
        c.close()
    rc, err = sim.stop(sig)
    assert rc == 0, err
    assert "instance 0 stopped" in err
    assert "Traceback" not in err
    # The port is free again: the socket was closed.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", sim.api_local))


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simvehicle.sim_cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize(("args", "message"), [
    (["--signing-key", "zz"], "64 hex digits"),
    (["--scenario", "no-such-room"], "no-such-room"),
    (["--instances", "0"], "instances"),
    (["--speed-factor", "-3"], "number > 0"),
    (["--home", "47.1,8.5"], "LAT,LON,ALT"),
    (["--bridge", "tcp://x:1"], "udpin://"),
    (["--spawn", "3"], "--spawn N,E[,YAW_DEG]"),
    (["--spawn", "0.1,0.1"], "closer than the vehicle radius"),
    (["--spawn", "45,5"], "outside the room"),
])
def test_bad_arguments_exit_2_with_a_clear_message(args, message):
    r = _run("--duration", "1", *args)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr


def test_a_taken_port_is_reported():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = _run("--duration", "1", "--bind-host", "127.0.0.1", "--no-gcs",
                 "--port-api-local", str(port))
    assert r.returncode == 2
    assert f"cannot bind the api link to UDP 127.0.0.1:{port}" in r.stderr
