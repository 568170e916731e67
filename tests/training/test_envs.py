"""Environment checks: gymnasium and SB3 checkers, seeding, pickling, autoreset semantics."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import VecEnv

import training  # noqa: F401  (registers the id)
from training.envs import ENV_ID, IndoorNavEnv, IndoorNavVectorEnv, NavEnvConfig
from training.envs.sb3_vec import IndoorNavVecEnv


def _rollout_single(env, seed, steps=80):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(int(rng.integers(15)))
        trace.append(np.r_[obs, r, term, trunc])
        if term or trunc:
            obs, _ = env.reset()
            trace.append(obs)
    return np.concatenate(trace)


def test_gymnasium_check_env_passes():
    env = gym.make(ENV_ID, scenario="paper-room").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        gym_check_env(env, skip_render_check=True)


def test_sb3_check_env_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(IndoorNavEnv(scenario="paper-room"), warn=True)


def test_vector_entry_point_and_gymnasium_vector_api():
    venv = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                        scenario="paper-room")
    assert isinstance(venv.unwrapped, IndoorNavVectorEnv)
    obs, _ = venv.reset(seed=3)
    assert obs.shape == (4, 38)
    assert venv.observation_space.contains(obs)
    seen_final = False
    for _ in range(120):
        obs, r, term, trunc, info = venv.step(np.full(4, 2))  # full speed, no turn
        assert venv.observation_space.contains(obs)
        if (term | trunc).any():
            assert info["_final_obs"][term | trunc].all()
            seen_final = True
    assert seen_final


def test_same_seed_same_rollout_and_different_seed_differs():
    a = _rollout_single(IndoorNavEnv(scenario="paper-room"), seed=11)
    b = _rollout_single(IndoorNavEnv(scenario="paper-room"), seed=11)
    c = _rollout_single(IndoorNavEnv(scenario="paper-room"), seed=12)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_noise_is_seeded_too():
    from simvehicle.disturbance import DisturbanceConfig

    cfg = dict(scenario="paper-room", lidar_noise_std_m=0.05,
               disturbance=DisturbanceConfig(pos_noise_std_m=0.1, wind_gust_std_m_s=0.3))
    a = _rollout_single(IndoorNavEnv(**cfg), seed=5, steps=40)
    b = _rollout_single(IndoorNavEnv(**cfg), seed=5, steps=40)
    np.testing.assert_array_equal(a, b)


def test_pickling_round_trip_continues_identically():
    env = IndoorNavEnv(scenario="paper-room")
    env.reset(seed=4)
    env.step(0)
    clone = pickle.loads(pickle.dumps(env))
    for a in (2, 7, 12, 0, 4):
        x, y = env.step(a), clone.step(a)
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4]


def test_sb3_vecenv_terminal_observation_and_truncation():
    cfg = NavEnvConfig(scenario="empty-room", max_episode_steps=6)
    venv = IndoorNavVecEnv(cfg, num_envs=8, seed=0)
    assert isinstance(venv, VecEnv)
    venv.reset()
    for step in range(6):
        venv.step_async(np.full(8, 12))  # hover in place (speed 0, no turn)
        obs2, rewards, dones, infos = venv.step_wait()
        if step < 5:
            assert not dones.any()
    # all eight time out together after 6 steps: truncated, not failed
    assert dones.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["reason"] == "timeout" and info["timeout"]
        assert info["terminal_observation"].shape == (38,)
        assert info["episode"]["l"] == 6
    # the returned observations are of the new episodes, not the terminal ones
    assert not np.array_equal(obs2, np.stack([i["terminal_observation"] for i in infos]))


def test_collision_terminates_and_is_not_truncation():
    venv = IndoorNavVecEnv(NavEnvConfig(scenario="paper-room"), num_envs=32, seed=1)
    venv.reset()
    reasons = []
    for _ in range(200):
        venv.step_async(np.full(32, 2))  # 1 m/s straight ahead until something happens
        _, rewards, dones, infos = venv.step_wait()
        for i in np.flatnonzero(dones):
            reasons.append(infos[i]["reason"])
            if infos[i]["reason"] == "collision":
                assert infos[i]["TimeLimit.truncated"] is False
                assert infos[i]["reward_terms"]["terminal"] == -500.0
                assert rewards[i] < -400
            if infos[i]["reason"] == "goal":
                assert infos[i]["reward_terms"]["terminal"] == 2000.0
    assert "collision" in reasons


def test_reward_terms_sum_to_reward():
    env = IndoorNavEnv(scenario="empty-room", reward_model=1)
    env.reset(seed=0)
    for a in range(15):
        _, r, _, _, info = env.step(a)
        assert r == pytest.approx(sum(info["reward_terms"].values()), rel=1e-6)


def test_starts_and_goals_are_distinct_candidate_points():
    env = IndoorNavEnv(scenario="paper-room")
    pts = {tuple(p) for p in env.sim.scenarios[0].points_ne_m}
    for seed in range(30):
        _, info = env.reset(seed=seed)
        s, g = tuple(info["start_ne_m"]), tuple(info["goal_ne_m"])
        assert s in pts and g in pts and s != g


def test_procedural_pool_assigns_rooms_round_robin():
    venv = IndoorNavVecEnv(NavEnvConfig(scenario="procedural:0-3"), num_envs=8, seed=0)
    assert len(venv.sim.groups) == 4
    assert list(venv.sim.slot_room) == [0, 1, 2, 3, 0, 1, 2, 3]
    venv.reset()
    venv.step_async(np.zeros(8, dtype=int))
    venv.step_wait()


def test_large_pool_rotates_windows_and_keeps_the_fixed_room():
    venv = IndoorNavVecEnv(NavEnvConfig(scenario="paper-room*8,procedural:0-7", max_rooms=4),
                           num_envs=16, seed=0)
    sim = venv.sim
    assert sim.rotates_rooms
    seen = set()
    for _ in range(4):
        names = [sc.name for sc in sim.scenarios]
        assert names[0] == "paper-room" and len(names) == 3  # paper-room + 2 generated
        assert (sim.slot_room == 0).sum() == 8  # half of the slots fly paper-room
        seen.update(names[1:])
        sim.rotate_rooms()
        venv.reset()
    assert seen == {f"procedural-{k}" for k in range(8)}


def test_bad_settings_are_explained():
    with pytest.raises(TypeError, match="unknown IndoorNav settings"):
        IndoorNavEnv(scenaro="paper-room")
    with pytest.raises(ValueError, match="reward_model"):
        NavEnvConfig(reward_model=3)


def test_building_specs_parse_to_tagged_seeds_beside_rooms():
    from simvehicle.world import ScenarioError
    from training.envs.scenarios import BuildingSeed, parse_spec, resolve_scenarios, scenario_of

    assert parse_spec("procedural-building:3-5") == (BuildingSeed(3), BuildingSeed(4),
                                                    BuildingSeed(5))
    assert parse_spec("paper-room,procedural:2,procedural-building:2*2") == (
        "paper-room", 2, BuildingSeed(2), BuildingSeed(2))
    assert scenario_of(BuildingSeed(2)).name == "building-2"
    assert scenario_of(2).name == "procedural-2"  # an int is still a procedural room
    assert [s.name for s in resolve_scenarios("procedural-building:0-1")] == ["building-0",
                                                                              "building-1"]
    for bad in ("procedural-building:x", "procedural-building:5-3", "procedural-building:-1"):
        with pytest.raises(ScenarioError, match="procedural-building"):
            parse_spec(bad)


def test_building_pool_runs_in_the_fast_env_and_selects_over_sim_control():
    from training.envs.mavlink_env import room_pool

    rooms = room_pool("procedural:4,procedural-building:7")
    assert [r.selector for r in rooms] == [(-1.0, 4.0), (-2.0, 7.0)]
    assert rooms[1].spec == "procedural-building:7"
    venv = IndoorNavVecEnv(NavEnvConfig(scenario="procedural-building:0-1"), num_envs=2, seed=0)
    venv.reset()
    obs, _, _, _ = venv.step(np.zeros(2, dtype=np.int64))
    assert np.isfinite(obs).all()
    venv.close()


def test_rooms_without_a_live_slot_stand_still_and_the_others_fly_as_before():
    from training.envs.core import BatchedNavSim

    def run(live):
        cfg = NavEnvConfig(scenario="procedural-building:5000-5001", max_rooms=2)
        sim = BatchedNavSim(cfg, 4)
        sim.seed(1)
        sim.reset_slots(np.arange(4))
        sim.observe()
        sim.live_slots = live
        rng = np.random.default_rng(0)
        trail, scans = [], []
        for _ in range(6):
            sim.step(rng.integers(0, 15, size=4))
            trail.append(sim.true_pose()[0].copy())
            scans.append(sim.last_scan[0].copy())
        return sim, np.array(trail), np.array(scans)

    sim, trail, scans = run(None)
    live = sim.slot_room == 0
    _, trail2, scans2 = run(live)
    np.testing.assert_array_equal(trail2[:, live], trail[:, live])  # flown as before
    np.testing.assert_array_equal(scans2[:, live], scans[:, live])
    assert (trail2[:, ~live] == trail2[0, ~live]).all()  # the other room stands still...
    assert (scans2[:, ~live] == scans2[0, ~live]).all()  # ...and is not scanned again
    assert not (trail[:, ~live] == trail[0, ~live]).all()  # (without: it flies)


def _holonomic_action(forward_m_s: float, right_m_s: float) -> int:
    """The holonomic table's index of (forward, right) without yaw."""
    from autonomy.actions import HOLONOMIC_ACTIONS

    t = HOLONOMIC_ACTIONS.frd_table
    hits = np.flatnonzero(np.isclose(t[:, 0], forward_m_s, atol=1e-9)
                          & np.isclose(t[:, 1], right_m_s, atol=1e-9) & (t[:, 2] == 0.0))
    assert hits.size == 1
    return int(hits[0])


def test_the_shield_in_the_loop_keeps_a_charging_vehicle_off_the_walls():
    """Without the shield, flying 2 m/s straight ahead (the holonomic table) ends in walls;
    with ``shield=True`` the same actions are cut, nobody collides, the interventions are
    counted, and the reward's speed is the setpoint flown (a stop earns no +5 v)."""
    from autonomy.actions import HOLONOMIC_ACTIONS

    forward_2 = _holonomic_action(2.0, 0.0)
    assert tuple(HOLONOMIC_ACTIONS.frd_table[forward_2]) == (2.0, 0.0, 0.0)
    outcome = {}
    for shield in (False, True):
        venv = IndoorNavVecEnv(NavEnvConfig(scenario="paper-room", actions=HOLONOMIC_ACTIONS,
                                            shield=shield), num_envs=16, seed=3)
        venv.reset()
        reasons, heading_terms = [], []
        for _ in range(40):
            venv.step_async(np.full(16, forward_2))
            _, _, _, infos = venv.step_wait()
            reasons += [i["reason"] for i in infos if "reason" in i]
            heading_terms += [i["reward_terms"]["progress_heading"] for i in infos]
        outcome[shield] = (reasons.count("collision"), venv.interventions, heading_terms)
    assert outcome[False][0] >= 8 and outcome[False][1] == {}
    collisions, interventions, heading_terms = outcome[True]
    assert collisions == 0
    assert interventions.get("obstacle_stop", 0) + interventions.get("obstacle_slow", 0) > 0
    # aligned at 2 m/s asked earns +10; a stopped or cut setpoint earns less
    assert min(heading_terms) < 10.0 - 1e-9


def test_the_velocity_observation_reads_the_body_frame_velocity():
    from autonomy.actions import HOLONOMIC_ACTIONS

    right_1 = _holonomic_action(0.0, 1.0)
    venv = IndoorNavVecEnv(NavEnvConfig(scenario="empty-room", actions=HOLONOMIC_ACTIONS,
                                        observation_version=2), num_envs=4, seed=2)
    obs = venv.reset()
    assert obs.shape == (4, 40) and venv.observation_space.shape == (40,)
    np.testing.assert_allclose(obs[:, 38:], 0.0, atol=1e-6)  # at rest
    right = []
    for _ in range(6):  # 3 s sideways at 1 m/s (the PX4 fit's lag: ~0.8 m/s by then)
        venv.step_async(np.full(4, right_1))
        obs, _, dones, _ = venv.step_wait()
        assert not dones.any()
        assert np.all(np.abs(obs[:, 38]) < 0.02)  # nothing forward
        right.append(obs[:, 39])
    right = np.array(right)
    assert np.all(np.diff(right, axis=0) > 0)  # speeding up to the right
    assert np.all((right[-1] > 0.35) & (right[-1] <= 0.5))  # 0.7-1 m/s / 2 m/s
