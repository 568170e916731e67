"""Fast evaluation with the safety shield: same metrics, interventions counted."""

from __future__ import annotations

import json

import numpy as np
import pytest

from autonomy.actions import ActionTable
from autonomy.policy import Policy
from autonomy.safety import SafetyConfig
from training.bundled import default_bundle_path
from training.cli import main
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.evaluate import _FastShield, evaluate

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
    # a long stop distance makes the shield act in most episodes of paper-room
    res = evaluate(policy, CFG, episodes=20, seed=4, num_envs=10,
                   shield=SafetyConfig(stop_distance_m=3.0))
    assert res.shield and res.episodes == 20
    assert res.interventions.get("obstacle_stop", 0) > 0
    assert 0 < res.episodes_with_intervention <= 20
    assert res.goal_rate + res.collision_rate + res.timeout_rate == pytest.approx(1.0)
    assert set(res.to_json()) >= {"goal_rate", "interventions", "episodes_with_intervention"}


def test_stopped_action_keeps_the_yaw_rate():
    sim = BatchedNavSim(CFG, 2)
    sim.seed(0)
    sim.reset_slots(np.arange(2))
    north_wall = (29.0, 15.0)  # 1 m from the north wall, facing it
    sim.place(0, north_wall, 0.0, (3.0, 3.0))
    sim.place(1, north_wall, 0.0, (3.0, 3.0))  # same spot, but its episode is over
    guard = _FastShield(SafetyConfig(stop_distance_m=1.5), sim, seed=0)
    table = sim.actions.table
    a = np.array([3, 3])  # 1 m/s turning clockwise 1/12 rad/s
    out, hit = guard.filter(a, np.array([True, False]))
    assert hit[0] and table[out[0]][0] == 0.0 and table[out[0]][1] == table[3][1]
    assert not hit[1] and out[1] == 3  # inactive slots pass unfiltered
    assert guard.counts == {"obstacle_stop": 1}


def test_shield_needs_a_stop_action():
    table = ActionTable(speeds_m_s=(1.0, 0.5), yaw_rates_rad_s=(-0.1, 0.0, 0.1))
    sim = BatchedNavSim(CFG, 1, actions=table)
    sim.seed(0)
    sim.reset_slots(np.arange(1))
    sim.place(0, (29.0, 15.0), 0.0, (3.0, 3.0))
    guard = _FastShield(SafetyConfig(stop_distance_m=1.5), sim, seed=0)
    with pytest.raises(ValueError, match="forward speed 0"):
        guard.filter(np.array([1]), np.array([True]))


def test_cli_shield_both_reports_both_goal_rates(capsys):
    rc = main(["eval", "default", "--episodes", "10", "--shield", "both", "--json",
               "--stop-distance", "2.0"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) == {"shield_off", "shield_on"}
    assert res["shield_off"]["shield"] is False and res["shield_on"]["shield"] is True
    for r in res.values():
        assert r["episodes"] == 10 and 0.0 <= r["goal_rate"] <= 1.0
    rc = main(["eval", "default", "--episodes", "10", "--shield", "both"])
    text = capsys.readouterr().out
    assert rc == 0 and "goal rate without shield" in text and "with shield" in text
