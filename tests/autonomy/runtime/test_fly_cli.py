"""``uavnav fly`` end to end: a subprocess against the simulated vehicle in another process."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from autonomy.link import BACKENDS
from autonomy.runtime import FLIGHT_LOG, TLOG
from tests.autonomy.runtime.conftest import REPO

pytestmark = [pytest.mark.timeout(60), pytest.mark.mavsdk]

MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176


def _fly(*args: str, sigint_ignored: bool = False) -> subprocess.Popen:
    """``uavnav fly`` as a subprocess; ``sigint_ignored`` starts it the way a background job
    of a non-interactive shell starts (SIGINT inherited as ignored)."""
    cmd = [sys.executable, "-m", "training.cli", "fly", *args]
    pre = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=pre)


def _finish(proc: subprocess.Popen, timeout_s: float = 45.0) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"uavnav fly did not finish; stderr:\n{err[-3000:]}")
    return proc.returncode, out, err


def _tlog_messages(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    while (m := log.recv_match()) is not None:
        msgs.append(m)
    return msgs


@pytest.mark.parametrize("backend", BACKENDS)
def test_fly_default_bundle_to_goal(sim_vehicle, tmp_path, backend):
    log_dir = tmp_path / "flight"
    proc = _fly("default", "--connect", sim_vehicle.url, "--takeoff", "--goal", "8,3",
                "--geofence", "0,30,0,30", "--max-flight", "60", "--log", str(log_dir),
                "--backend", backend)
    rc, out, err = _finish(proc)
    assert rc == 0, err[-3000:]
    assert "goals_reached: 1/1 goals" in out
    records = [json.loads(line) for line in (log_dir / FLIGHT_LOG).read_text().splitlines()]
    events = [r["event"] for r in records if "event" in r]
    assert events[0] == "armed" and "goal 0 reached" in events and events[-1] == "hold"
    assert sum(1 for r in records if "event" not in r) >= 5
    msgs = _tlog_messages(log_dir / TLOG)
    types = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE"} <= types
    assert all(m.get_srcSystem() == 1 for m in msgs)
    climbed = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.0]
    assert climbed, "the .tlog holds no position above 2 m: takeoff not recorded"
    if backend == "pymavlink":  # the mavsdk backend records only its subscribed messages
        assert "COMMAND_ACK" in types


def test_bad_bundle_path_exits_2_with_a_message(tmp_path):
    missing = tmp_path / "no-such-bundle"
    rc, _out, err = _finish(_fly(str(missing), "--goal", "5,5"), 30.0)
    assert rc == 2
    assert str(missing) in err and "uavnav fly:" in err


@pytest.mark.timeout(150)
@pytest.mark.parametrize(("signum", "sigint_ignored"), [
    (signal.SIGINT, False),
    # a background job of a non-interactive shell (how the full suite once ran it): asyncio's
    # own Ctrl-C handling is not installed there, the flight ignored the signal and flew on
    (signal.SIGINT, True),
    (signal.SIGTERM, False),  # systemctl stop, kill
], ids=["sigint", "sigint-inherited-ignored", "sigterm"])
def test_interrupt_holds_then_lands_and_exits_130(sim_vehicle, tmp_path, signum,
                                                  sigint_ignored):
    log_dir = tmp_path / "flight"
    # four far legs (about 110 m): on a loaded machine the wall second below can be many
    # simulated ones, and a mission that ends before the interrupt exits 0, not 130
    proc = _fly("default", "--connect", sim_vehicle.url, "--takeoff", "--goal", "25,25",
                "--goal", "5,5", "--goal", "25,25", "--goal", "5,5",
                "--max-flight", "300", "--log", str(log_dir), sigint_ignored=sigint_ignored)
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True)
    reader.start()
    seen: list[str] = []
    deadline = time.monotonic() + 40.0
    while not any("offboard started" in x for x in seen):
        try:
            seen.append(lines.get(timeout=max(0.0, deadline - time.monotonic())))
        except queue.Empty:
            proc.kill()
            pytest.fail("offboard never started; stderr:\n" + "".join(seen)[-3000:])
    time.sleep(1.0)  # a few decisions on the way to the far goal
    assert proc.poll() is None, "".join(seen)
    os.kill(proc.pid, signum)
    # the hold and land commands wait for their ACKs (resent when unanswered): on a machine
    # loaded by the rest of the suite these round trips take many seconds
    try:
        rc = proc.wait(timeout=60.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        reader.join(5.0)
        while not lines.empty():
            seen.append(lines.get_nowait())
        pytest.fail(f"uavnav fly did not exit within 60 s of {signum.name}; stderr:\n"
                    + "".join(seen)[-3000:])
    reader.join(5.0)
    while not lines.empty():
        seen.append(lines.get_nowait())
    err = "".join(seen)
    assert rc == 130, err[-3000:]
    assert "interrupted: hold, then land" in err and "failed" not in err
    records = [json.loads(line) for line in (log_dir / FLIGHT_LOG).read_text().splitlines()]
    assert records[-1].get("event") == "interrupted"
    assert any("event" not in r and r["action"] is not None for r in records)
    # the link recorded the autopilot's answers: Hold (DO_SET_MODE) accepted, then Land
    acks = [(m.command, m.result) for m in _tlog_messages(log_dir / TLOG)
            if m.get_type() == "COMMAND_ACK" and m.command in (MAV_CMD_DO_SET_MODE,
                                                                  MAV_CMD_NAV_LAND)]
    assert acks[-2:] == [(MAV_CMD_DO_SET_MODE, 0), (MAV_CMD_NAV_LAND, 0)], acks


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_bad_connection_url_is_refused_before_connecting(backend, capsys):
    from autonomy import fly_cli

    rc = fly_cli.main(["default", "--connect", "udp:/nowhere", "--goal", "1,1",
                       "--backend", backend])
    assert rc == 2
    assert "udp:/nowhere" in capsys.readouterr().err
