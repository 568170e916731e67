"""Fixtures: hand-written steering bundles and the simulated vehicle in a subprocess.

``steer_bundle`` writes a real policy bundle (spec.json + weights.npz via ``save_bundle``)
whose two-layer relu MLP turns towards the goal (in place when the goal is more than
about 18 deg off the nose) and otherwise flies forward at 1 m/s. It is deterministic, so
flight tests do not depend on how well a few training iterations went.

``sim_vehicle`` starts ``python -m simvehicle.sim_cli`` (empty-room, speed factor 5) on free
UDP ports and yields a handle with the port the runtime binds and the ``Popen``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from autonomy.actions import PAPER_ACTIONS
from autonomy.observation import ObservationSpec
from autonomy.policy import save_bundle

REPO = Path(__file__).resolve().parents[3]


def write_steer_bundle(path: Path, *, observation: ObservationSpec | None = None,
                       decision_period_s: float = 0.5) -> Path:
    obs = observation or ObservationSpec()
    table = PAPER_ACTIONS.table
    speed, rate = table[:, 0], table[:, 1]
    # hidden relu units: u0 = max(h, 0), u1 = max(-h, 0) with h = heading / pi (+ = goal right)
    w1 = np.zeros((2, obs.size()), dtype=np.float32)
    w1[0, 0], w1[1, 0] = 1.0, -1.0
    b1 = np.zeros(2, dtype=np.float32)
    # logits: turn towards the goal (h = u0 - u1), fly forward unless |h| = u0 + u1 is large
    w2 = np.stack([100.0 * rate - 0.4 * speed, -100.0 * rate - 0.4 * speed], axis=1)
    b2 = 0.04 * speed + 0.01 * ((speed == 1.0) & (rate == 0.0))
    spec = {
        "observation": obs.to_json(), "actions": PAPER_ACTIONS.to_json(),
        "decision_period_s": decision_period_s, "network": {"activation": "relu"},
        "notes": "hand-written steering policy for runtime tests",
    }
    return save_bundle(path, spec, [(w1, b1), (w2.astype(np.float32), b2.astype(np.float32))])


@pytest.fixture()
def steer_bundle(tmp_path: Path) -> Path:
    return write_steer_bundle(tmp_path / "bundle")


def _free_port_pair() -> tuple[int, int]:
    socks = []
    try:
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return socks[0].getsockname()[1], socks[1].getsockname()[1]
    finally:
        for s in socks:
            s.close()


@dataclass
class SimProcess:
    api_port: int
    proc: subprocess.Popen
    gcs_port: int | None = None

    @property
    def url(self) -> str:
        return f"udpin://127.0.0.1:{self.api_port}"


@contextmanager
def running_sim(scenario: str = "empty-room", spawn: str = "first",
                extra_args: tuple[str, ...] = (), gcs: bool = False) -> Iterator[SimProcess]:
    """``python -m simvehicle.sim_cli`` at speed factor 5 on free UDP ports, stopped after
    (killed when it does not stop on SIGTERM within 3 s). ``gcs``: also open the ground
    station link (its remote port in ``gcs_port``)."""
    remote, local = _free_port_pair()
    cmd = [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", spawn, "--scenario", scenario,
           "--speed-factor", "5", "--seed", "0",
           "--port-api-remote", str(remote), "--port-api-local", str(local), *extra_args]
    gcs_remote = None
    if gcs:
        gcs_remote, gcs_local = _free_port_pair()
        cmd += ["--port-gcs-remote", str(gcs_remote), "--port-gcs-local", str(gcs_local)]
    else:
        cmd.append("--no-gcs")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        yield SimProcess(remote, proc, gcs_remote)
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


@pytest.fixture()
def sim_vehicle() -> Iterator[SimProcess]:
    with running_sim() as sim:
        yield sim
