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
