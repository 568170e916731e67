"""Run ``uavnav sim`` (``python -m simvehicle.sim_cli``) as a background process on free ports.

The in-the-loop environment, ``uavnav eval --mode mavlink`` and tests start one simulated
vehicle like this::

    with SimProcess(SimProcessConfig(scenario="paper-room", speed_factor=10)) as sim:
        link = open_link(sim.url)        # udpin://127.0.0.1:<api port>

The simulator sends its API-link telemetry to ``api_port`` on 127.0.0.1 (where the client
binds, as PX4 SITL's 14540) and listens on ``local_port``; both are free ports drawn at
start. ``start`` returns once the first datagram (a heartbeat) arrived on ``api_port``, or
raises :class:`SimProcessError` with the tail of the simulator's output. The process and
its log file belong to the ``SimProcess``: ``stop`` (or leaving the ``with``) ends both.
"""

from __future__ import annotations

import contextlib
import math
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO


class SimProcessError(RuntimeError):
    """The background simulator could not be started or stopped; the message says why."""


@dataclass(frozen=True)
class SimProcessConfig:
    """What the background simulator flies.

    scenario: built-in name, TOML path, ``procedural:SEED`` or ``procedural-building:SEED``
    (``uavnav sim --scenario``).
    speed_factor: simulated seconds per wall second. seed: the simulator's random seed.
    lidar_beams: lidar beams over 360 deg; lidar_rays_per_beam: rays per beam (the beam
    reports the nearest). sim_control: accept MAV_CMD_USER_1..5 (episode
    resets). extra_args: more ``uavnav sim`` options, passed as they are.
    """

    scenario: str = "paper-room"
    speed_factor: float = 10.0
    seed: int = 0
    lidar_beams: int = 36
    lidar_rays_per_beam: int = 3
    sim_control: bool = True
    extra_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (isinstance(self.speed_factor, int | float) and math.isfinite(self.speed_factor)
                and self.speed_factor > 0):
            raise ValueError(f"SimProcessConfig.speed_factor must be a number > 0, got "
                             f"{self.speed_factor!r}")
        if isinstance(self.lidar_beams, bool) or not isinstance(self.lidar_beams, int) \
                or self.lidar_beams < 1:
            raise ValueError(f"SimProcessConfig.lidar_beams must be an int >= 1, got "
                             f"{self.lidar_beams!r}")

    def command(self, api_port: int, local_port: int) -> list[str]:
        """The simulator's command line for these ports."""
        cmd = [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", "first", "--scenario", self.scenario,
               "--speed-factor", repr(float(self.speed_factor)), "--seed", str(int(self.seed)),
               "--lidar-beams", str(self.lidar_beams),
               "--lidar-rays-per-beam", str(int(self.lidar_rays_per_beam)), "--no-gcs",
               "--port-api-remote", str(api_port), "--port-api-local", str(local_port),
               "--exit-with-parent"]
        if self.sim_control:
            cmd.append("--sim-control")
        return cmd + list(self.extra_args)


def stream_rate_args(rates_hz: tuple[tuple[str, float], ...] | None) -> tuple[str, ...]:
    """``uavnav sim`` options that start the API link's streams at these (message name, Hz)
    rates, so that a simulator is never flooding its client before the client trims it."""
    return tuple(f"--stream-rate={name}={hz:g}" for name, hz in rates_hz or ())


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports on 127.0.0.1 that were free a moment ago."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class SimProcess:
    """One background simulator; see the module docstring. Not thread-safe."""

    def __init__(self, config: SimProcessConfig | None = None, *,
                 log_path: str | Path | None = None) -> None:
        self.config = config if config is not None else SimProcessConfig()
        self.api_port, self.local_port = free_udp_ports(2)
        self._log_path = Path(log_path) if log_path is not None else None
        self._tmpdir: tempfile.TemporaryDirectory | None = None
        self._log: IO[str] | None = None
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        """Where a client binds to receive the simulator's API link."""
        return f"udpin://127.0.0.1:{self.api_port}"

    @property
    def log_path(self) -> Path | None:
        """The simulator's stdout/stderr (its event lines)."""
        return self._log_path

    def start(self, timeout_s: float = 20.0) -> SimProcess:
        """Start the process and wait (wall ``timeout_s``) until it sends to ``api_port``."""
        if self.proc is not None:
            raise SimProcessError("this SimProcess was already started; make a new one")
        if self._log_path is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="uavnav-sim-")
            self._log_path = Path(self._tmpdir.name) / "sim.log"
        self._log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = self._log_path.open("w")
        listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            listener.bind(("127.0.0.1", self.api_port))
        except OSError as exc:
            listener.close()
            raise SimProcessError(f"UDP port {self.api_port} was taken meanwhile ({exc}); "
                                  "try again") from None
        try:
            self.proc = subprocess.Popen(self.config.command(self.api_port, self.local_port),
                                         stdout=self._log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)
            deadline = time.monotonic() + timeout_s
            listener.settimeout(0.1)
            while True:
                if self.proc.poll() is not None:
                    raise SimProcessError(
                        f"the simulator exited with status {self.proc.returncode} before it "
                        f"sent anything:\n{self.output_tail()}")
                try:
                    listener.recvfrom(4096)
                    return self
                except TimeoutError:
                    pass
                if time.monotonic() > deadline:
                    raise SimProcessError(
                        f"the simulator sent nothing to UDP port {self.api_port} within "
                        f"{timeout_s} s:\n{self.output_tail()}")
        except BaseException:
            self.stop()
            raise
        finally:
            listener.close()

    def output_tail(self, lines: int = 20) -> str:
        """The last lines the simulator printed (for error messages)."""
        if self._log is not None:
            self._log.flush()
        if self._log_path is None or not self._log_path.exists():
            return "(no output)"
        text = self._log_path.read_text(errors="replace").splitlines()
        return "\n".join(text[-lines:]) or "(no output)"

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> None:
        """Terminate the process (kill after ``timeout_s``) and close its log. Idempotent."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        if self._log is not None:
            self._log.close()
            self._log = None
        if self._tmpdir is not None:
            with contextlib.suppress(OSError):
                self._tmpdir.cleanup()
            self._tmpdir = None

    def __enter__(self) -> SimProcess:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()
