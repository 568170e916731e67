"""The companion install flies: a fresh virtual environment with only `uavnav[companion]`.

deploy/install.sh builds it (``python3 -m venv`` + ``pip install SOURCE[companion]``) under a
scratch root from a copy of this source tree, with the exported default bundle; torch,
gymnasium and Stable-Baselines3 must not be importable there. The simulated vehicle runs
from the main environment (``python -m simvehicle.sim_cli``, paper-room, speed factor 3:
PX4's 1 s offboard-loss timeout is a third of a wall second there, which a loaded
machine can still keep),
and the companion's ``uavnav fly --config`` (the example config, with the bundle, the UDP
port and the log directory given as flags) flies the example mission to its goals.

Needs the package index (pip downloads what the main install's cache lacks, onnxruntime ...).
pip uses the cache the main environment's install filled where there is one (the install
itself still runs in full: a fresh venv, every package installed), else a scratch one.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from autonomy.runtime import FLIGHT_LOG
from tests.deploy.conftest import REPO

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1200)]

SOURCE_ITEMS = ("pyproject.toml", "README.md", "simvehicle", "autonomy", "training")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pip_cache_dir(work: Path) -> str:
    """The cache the main environment's install filled (its wheels need no second download),
    when there is one; a scratch directory otherwise (never a new directory in HOME)."""
    if os.environ.get("PIP_CACHE_DIR"):
        return os.environ["PIP_CACHE_DIR"]
    r = subprocess.run([sys.executable, "-m", "pip", "cache", "dir"], capture_output=True,
                       text=True, timeout=60)
    found = r.stdout.strip()
    if r.returncode == 0 and found and Path(found).is_dir():
        return found
    return str(work / "pip-cache")


@pytest.fixture(scope="module")
def companion(tmp_path_factory: pytest.TempPathFactory, exported_default: Path) -> Path:
    """Root of a scratch install made by deploy/install.sh."""
    work = tmp_path_factory.mktemp("companion")
    src = work / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for item in SOURCE_ITEMS:
        p = REPO / item
        if p.is_dir():
            shutil.copytree(p, src / item, ignore=ignore)
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(p, src / item)
    root = work / "root"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHON"))}
    env.update(PIP_CACHE_DIR=_pip_cache_dir(work), PIP_DISABLE_PIP_VERSION_CHECK="1",
               PIP_NO_INPUT="1")
    python = shutil.which("python3") or sys.executable
    r = subprocess.run(
        ["bash", str(REPO / "deploy" / "install.sh"), "--root", str(root), "--source", str(src),
         "--bundle", str(exported_default), "--python", python, "--no-user", "--no-systemd"],
        env=env, capture_output=True, text=True, timeout=1100)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "bundle ok: 38 inputs, 15 actions" in r.stdout
    assert "inference onnx" in r.stdout
    return root


def test_companion_venv_has_no_training_stack(companion):
    py = companion / "opt/uavnav/venv/bin/python"
    for name in ("torch", "gymnasium", "stable_baselines3"):
        r = subprocess.run([str(py), "-c", f"import {name}"], capture_output=True, text=True,
                           cwd=companion)
        assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr, name
    r = subprocess.run([str(py), "-c", "import onnxruntime, serial, autonomy.fly_cli, sys;"
                        "import training.cli as c; c.build_parser();"
                        "print(sorted(m for m in ('torch', 'gymnasium', 'onnx') "
                        "if m in sys.modules))"],
                       capture_output=True, text=True, cwd=companion)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    installed = {p.name for p in (companion / "etc/uavnav").iterdir()}
    assert {"runtime.toml", "runtime.example.toml"} <= installed
    assert (companion / "etc/systemd/system/uavnav-runtime.service").is_file()
    assert (companion / "var/lib/uavnav/policy/SHA256SUMS").is_file()


def test_companion_flies_the_simulated_vehicle_over_udp(companion, tmp_path):
    api, local = _free_port(), _free_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", "first", "--scenario", "paper-room",
         "--speed-factor", "3", "--seed", "0", "--no-gcs", "--port-api-remote", str(api),
         "--port-api-local", str(local)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log = tmp_path / "log"
    try:
        fly = subprocess.run(
            [str(companion / "opt/uavnav/venv/bin/uavnav"), "fly",
             "--config", str(companion / "etc/uavnav/runtime.toml"),
             str(companion / "var/lib/uavnav/policy"),
             "--connect", f"udpin://127.0.0.1:{api}", "--log", str(log)],
            cwd=tmp_path, capture_output=True, text=True, timeout=180)
    finally:
        sim.terminate()
        try:
            sim.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.communicate()
    out = fly.stdout + fly.stderr
    assert fly.returncode == 0, out
    assert "inference onnx: auto: torch is not installed" in out
    assert "goals_reached: 2/2 goals" in out
    records = [json.loads(x) for x in (log / FLIGHT_LOG).read_text().splitlines()]
    events = [r["event"] for r in records if "event" in r]
    assert events[:2] == ["armed", "takeoff commanded"]
    assert "goal 0 reached" in events and "goal 1 reached" in events
    assert events[-2:] == ["hold", "land"]  # land_at_end from the example config
    flown = [r for r in records if "event" not in r and r["action"] is not None]
    assert len(flown) >= 10
