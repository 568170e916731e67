"""SPL in the evaluation (training.spl, Anderson et al. 2018)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from autonomy.policy import Policy
from training.bundled import default_bundle_path
from training.envs.config import NavEnvConfig
from training.envs.scenarios import scenario_of
from training.evaluate import _spl_term, evaluate
from training.spl import shortest_path_length_m


def test_spl_terms_follow_the_definition():
    room = scenario_of("empty-room")
    straight = math.dist((3.0, 3.0), (27.0, 3.0))
    a, b = (3.0, 3.0), (27.0, 3.0)
    assert _spl_term(room, a, b, 30.0, False, 30.0, 1.0) == (0.0, 0.0)  # failure: 0
    spl, te = _spl_term(room, a, b, 2 * straight, True, 48.0, 1.0)
    assert spl == pytest.approx(0.5, abs=0.01)
    # time efficiency: the shortest path (24 m) at the top speed (1 m/s) over the time taken
    assert te == pytest.approx(24.0 / 48.0, abs=0.01)
    assert _spl_term(room, a, b, 2 * straight, True, 48.0, 2.0)[1] == pytest.approx(0.25, abs=0.01)
    assert _spl_term(room, a, b, straight - 1.0, True, 10.0, 1.0) == (1.0, 1.0)  # capped


def test_the_shortest_path_goes_through_the_door():
    # cross-wall: wall at north 15 m (0.4 m thick) from east 0 to 22 m, door at east 22-24 m
    d = shortest_path_length_m(scenario_of("cross-wall"), (5.0, 5.0), (25.0, 5.0))
    # the straight line is 20 m; round the wall end (22 + radius, 15) it is about 2 x 19.7 m
    corner = (14.8 - 0.3, 22.0 + 0.3)
    bound = math.dist((5.0, 5.0), corner) + math.dist((15.2 + 0.3, 22.3), (25.0, 5.0))
    assert bound - 0.1 < d < bound + 1.0


def test_fast_evaluation_reports_spl_below_the_goal_rate():
    policy = Policy.load(default_bundle_path())
    res = evaluate(policy, NavEnvConfig(scenario="empty-room"), episodes=12, seed=0,
                   num_envs=12, spl=True)
    assert res.goal_rate > 0.9
    # nearly straight flights in an empty room
    assert 0.8 * res.goal_rate < res.spl <= res.goal_rate
    assert res.to_json()["spl"] == res.spl
    # the paper's table flies at most 1 m/s and turns slowly: below the SPL, above nothing
    assert 0.2 < res.time_efficiency < res.spl
    assert res.to_json()["time_efficiency"] == res.time_efficiency
    assert 0.0 <= res.to_json()["turning_in_place"] <= 1.0
    assert evaluate(policy, NavEnvConfig(scenario="empty-room"), episodes=4, seed=0).spl is None


def test_layout_kinds_name_building_families_rooms_and_built_ins():
    from simvehicle.world.building import family_of, generate_building, layout_kind
    from simvehicle.world.procedural import generate_room

    assert layout_kind(generate_building(5011)) == f"building/{family_of(5011)}"
    assert layout_kind(generate_room(seed=7)) == "procedural"
    assert layout_kind(scenario_of("paper-room")) == "paper-room"


def test_a_pool_of_several_layout_kinds_is_reported_per_kind():
    from simvehicle.world.building import family_of

    policy = Policy.load(default_bundle_path())
    # two buildings of two families, flown round-robin: 4 episodes each
    config = NavEnvConfig(scenario="procedural-building:5002-5003", max_episode_steps=60)
    res = evaluate(policy, config, episodes=8, seed=0, num_envs=8, spl=True)
    rows = res.to_json()["by_layout"]
    assert sorted(rows) == sorted(f"building/{family_of(s)}" for s in (5002, 5003))
    assert [r["episodes"] for r in rows.values()] == [4, 4]
    for name in ("goal", "collision", "timeout"):
        mean = sum(r[f"{name}_rate"] for r in rows.values()) / 2
        assert mean == pytest.approx(getattr(res, f"{name}_rate"))
    assert sum(r["spl"] for r in rows.values()) / 2 == pytest.approx(res.spl)
    motion = res.details["motion"]
    assert sorted(motion["by_layout"]) == sorted(rows)
    for shares in [motion, *motion["by_layout"].values()]:
        assert sum(shares[k] for k in ("moving", "turning_in_place", "standing")) == \
            pytest.approx(1.0)
    # one kind only: no breakdown
    assert evaluate(policy, NavEnvConfig(scenario="empty-room"), episodes=2, seed=0).by_layout == {}


def test_motion_shares_count_what_was_flown_after_the_shield():
    from training.evaluate import _MotionShares

    m = _MotionShares(3)
    asked = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1 / 6], [0.0, 0.0, 0.0]])
    m.count(asked, None, np.array([True, True, True]))  # move, turn, stand
    # the shield stops slot 0 (it turns in place), slot 1 is flown as asked, slot 2 backs
    # away sideways; slot 1 already ended is not counted
    over = np.array([[0.0, 0.0, 1 / 6], [np.nan] * 3, [0.0, -0.3, 0.0]])
    m.count(asked, over, np.array([True, False, True]))
    m.end(0, "a")
    m.end(1, "a")
    m.end(2, "b")
    out = m.summary()
    assert out["moving"] == pytest.approx(2 / 5) and out["turning_in_place"] == pytest.approx(2 / 5)
    assert out["standing"] == pytest.approx(1 / 5)
    assert out["by_layout"]["a"] == pytest.approx(
        {"moving": 1 / 3, "turning_in_place": 2 / 3, "standing": 0.0})
    assert out["by_layout"]["b"] == pytest.approx(
        {"moving": 0.5, "turning_in_place": 0.0, "standing": 0.5})


def test_the_per_kind_plot_pools_files_by_their_episodes(tmp_path):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "bench" / "plot_eval_by_layout.py"
    spec = importlib.util.spec_from_file_location("uavnav_bench_plot_eval_by_layout", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    row = {"collision_rate": 0.0, "timeout_rate": 0.0, "unreachable_rate": 0.0}
    a.write_text(json.dumps({"by_layout": {
        "building/rooms": {**row, "episodes": 30, "goal_rate": 1.0, "spl": 0.9},
        "building/hall": {**row, "episodes": 10, "goal_rate": 0.5, "spl": 0.4}}}))
    b.write_text(json.dumps({"by_layout": {
        "building/rooms": {**row, "episodes": 10, "goal_rate": 0.6, "spl": 0.5}}}))
    rows = mod.pooled([a, b])
    assert rows["building/rooms"]["episodes"] == 40
    assert rows["building/rooms"]["goal"] == pytest.approx((30 * 1.0 + 10 * 0.6) / 40)
    assert rows["building/rooms"]["spl"] == pytest.approx((30 * 0.9 + 10 * 0.5) / 40)
    png = tmp_path / "f.png"
    assert mod.main(["--out", str(png), f"alone={b}", f"planner={a},{b}"]) == 0
    assert png.stat().st_size > 1000
    one_kind = tmp_path / "c.json"
    one_kind.write_text("{}")
    with pytest.raises(SystemExit, match="no by_layout"):
        mod.pooled([one_kind])


def test_a_path_step_budget_grows_with_the_shortest_path_and_never_shrinks():
    """``step_budget="path"`` (uavnav eval's default): at least max_episode_steps, and the
    decisions the shortest collision-free path takes at budget_speed_m_s where that is more."""
    from training.envs.core import BatchedNavSim

    room = scenario_of("cross-wall")
    fixed = NavEnvConfig(scenario="cross-wall", max_episode_steps=40)
    path = NavEnvConfig(scenario="cross-wall", max_episode_steps=40, step_budget="path",
                        budget_speed_m_s=0.5)
    a, b = (5.0, 5.0), (25.0, 5.0)  # round the wall: about 39 m
    shortest = shortest_path_length_m(room, a, b)
    assert fixed.episode_steps(room, a, b) == 40
    assert path.episode_steps(room, a, b) == math.ceil(shortest / 0.5 / 0.5)  # 2 m per decision
    assert path.episode_steps(room, (5.0, 5.0), (6.0, 5.0)) == 40  # a short hop keeps the base
    # the simulator truncates each slot at its own budget (a hovering vehicle: action 0 is
    # the paper's slowest forward-and-turn; a zero setpoint row makes it hover)
    sim = BatchedNavSim(path, 2)
    sim.rng = np.random.default_rng(0)
    sim.reset_slots(np.arange(2))
    sim.place(0, a, 0.0, b)
    sim.place(1, (5.0, 5.0), 0.0, (6.5, 5.0))
    budgets = sim.step_budget.copy()
    assert budgets[0] > 40 and budgets[1] == 40
    hover = np.zeros((2, 3))
    ends = [None, None]
    for k in range(1, int(budgets.max()) + 1):
        out = sim.step(np.zeros(2, dtype=np.int64), setpoints=hover)
        for i in range(2):
            if out.truncated[i] and ends[i] is None:
                ends[i] = k
    assert ends == [int(budgets[0]), 40]
    with pytest.raises(ValueError, match="step_budget"):
        NavEnvConfig(step_budget="floor")


def test_uavnav_eval_derives_the_budget_from_the_floor_unless_told(capsys):
    """No --max-episode-steps: path budgets (at least the bundle's 300); with it: fixed."""
    from training.cli import main

    common = ["eval", "default", "--scenario", "cross-wall", "--episodes", "6", "--planner",
              "off", "--no-progress", "--json"]
    assert main(common) == 0
    budget = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["details"]["step_budget"]
    assert budget["mode"] == "path" and budget["base_steps"] == 300
    assert budget["budget_speed_m_s"] == 0.25 and budget["min_steps"] >= 300
    assert main([*common, "--max-episode-steps", "50"]) == 0
    budget = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["details"]["step_budget"]
    assert budget == {"mode": "fixed", "base_steps": 50, "budget_speed_m_s": None,
                      "min_steps": 50, "median_steps": 50.0, "max_steps": 50}
    assert main(common[:-1]) == 0
    assert "step budget (from the shortest path at 0.25 m/s, at least 300)" in \
        capsys.readouterr().out
