"""The runtime flies the simulated vehicle over real loopback UDP (subprocess simulator)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from autonomy import fly_cli
from autonomy.link.base import MAV_STATE_CRITICAL, PX4_MODE_HOLD
from autonomy.link.pymavlink_link import PymavlinkLink
from autonomy.observation import ObservationSpec
from autonomy.policy import Policy
from autonomy.runtime import FLIGHT_LOG, TLOG, PolicyRuntime, RuntimeConfig
from autonomy.safety import SafetyConfig, SafetyShield
from tests.autonomy.runtime.conftest import write_steer_bundle

pytestmark = pytest.mark.timeout(60)


def _records(log_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (log_dir / FLIGHT_LOG).read_text().splitlines()]


@contextlib.asynccontextmanager
async def _connected(url: str, tlog_path: Path | None = None):
    """A pymavlink link to the simulated vehicle (15 s to connect), closed afterwards."""
    link = PymavlinkLink(url, tlog_path=tlog_path)
    await link.connect(15.0)
    try:
        yield link
    finally:
        await link.close()


async def _flight_under_way(runtime: PolicyRuntime, decisions: int, **run_kwargs) -> asyncio.Task:
    """``runtime.run(**run_kwargs)`` as a task, once it has made ``decisions`` decisions."""
    task = asyncio.create_task(runtime.run(**run_kwargs))
    while runtime.decisions < decisions:
        assert not task.done(), task
        await asyncio.sleep(0.02)
    return task


def test_flies_to_goal_over_udp(sim_vehicle, steer_bundle, tmp_path):
    goal = (10.0, 5.0)
    log_dir = tmp_path / "log"

    async def main():
        async with _connected(sim_vehicle.url, log_dir / TLOG) as link:
            runtime = PolicyRuntime(
                link, Policy.load(steer_bundle), [goal], log_dir=log_dir,
                shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                config=RuntimeConfig(goal_radius_m=0.5, max_flight_s=60.0))
            result = await runtime.run(takeoff=True)
            await asyncio.sleep(0.5)  # let a heartbeat show the final mode
            return result, link.flight_mode

    result, mode = asyncio.run(main())
    assert result.status == "goals_reached", result
    assert result.goals_reached == 1
    n, e = result.final_ne_m
    assert abs(n - goal[0]) < 1.0 and abs(e - goal[1]) < 1.0
    assert mode == PX4_MODE_HOLD
    decisions = [r for r in _records(log_dir) if "event" not in r]
    assert len(decisions) >= 5
    # one decision per bundle period on the vehicle clock
    times = [r["t_s"] for r in decisions]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(0.5, abs=0.1)
    flown = [r for r in decisions if r["action"] is not None]
    assert flown and all(len(r["observation"]) == ObservationSpec().size() for r in flown)
    assert any(r["setpoint"][0] == 1.0 for r in flown)
    # the .tlog is readable by pymavlink and holds the autopilot's telemetry
    tlog = mavutil.mavlink_connection(str(log_dir / TLOG), dialect="common")
    types = set()
    while (m := tlog.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE"} <= types


def test_telemetry_cut_triggers_hold(sim_vehicle, steer_bundle, tmp_path):
    log_dir = tmp_path / "log"

    async def main():
        async with _connected(sim_vehicle.url) as link:
            runtime = PolicyRuntime(link, Policy.load(steer_bundle), [(25.0, 3.0)],
                                    log_dir=log_dir, config=RuntimeConfig(max_flight_s=60.0))
            task = await _flight_under_way(runtime, 4, takeoff=True)
            os.kill(sim_vehicle.proc.pid, signal.SIGSTOP)  # telemetry stops
            await asyncio.sleep(1.5)
            os.kill(sim_vehicle.proc.pid, signal.SIGCONT)
            result = await task
            for _ in range(100):
                if link.flight_mode == PX4_MODE_HOLD:
                    break
                await asyncio.sleep(0.05)
            return result, link.flight_mode

    result, mode = asyncio.run(main())
    assert result.status == "link_lost"
    assert result.interventions.get("link_loss", 0) >= 1
    assert mode == PX4_MODE_HOLD
    records = _records(log_dir)
    last = [r for r in records if "event" not in r][-1]
    assert last["interventions"] == ["link_loss"] and last["setpoint"] == [0.0, 0.0]
    assert any("hold accepted" in r.get("event", "") for r in records)


async def _interrupted_flight(url: str, bundle: Path, log_dir: Path, act) -> tuple:
    """A steer-bundle flight to (25, 3) with takeoff and land-at-end; after 6 decisions
    ``await act(link, runtime)`` (another client's command); then (result, what act
    returned, the flight mode and the armed flag at the end)."""
    async with _connected(url, log_dir / TLOG) as link:
        runtime = PolicyRuntime(link, Policy.load(bundle), [(25.0, 3.0)],
                                log_dir=log_dir, config=RuntimeConfig(max_flight_s=120.0))
        task = await _flight_under_way(runtime, 6, takeoff=True, land_at_end=True)
        acted = await act(link, runtime)
        result = await asyncio.wait_for(task, 30.0)
        return result, acted, link.flight_mode, link.armed


def test_a_mode_switch_away_from_offboard_ends_the_flight_without_commands(
        sim_vehicle, steer_bundle, tmp_path):
    """A GCS (or PX4's offboard-loss failsafe) puts the vehicle in Hold mid-flight: the
    runtime stops within offboard_lost_s of vehicle time, with status offboard_lost, and
    sends no end-of-flight command (no Land, no second mode change)."""
    log_dir = tmp_path / "log"

    async def pilot(link, runtime):
        switched_t = link.vehicle_time_s
        await link.hold()  # the "pilot": Hold from another client's point of view
        return switched_t

    result, switched_t, mode, _ = asyncio.run(
        _interrupted_flight(sim_vehicle.url, steer_bundle, log_dir, pilot))
    assert result.status == "offboard_lost", result
    assert mode == PX4_MODE_HOLD
    records = _records(log_dir)
    ends = [r for r in records if "left offboard" in r.get("event", "")]
    assert len(ends) == 1 and "Hold" in ends[0]["event"]
    events = [r["event"] for r in records if "event" in r]
    assert "land" not in events and "hold" not in events  # no end-of-flight commands
    # seen within a heartbeat or two plus offboard_lost_s of vehicle time
    assert ends[0]["t_s"] - switched_t < 8.0


def test_a_vehicle_disarmed_in_flight_ends_the_flight_with_the_autopilots_words(
        sim_vehicle, steer_bundle, tmp_path):
    """Motors stopped in the air (here a forced disarm, the kill switch of a GCS; a crash
    does the same): the runtime ends the flight at the next decision with status disarmed
    instead of streaming setpoints to a vehicle on the floor, and the flight log keeps the
    autopilot's warnings as events."""
    log_dir = tmp_path / "log"

    async def kill(link, runtime):
        decisions = runtime.decisions
        await link.command_long(400, 0, 21196, what="force disarm")  # ARM_DISARM, kill
        return decisions

    result, decisions_before, _, armed = asyncio.run(
        _interrupted_flight(sim_vehicle.url, steer_bundle, log_dir, kill))
    assert result.status == "disarmed", result
    assert not armed
    assert result.decisions <= decisions_before + 4  # a heartbeat or two, not 120 s
    events = [r["event"] for r in _records(log_dir) if "event" in r]
    ends = [e for e in events if e.startswith("vehicle disarmed in flight")]
    assert len(ends) == 1, events
    assert "land" not in events and "hold" not in events  # nothing left to command


def test_the_offboard_loss_failsafe_is_ridden_out_and_the_goal_reached(
        sim_vehicle, steer_bundle, tmp_path):
    """The setpoint stream lapses (a starved process): PX4's offboard-loss failsafe holds
    the vehicle (heartbeat CRITICAL, Position) and gives Offboard back when setpoints flow
    again; the runtime logs it, does not end the flight, and reaches its goal."""
    log_dir = tmp_path / "log"

    async def main():
        async with _connected(sim_vehicle.url, log_dir / TLOG) as link:
            runtime = PolicyRuntime(link, Policy.load(steer_bundle), [(10.0, 5.0)],
                                    log_dir=log_dir,
                                    shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                                    config=RuntimeConfig(goal_radius_m=0.5, max_flight_s=90.0))
            task = await _flight_under_way(runtime, 4, takeoff=True)
            await link.stop_setpoint_stream()
            for _ in range(200):  # until a heartbeat shows the failsafe
                hb = link.latest("HEARTBEAT")
                if hb is not None and hb.system_status == MAV_STATE_CRITICAL:
                    break
                await asyncio.sleep(0.02)
            else:
                raise AssertionError("no failsafe after the setpoints stopped")
            link.start_setpoint_stream()
            return await asyncio.wait_for(task, 45.0)

    result = asyncio.run(main())
    assert result.status == "goals_reached", result
    events = [r["event"] for r in _records(log_dir) if "event" in r]
    assert any(e.startswith("offboard-loss failsafe") for e in events), events
    assert not any("left offboard" in e for e in events)


def test_bundle_mismatch_is_refused(tmp_path, capsys):
    bundle = write_steer_bundle(tmp_path / "b18", observation=ObservationSpec(num_beams=18))
    parser = fly_cli.argparse.ArgumentParser()
    fly_cli.add_arguments(parser)
    args = parser.parse_args([str(bundle), "--connect", "udpin://127.0.0.1:9", "--goal", "5,5"])
    assert fly_cli.run(args) == 2
    err = capsys.readouterr().err
    assert "num_beams" in err and "does not match" in err


def test_bundle_period_mismatch_is_refused(tmp_path, capsys):
    bundle = write_steer_bundle(tmp_path / "b", decision_period_s=0.25)
    parser = fly_cli.argparse.ArgumentParser()
    fly_cli.add_arguments(parser)
    args = parser.parse_args([str(bundle), "--goal", "5,5", "--decision-period", "0.5"])
    assert fly_cli.run(args) == 2
    assert "decision period of 0.25 s" in capsys.readouterr().err


def _write_hover_bundle(path):
    """A policy whose argmax is always 'hover' (action 12) but whose distribution gives the
    flying actions most of the mass: it deadlocks without stall recovery."""
    from autonomy.actions import PAPER_ACTIONS
    from autonomy.observation import ObservationSpec
    from autonomy.policy import save_bundle

    obs = ObservationSpec()
    w1 = np.zeros((1, obs.size()), dtype=np.float32)
    b1 = np.zeros(1, dtype=np.float32)
    w2 = np.zeros((15, 1), dtype=np.float32)
    b2 = np.zeros(15, dtype=np.float32)
    b2[12] = 0.5  # hover is the single most likely action, ~10 % of the mass
    spec = {"observation": obs.to_json(), "actions": PAPER_ACTIONS.to_json(),
            "decision_period_s": 0.5, "network": {"activation": "tanh"}}
    return save_bundle(path, spec, [(w1, b1), (w2, b2)])


def test_stall_recovery_breaks_a_hover_deadlock(sim_vehicle, tmp_path):
    bundle = _write_hover_bundle(tmp_path / "hover")
    log_dir = tmp_path / "log"

    async def main(window_s):
        async with _connected(sim_vehicle.url) as link:
            runtime = PolicyRuntime(
                link, Policy.load(bundle), [(25.0, 25.0)], log_dir=log_dir,
                shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                config=RuntimeConfig(max_flight_s=12.0, stall_window_s=window_s,
                                     recovery_s=5.0))
            return await runtime.run(takeoff=True)

    result = asyncio.run(main(3.0))
    assert result.status == "timeout"
    assert result.interventions.get("stall_recovery", 0) >= 1
    decisions = [r for r in _records(log_dir) if "event" not in r and r["action"] is not None]
    recovering = [r for r in decisions if "stall_recovery" in r["interventions"]]
    assert recovering and any(r["action"] != 12 for r in recovering)
    assert all(r["action"] == 12 for r in decisions if r["t_s"] < recovering[0]["t_s"])


def test_chunked_statustext_is_joined_into_one_text():
    from pymavlink.dialects.v20 import common as mavlink2

    from autonomy.runtime import StatusTextJoiner

    text = "Crash: collision at N 7.68 E 5.79 m, motors stopped by the simulator"
    chunks = [text[i:i + 50] for i in range(0, len(text), 50)]
    joiner = StatusTextJoiner()
    got = [joiner.add(mavlink2.MAVLink_statustext_message(2, c.encode(), 7, k))
           for k, c in enumerate(chunks)]
    assert got == [None, text]
    assert joiner.add(mavlink2.MAVLink_statustext_message(4, b"Low battery", 0, 0)) == \
        "Low battery"
    # exactly 50 characters: an empty last chunk ends it
    fifty = "x" * 50
    assert joiner.add(mavlink2.MAVLink_statustext_message(2, fifty.encode(), 9, 0)) is None
    assert joiner.add(mavlink2.MAVLink_statustext_message(2, b"", 9, 1)) == fifty
