"""Route subgoals on the true map (training.envs.routes) and the route mode of the sim."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simvehicle.world import Scenario, load_scenario
from simvehicle.world.geometry import Box
from training.curriculum import Curriculum, Stage
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.routes import RouteConfig, RouteMap
from training.presets import get_preset
from training.spl import shortest_path_length_m

FORWARD = 2  # 1 m/s, yaw rate 0 (PAPER_ACTIONS: 5 * speed index + rate index)
STILL = 12  # 0 m/s, yaw rate 0


@pytest.fixture(scope="module")
def cross_wall() -> tuple[Scenario, RouteMap]:
    """30 x 30 m, a wall across at n = 15 with its only door at e = 22-24."""
    sc = load_scenario("cross-wall")
    return sc, RouteMap(sc)


def test_cost_to_go_follows_the_door_not_the_straight_line(cross_wall):
    sc, m = cross_wall
    a, b = np.array([10.0, 5.0]), np.array([20.0, 5.0])
    (k,) = m.prepare(b[None])
    cost = float(m.cost_to_go(np.array([k]), a[None])[0])
    shortest = shortest_path_length_m(sc, a, b)
    assert shortest is not None and shortest > 30.0  # round by the door, 10 m straight
    # the 8-connected grid is up to ~8 % long, the inflation near the door adds a little
    assert shortest <= cost <= 1.15 * shortest
    assert float(m.cost_to_go(np.array([k]), b[None])[0]) < 0.3  # at the goal: ~0


def test_a_goal_shut_off_from_the_vehicle_costs_inf():
    pocket = (Box(25.0, 22.0, 6.4, 0.4), Box(25.0, 28.0, 6.4, 0.4),
              Box(22.0, 25.0, 0.4, 6.4), Box(28.0, 25.0, 0.4, 6.4))
    sc = Scenario(name="pocket", boxes=pocket, points_ne=((5.0, 5.0), (10.0, 10.0)))
    m = RouteMap(sc)
    which = m.prepare(np.array([[25.0, 25.0], [10.0, 10.0]]))
    cost = m.cost_to_go(which, np.array([[5.0, 5.0], [5.0, 5.0]]))
    assert math.isinf(cost[0]) and math.isfinite(cost[1])


def test_subgoal_is_the_lookahead_point_in_the_open_and_the_goal_once_in_sight(cross_wall):
    _, m = cross_wall
    pos = np.array([[5.0, 5.0], [5.0, 5.0]])
    goals = np.array([[5.0, 25.0], [5.0, 8.0]])
    sub = m.subgoals(m.prepare(goals), pos, goals)
    # 4 m along the straight route (rays 7.5 degrees apart, samples every 0.2 m)
    assert np.hypot(*(sub[0] - [5.0, 9.0])) < 0.35
    assert np.allclose(sub[1], goals[1])  # 3 m away in sight: the goal itself


def test_subgoal_behind_a_wall_leads_towards_the_door(cross_wall):
    _, m = cross_wall
    pos, goal = np.array([[12.0, 10.0]]), np.array([[20.0, 10.0]])
    which = m.prepare(goal)
    sub = m.subgoals(which, pos, goal)[0]
    assert 3.5 <= np.hypot(*(sub - pos[0])) <= m.config.lookahead_m + 1e-9
    assert sub[1] > pos[0, 1] + 2.0 and sub[0] < 14.8  # east, towards e = 23, this side
    here, there = m.cost_to_go(np.r_[which, which], np.r_[pos, sub[None]])
    assert here - there > 3.0  # it gains along the route


def test_route_config_refuses_nonsense():
    with pytest.raises(ValueError, match="lookahead_m"):
        RouteConfig(lookahead_m=0.0)
    with pytest.raises(ValueError, match="subgoals"):
        NavEnvConfig(subgoals="planner")
    with pytest.raises(ValueError, match="subgoals"):
        Stage("s", "paper-room", iterations=1, subgoals="nav")


def _flown(subgoals: str, yaw_rad: float, steps: int = 8) -> tuple[BatchedNavSim, dict, list]:
    sim = BatchedNavSim(NavEnvConfig(scenario="cross-wall", subgoals=subgoals), 1)
    sim.seed(0)
    sim.place(0, (10.0, 5.0), yaw_rad, (20.0, 5.0))
    obs = [sim.observe()]
    total = {"progress_distance": 0.0}
    for _ in range(steps):
        out = sim.step(np.array([FORWARD]))
        obs.append(out.obs)
        total["progress_distance"] += float(out.terms["progress_distance"][0])
    return sim, total, obs


def test_route_mode_observes_the_subgoal_and_rewards_progress_along_the_route():
    # facing north: straight at the goal, into the wall; facing east: along the route
    _, goal_north, obs_goal = _flown("goal", 0.0)
    sim, route_north, obs_route = _flown("route", 0.0)
    _, route_east, _ = _flown("route", math.pi / 2)
    assert obs_goal[0][0, 1] * 30.0 == pytest.approx(10.0, abs=0.01)  # the goal, 10 m
    assert all(o[0, 1] * 30.0 <= sim.config.subgoal_lookahead_m + 1e-6 for o in obs_route)
    # the study's measure pays for closing the straight line into the wall; along the route
    # the same flight earns less than flying east towards the door
    # (8 steps from rest: about 2.6 m flown)
    assert goal_north["progress_distance"] > 100.0
    assert route_east["progress_distance"] > 100.0
    assert route_east["progress_distance"] > 2.0 * route_north["progress_distance"]
    assert goal_north["progress_distance"] > 2.0 * route_north["progress_distance"]
    # the progress term is 40 x the drop of the route's cost to go
    m = sim.routes.get(sim.scenarios[0])
    (k,) = m.prepare(np.array([[20.0, 5.0]]))
    start_cost = float(m.cost_to_go(np.array([k]), np.array([[10.0, 5.0]]))[0])
    now_cost = float(m.cost_to_go(np.array([k]), sim.true_pose()[0])[0])
    assert route_north["progress_distance"] == pytest.approx(40.0 * (start_cost - now_cost),
                                                             rel=1e-6)


def test_route_mode_episodes_still_end_at_the_goal():
    sim = BatchedNavSim(NavEnvConfig(scenario="cross-wall", subgoals="route"), 2)
    sim.seed(0)
    sim.place(0, (20.0, 5.5), 0.0, (20.0, 5.0))  # 0.5 m from the goal: reached
    sim.place(1, (10.0, 5.0), 0.0, (20.0, 5.0))
    sim.observe()
    out = sim.step(np.array([STILL, STILL]))
    assert out.goal.tolist() == [True, False] and out.terminated.tolist() == [True, False]
    # reset episodes draw route fields for their new goals
    sim.reset_slots(np.array([0, 1]))
    obs = sim.observe()
    assert (obs[:, 1] * 30.0 <= sim.config.subgoal_lookahead_m + 1e-6).all()
    assert np.isfinite(sim.prev_distance_m).all()


def test_set_scenario_switches_the_subgoal_mode():
    sim = BatchedNavSim(NavEnvConfig(scenario="paper-room"), 4)
    assert sim.routes is None
    sim.set_scenario("cross-wall", "route")
    assert sim.routes is not None and sim.config.subgoals == "route"
    sim.set_scenario("paper-room")  # the mode stays
    assert sim.config.subgoals == "route"
    sim.set_scenario("paper-room", "goal")
    assert sim.routes is None


def test_building_preset_trains_route_subgoals_on_seeds_evaluation_never_uses():
    preset = get_preset("building")
    last = preset.curriculum.stages[-1]
    assert last.subgoals == "route" and "procedural-building" in last.scenario
    spec = last.scenario
    lo, hi = (int(v) for v in spec.split("procedural-building:")[1].split(",")[0].split("-"))
    assert hi < 5000  # uavnav eval's buildings are 5000-5099
    # the first stages are the fast preset's (the bundled policy's curriculum)
    assert preset.curriculum.stages[:-1] == get_preset("fast").curriculum.stages
    # the stage mode survives a checkpoint's JSON
    again = Curriculum.from_json(preset.curriculum.to_json())
    assert again.stages[-1].subgoals == "route"


def test_trainers_without_route_simulation_refuse_route_stages():
    cur = Curriculum((Stage("b", "cross-wall", iterations=1, subgoals="route"),))
    with pytest.raises(ValueError, match="--mode fast --backend sb3"):
        cur.require_goal_subgoals("--mode mavlink")
    Curriculum((Stage("a", "paper-room", iterations=1),)).require_goal_subgoals("x")  # fine


def test_each_vehicle_can_have_its_own_lookahead(cross_wall):
    _, m = cross_wall
    pos = np.array([[5.0, 5.0], [5.0, 5.0]])
    goals = np.array([[5.0, 25.0], [5.0, 25.0]])
    sub = m.subgoals(m.prepare(goals), pos, goals, lookahead_m=np.array([2.0, 9.0]))
    assert np.hypot(*(sub[0] - [5.0, 7.0])) < 0.35  # its own 2 m
    assert np.hypot(*(sub[1] - [5.0, 9.0])) < 0.35  # never beyond the config's 4 m


def test_episodes_draw_their_lookahead_from_the_configured_range():
    cfg = NavEnvConfig(scenario="cross-wall", subgoals="route", subgoal_lookahead_min_m=1.0)
    sim = BatchedNavSim(cfg, 64)
    sim.seed(3)
    sim.reset_slots(np.arange(64))
    obs = sim.observe()
    look = sim.lookahead_m
    assert look.min() >= 1.0 and look.max() <= 4.0 and look.std() > 0.5
    assert (obs[:, 1] * 30.0 <= look + 1e-6).all()
    with pytest.raises(ValueError, match="subgoal_lookahead_min_m"):
        NavEnvConfig(subgoal_lookahead_min_m=5.0)


def test_a_trainer_stage_on_route_subgoals_trains_and_records_it(tmp_path):
    from dataclasses import replace

    import training.presets as presets
    from training.trainer import TrainConfig, Trainer

    cur = Curriculum((Stage("r", "cross-wall", iterations=2, subgoals="route"),))
    trainer = Trainer(TrainConfig(preset="building", seed=0, out_dir=str(tmp_path),
                                  curriculum=cur, progress=False, tensorboard=False))
    trainer.preset = replace(trainer.preset, ppo=replace(trainer.preset.ppo, num_envs=8,
                                                         n_steps=32, minibatch_size=64))
    seen: list[str] = []
    make = trainer._make_env

    def spy(scenario, seed, **kw):
        base, env = make(scenario, seed, **kw)
        seen.append(base.sim.config.subgoals)
        return base, env

    trainer._make_env = spy
    result = trainer.run()
    assert result["finished"] and seen == ["route"]
    import json

    spec = json.loads((tmp_path / "bundle" / "spec.json").read_text())
    assert spec["curriculum"]["stages"][0]["subgoals"] == "route"
    assert spec["training"]["subgoal_lookahead_m"] == list(presets.BUILDING_PRESET
                                                           .subgoal_lookahead_m)


def test_the_shipped_building_bundle_is_the_building_presets_local_controller():
    from autonomy.actions import PAPER_ACTIONS
    from autonomy.fly_cli import resolve_bundle
    from autonomy.observation import ObservationSpec
    from autonomy.policy import Policy
    from training.bundled import bundled_path

    path = bundled_path("building")
    assert resolve_bundle("building") == path
    policy = Policy.load(path, expect_observation=ObservationSpec(), expect_actions=PAPER_ACTIONS,
                         expect_decision_period_s=0.5)
    spec = policy.spec.raw
    assert spec["training"]["preset"] == "building"
    assert spec["curriculum"]["stages"][-1]["subgoals"] == "route"
    with pytest.raises(ValueError, match="bundled"):
        bundled_path("nope")
