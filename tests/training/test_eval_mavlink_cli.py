"""`uavnav eval --mode mavlink` from the command line: the simulator it starts itself.

Kept apart from test_mavlink_env.py, whose module-wide simulator would otherwise stream at
10x beside the one this starts (on 2 cores that alone makes steps late).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]
SPEED = 10.0


def test_eval_mode_mavlink_json_keys(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "training.cli", "eval", "default", "--mode", "mavlink",
         "--episodes", "2", "--speed-factor", str(SPEED), "--pause-between-steps", "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=110,
        env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"episodes", "goal_rate", "collision_rate", "timeout_rate", "mean_time_to_goal_s",
            "path_length_ratio", "spl", "planner", "scenario"} <= set(res)
    assert res["episodes"] == 2 and res["mode"] == "mavlink" and res["shield"] is False
    assert res["planner"] is True  # the default, as `uavnav fly`
    assert res["goal_rate"] + res["collision_rate"] + res["timeout_rate"] \
        + res["unreachable_rate"] + res["details"]["lost_rate"] == pytest.approx(1.0)
    assert 0.0 <= res["spl"] <= res["goal_rate"]
    details = res["details"]
    assert {"late_steps", "offboard_recoveries", "speed_factor", "steps"} <= set(details)
    assert details["pause_between_steps"] is True and details["steps"] >= 4
    # frozen between decisions, no step can come late, so no warning either
    assert details["late_steps"] == 0 and "came late" not in out.stderr


def test_late_steps_are_warned_about(capsys):
    from training.cli import _warn_late_steps

    _warn_late_steps({"steps": 200, "late_steps": 2}, 40.0)
    assert capsys.readouterr().err == ""  # 1 % is within the allowance
    _warn_late_steps({"steps": 200, "late_steps": 30}, 40.0)
    err = capsys.readouterr().err
    assert "30 of 200 steps (15.0%) came late" in err and "--speed-factor 40" in err
    assert "--pause-between-steps" in err


def test_a_simulator_killed_mid_episode_is_restarted_and_the_episode_flown_again(
        monkeypatch, caplog):
    """evaluate_mavlink: the simulator it started dies in episode 1; the link failure is
    logged, a new simulator is started and episode 1 is flown again from the same start,
    goal and yaw; the evaluation still has exactly its episodes."""
    import logging

    from autonomy.policy import Policy
    from training.bundled import default_bundle_path
    from training.envs.config import NavEnvConfig
    from training.envs.mavlink_env import MavlinkEnvConfig, MavlinkNavEnv
    from training.evaluate import evaluate_mavlink

    caplog.set_level(logging.WARNING, logger="uavnav.eval")
    episodes_drawn: list[tuple[int, int, float]] = []
    killed: list[int] = []
    start_episode, step = MavlinkNavEnv._start_episode, MavlinkNavEnv.step
    draw_episode = MavlinkNavEnv._draw_episode

    def recording_start(self, room, a, b, t):
        episodes_drawn.append((a, b, round(self._yaw_drawn, 6)))
        return start_episode(self, room, a, b, t)

    def draw(self, options):
        room, a, b, yaw = draw_episode(self, options)
        self._yaw_drawn = yaw
        return room, a, b, yaw

    def killing_step(self, action):
        if len(episodes_drawn) == 2 and not killed and self._episode["steps"] >= 2:
            killed.append(self._sim.proc.pid)
            self._sim.proc.kill()
            self._sim.proc.wait(10)
        return step(self, action)

    monkeypatch.setattr(MavlinkNavEnv, "_draw_episode", draw)
    monkeypatch.setattr(MavlinkNavEnv, "_start_episode", recording_start)
    monkeypatch.setattr(MavlinkNavEnv, "step", killing_step)
    cfg = NavEnvConfig(scenario="paper-room", max_episode_steps=6)
    link = MavlinkEnvConfig(speed_factor=SPEED, pause_between_steps=True, step_timeout_s=2.0)
    res = evaluate_mavlink(Policy.load(default_bundle_path()), cfg, episodes=3, seed=4,
                           link=link)
    assert killed, "the simulator was never killed"
    assert res.episodes == 3 and res.details["restarts"] == 1
    assert len(episodes_drawn) == 4 and episodes_drawn[2] == episodes_drawn[1], episodes_drawn
    assert len(set(episodes_drawn)) == 3  # episodes 0, 1 (twice) and 2
    assert any("episode 1: the link failed" in r.getMessage() for r in caplog.records)
