"""Fast evaluation with the safety shield: same metrics, interventions counted."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from autonomy.policy import Policy
from autonomy.safety import SafetyConfig
from training.bundled import default_bundle_path
from training.cli import main
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.fast_shield import FastShield
from training.evaluate import evaluate

pytestmark = pytest.mark.timeout(120)

CFG = NavEnvConfig(scenario="paper-room")


@pytest.fixture(scope="module")
def policy():
    return Policy.load(default_bundle_path())


def test_shield_off_is_the_plain_evaluation(policy):
    a = evaluate(policy, CFG, episodes=20, seed=4, num_envs=10)
    assert not a.shield and a.interventions == {} and a.episodes_with_intervention == 0
    assert a.to_json()["mode"] == "fast"


def test_shield_on_counts_interventions_and_keeps_the_metrics(policy):
    # a long minimum distance makes the shield act in most episodes of paper-room
    # (episodes cut at 100 decisions: such a shield makes most of them time out)
    res = evaluate(policy, replace(CFG, max_episode_steps=100), episodes=20, seed=4,
                   num_envs=10, shield=SafetyConfig(min_distance_m=2.0))
    assert res.shield and res.episodes == 20
    assert sum(res.interventions.get(k, 0) for k in ("obstacle_stop", "obstacle_slow",
                                                      "obstacle_slide")) > 0
    assert 0 < res.episodes_with_intervention <= 20
    assert res.goal_rate + res.collision_rate + res.timeout_rate == pytest.approx(1.0)
    assert set(res.to_json()) >= {"goal_rate", "interventions", "episodes_with_intervention"}


def test_cut_setpoint_keeps_the_yaw_rate_and_inactive_slots_pass():
    sim = BatchedNavSim(CFG, 2)
    sim.seed(0)
    sim.reset_slots(np.arange(2))
    north_wall = (29.3, 15.0)  # 0.7 m from the north wall, facing it
    sim.place(0, north_wall, 0.0, (3.0, 3.0))
    sim.place(1, north_wall, 0.0, (3.0, 3.0))  # same spot, but its episode is over
    guard = FastShield(SafetyConfig(guide_angle_deg=0.0), sim, seed=0)
    table = sim.actions.table
    a = np.array([3, 3])  # 1 m/s turning clockwise 1/12 rad/s
    acts, sp, hit = guard.filter(a, np.array([True, False]))
    assert hit[0] and sp[0, 0] < table[3][0] and sp[0, 2] == table[3][1]
    assert not hit[1] and np.isnan(sp[1]).all() and acts[1] == 3  # inactive: unfiltered
    assert set(guard.counts) <= {"obstacle_stop", "obstacle_slow", "obstacle_backoff"}
    out = sim.step(acts, sp)  # the cut setpoint is what the vehicle flies
    assert not out.collision.any()


def test_cli_default_minimum_distance_is_the_config_default():
    from training.cli import SHIELD_MIN_DISTANCE_M

    assert SHIELD_MIN_DISTANCE_M == SafetyConfig().min_distance_m


def test_scan_drop_rate_is_checked():
    sim = BatchedNavSim(CFG, 1)
    with pytest.raises(ValueError, match="scan_drop_pct"):
        FastShield(SafetyConfig(), sim, seed=0, scan_drop_pct=120.0)


def test_cli_shield_both_reports_both_goal_rates(capsys):
    rc = main(["eval", "default", "--episodes", "10", "--shield", "both", "--json",
               "--min-distance", "0.5", "--planner", "off"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) == {"shield_off", "shield_on"}
    assert res["shield_off"]["shield"] is False and res["shield_on"]["shield"] is True
    for r in res.values():
        assert r["episodes"] == 10 and 0.0 <= r["goal_rate"] <= 1.0
    rc = main(["eval", "default", "--episodes", "10", "--shield", "both", "--planner", "off"])
    text = capsys.readouterr().out
    assert rc == 0 and "goal rate without shield" in text and "with shield" in text


def test_cli_shield_defaults_to_how_the_bundle_was_trained(tmp_path, capsys):
    """A bundle trained with the shield in the loop leans on it: `uavnav eval` flies it with
    the shield unless told otherwise; the study's bundle is evaluated without, as before."""
    import shutil

    shielded = tmp_path / "shielded"
    shutil.copytree(default_bundle_path(), shielded)
    spec = json.loads((shielded / "spec.json").read_text())
    spec["curriculum"]["stages"][-1]["shield"] = True
    (shielded / "spec.json").write_text(json.dumps(spec))
    assert Policy.load(shielded).spec.shield_in_training
    assert not Policy.load(default_bundle_path()).spec.shield_in_training
    seen = {}
    for name, bundle, extra in (("default", "default", []), ("shielded", str(shielded), []),
                                ("forced off", str(shielded), ["--shield", "off"])):
        rc = main(["eval", bundle, "--episodes", "4", "--planner", "off", "--json",
                   "--no-progress", *extra])
        assert rc == 0
        seen[name] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["shield"]
    assert seen == {"default": False, "shielded": True, "forced off": False}
