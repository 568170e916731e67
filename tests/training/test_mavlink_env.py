"""The in-the-loop env and `uavnav eval --mode mavlink` against a real background simulator.

One simulator process (``training.simproc``, paper-room, speed factor 10, sim control on)
serves the whole module; each env connects to it over loopback UDP.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from autonomy.link import LinkError
from autonomy.policy import Policy
from training.bundled import default_bundle_path
from training.envs.config import NavEnvConfig
from training.envs.gym_env import IndoorNavEnv
from training.envs.mavlink_env import ENV_ID, MavlinkEnvConfig, MavlinkNavEnv, register, room_pool
from training.simproc import SimProcess, SimProcessConfig

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]
SPEED = 10.0


@pytest.fixture(scope="module")
def sim():
    with SimProcess(SimProcessConfig(scenario="paper-room", speed_factor=SPEED)) as proc:
        yield proc


@pytest.fixture()
def env(sim):
    e = MavlinkNavEnv(NavEnvConfig(scenario="paper-room"), MavlinkEnvConfig(url=sim.url))
    yield e
    e.close()


def test_spaces_match_the_fast_env(env):
    fast = IndoorNavEnv(scenario="paper-room")
    assert env.observation_space == fast.observation_space
    assert env.action_space == fast.action_space


def test_passes_check_env(env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # allow-list: none of gymnasium's checker warnings is expected
    assert [str(w.message) for w in caught if "gymnasium" in str(w.filename)] == []


def test_reset_places_vehicle_at_the_drawn_start_facing_the_drawn_yaw(env):
    obs, info = env.reset(seed=3, options={"start_index": 0, "goal_index": 8, "yaw_rad": 0.5})
    pts = env.rooms[0].scenario.points_ne_m
    assert np.allclose(info["start_ne_m"], pts[0]) and np.allclose(info["goal_ne_m"], pts[8])
    assert np.hypot(*(info["pos_ne_m"] - pts[0])) < 0.1
    # heading = wrap(bearing - yaw), scaled by pi, as the runtime builds it
    d = pts[8] - pts[0]
    want = (math.atan2(d[1], d[0]) - 0.5 + math.pi) % (2 * math.pi) - math.pi
    assert obs[0] * math.pi == pytest.approx(want, abs=0.05)
    assert obs[1] == pytest.approx(np.hypot(*d) / 30.0, abs=0.01)
    # same seed -> same episode draw (start, goal) as a fresh reset
    _, a = env.reset(seed=11)
    _, b = env.reset(seed=11)
    assert np.array_equal(a["start_ne_m"], b["start_ne_m"])
    assert np.array_equal(a["goal_ne_m"], b["goal_ne_m"])


def test_steps_follow_the_vehicle_clock(env):
    _, info = env.reset(seed=5)
    prev_t, prev_deadline = info["t_s"], info["t_s"]
    for _ in range(4):
        _, _, term, trunc, info = env.step(2)  # 1 m/s, no turn
        assert not trunc
        # a step returns only once the vehicle clock passed its deadline; deadlines advance
        # by one decision period, or restart one period after a late start
        assert info["t_s"] >= info["deadline_s"]
        if info["late"]:
            assert info["deadline_s"] >= prev_t + 0.5 - 1e-6
        else:
            assert info["deadline_s"] == pytest.approx(prev_deadline + 0.5)
        prev_t, prev_deadline = info["t_s"], info["deadline_s"]
        if term:
            break
    assert np.all(np.isfinite(info["pos_ne_m"]))


def test_bundled_policy_reaches_goals_in_the_loop(sim):
    # frozen between steps: at 10x a loaded machine would otherwise act on stale scans,
    # and this test is about the policy flying the env, not about the machine's speed.
    # The module's simulator has the PX4-like estimate error: the vehicle's clock stands
    # still while frozen, so the estimator sees one continuous flight
    _fly_three_episodes(sim)


def _fly_three_episodes(sim) -> None:
    env = MavlinkNavEnv(NavEnvConfig(scenario="paper-room"),
                        MavlinkEnvConfig(url=sim.url, pause_between_steps=True))
    policy = Policy.load(default_bundle_path())
    reasons = []
    try:
        for k in range(3):
            obs, _ = env.reset(seed=100 + k)
            while True:
                obs, reward, term, trunc, info = env.step(int(policy.act(obs)))
                if term or trunc:
                    break
            reasons.append(info["reason"])
            assert info["episode"]["l"] >= 1
            if info["reason"] == "goal":
                assert info["distance_m"] <= 1.0 and reward > 1000  # +2000 goal term
    finally:
        env.close()
    assert reasons.count("goal") >= 2, reasons


def test_crash_terminates_as_collision(env):
    # paper-room point 4 (27, 3) faces the south wall at yaw 0 (north) within 3 m
    pts = env.rooms[0].scenario.points_ne_m
    start = int(np.argmax(pts[:, 0]))
    env.reset(seed=0, options={"start_index": start, "goal_index": 0 if start else 1,
                               "yaw_rad": 0.0})
    for _ in range(30):
        _, reward, term, trunc, info = env.step(2)  # straight ahead at 1 m/s
        if term:
            break
    assert term and info["collision"] and info["reason"] == "collision"
    assert info["reward_terms"]["terminal"] == -500.0
    env.reset(seed=1)  # a crashed vehicle is placed hovering again


def test_lockstep_steps_fly_one_period_however_slow_the_agent(sim):
    import time

    env = MavlinkNavEnv(NavEnvConfig(scenario="paper-room"),
                        MavlinkEnvConfig(url=sim.url, pause_between_steps=True))
    try:
        pts = env.rooms[0].scenario.points_ne_m
        start = int(np.argmax(pts[:, 0]))  # (27, 3): 24 m of room to the south
        env.reset(seed=0, options={"start_index": start, "goal_index": 0, "yaw_rad": math.pi})

        def reported_ne():  # the simulator's own LOCAL_POSITION_NED, sent while frozen
            lp = env._link.latest("LOCAL_POSITION_NED")
            return np.array([lp.x, lp.y])

        scan_stamps: list[float] = []
        feed = env._feed

        def counting_feed(msg):
            if msg.get_type() == "OBSTACLE_DISTANCE":
                scan_stamps.append(msg.time_usec / 1e6)
            feed(msg)

        env._feed = counting_feed
        prev = reported_ne()
        moved = []
        for _ in range(6):
            time.sleep(0.3)  # an agent thinking for 3 simulated seconds at 10x
            _, _, term, trunc, info = env.step(2)  # 1 m/s straight ahead
            assert not (term or trunc) and not info["late"]
            moved.append(float(np.hypot(*(reported_ne() - prev))))
            prev = reported_ne()
            # the observation's scan is the one the run ended with, stamped at its end
            assert env._scan.t_s == pytest.approx(env._link.vehicle_time_s, abs=1e-3)
        # from rest the vehicle accelerates towards 1 m/s; a step covers at most 0.5 m
        # however long the agent took, where a free-running vehicle would fly 3 m. The
        # position report read after a step can be one report old, which moves a part of
        # one step into the next: bound single steps loosely and sums tightly
        assert max(moved) < 0.8 and sum(moved) < 6 * 0.5 + 0.1, moved
        # and it did fly (a frozen vehicle moves 0). From rest towards 1 m/s the last three
        # steps cover 0.75-0.8 m alone; full-suite runs on 2 loaded cores read 0.73 m
        # (0.21-0.27 m per step), so the bound is what "it flies" needs, not the physics
        assert sum(moved[-3:]) > 0.45, moved
        # scans trimmed to lockstep_scan_rate_hz (2 Hz: one per 0.5 s step), not 10 Hz
        assert 6 <= len(scan_stamps) <= 2 * 6 + 1, scan_stamps
    finally:
        env.close()


def test_lockstep_trims_the_scan_and_setpoint_streams():
    free = MavlinkEnvConfig(speed_factor=20.0)
    lockstep = MavlinkEnvConfig(speed_factor=20.0, pause_between_steps=True)
    assert free.stream_rate_hz == 100.0 and lockstep.stream_rate_hz == 25.0
    assert dict(free.requested_stream_rates())["OBSTACLE_DISTANCE"] == 10.0
    rates = lockstep.requested_stream_rates()
    assert dict(rates)["OBSTACLE_DISTANCE"] == 2.0
    assert [n for n, _ in rates].count("OBSTACLE_DISTANCE") == 1
    assert dict(rates)["ATTITUDE"] == dict(free.requested_stream_rates())["ATTITUDE"]
    from autonomy.navigation import NavigatorConfig

    planned = MavlinkEnvConfig(pause_between_steps=True, planner=NavigatorConfig())
    assert dict(planned.requested_stream_rates())["OBSTACLE_DISTANCE"] == 10.0  # the map
    kept = MavlinkEnvConfig(pause_between_steps=True, lockstep_scan_rate_hz=None)
    assert dict(kept.requested_stream_rates())["OBSTACLE_DISTANCE"] == 10.0
    with pytest.raises(ValueError, match="lockstep_scan_rate_hz"):
        MavlinkEnvConfig(lockstep_scan_rate_hz=0.0)


def test_shield_stops_before_the_wall(sim):
    from autonomy.safety import SafetyConfig

    # the braking shield looks a decision period (0.5 s) plus the braking ahead. Lockstep:
    # the shield's promise holds for decisions that come on time (docs/runtime.md), and a
    # free-running 10x simulator on a loaded machine makes late ones
    e = MavlinkNavEnv(NavEnvConfig(scenario="paper-room"),
                      MavlinkEnvConfig(url=sim.url, shield=SafetyConfig(),
                                       pause_between_steps=True))
    try:
        pts = e.rooms[0].scenario.points_ne_m
        start = int(np.argmax(pts[:, 0]))
        e.reset(seed=0, options={"start_index": start, "goal_index": 0 if start else 1,
                                 "yaw_rad": 0.0})
        stopped, nearest = 0, []
        for _ in range(20):  # the agent keeps asking for 1 m/s at the wall
            _, _, term, _, info = e.step(2)
            nearest.append(e._scan.sector_min_m(180.0))
            assert not (term and info["reason"] == "collision"), nearest
            if info["interventions"]:
                assert set(info["interventions"]) <= {"obstacle_slow", "obstacle_stop",
                                                      "obstacle_slide", "obstacle_backoff"}
                assert info["setpoint"][0] < 1.0
                stopped += 1
            if term:
                break
        assert stopped >= 1, "the shield never stopped the vehicle flying at a wall"
        # it braked in time and held the vehicle off the wall (PX4-like drift included)
        assert min(nearest) > 0.3 + 0.1, nearest
    finally:
        e.close()


def test_estimator_reinitialisation_next_to_a_wall_holds_and_backs_away(sim):
    """The vehicle's reported position jumps 2.5 m to a point 0.55 m from a wall (a
    relocalisation, as an EKF reset does): the estimator gates the jump, re-initialises and
    settles while the shield holds. A zero-velocity hold drifts with the simulator's PX4-like
    velocity error, with 0.25 m between the vehicle and the wall; the raw-scan shield backs
    it away instead. No collision."""
    from autonomy.safety import SafetyConfig
    from simvehicle.autopilot.simcontrol import USER_PLACE

    e = MavlinkNavEnv(NavEnvConfig(scenario="paper-room"),
                      MavlinkEnvConfig(url=sim.url, shield=SafetyConfig()))
    try:
        pts = e.rooms[0].scenario.points_ne_m
        start = int(np.argmax(pts[:, 0]))  # (27, 3): the north wall (n = 30) 3 m ahead
        e.reset(seed=0, options={"start_index": start, "goal_index": 0, "yaw_rad": 0.0})
        e._call(e._link.command_long(USER_PLACE, 29.45, 3.0, 0.0, 1.0, math.nan,
                                     what="place beside the wall"), 5.0)
        t_place = e._link.vehicle_time_s

        def nearest_m() -> float:
            # a first step that ends before any scan taken after the place arrived still
            # sees the old scan (3 m to the wall): it is not a range beside the wall
            return e._scan.sector_min_m(180.0) if e._scan.t_s > t_place else math.nan

        hover = 12  # the agent asks for no motion
        holds, backoffs, ranges = 0, 0, []
        for _ in range(10):  # through the hold (gating, re-init, 1 s settling), then 1 step
            _, _, term, _, info = e.step(hover)
            held = "estimator_unhealthy" in info["interventions"]
            holds += held
            backoffs += "hold_backoff" in info["interventions"]
            if not math.isnan(r := nearest_m()):
                ranges.append(r)
            assert not (term and info["reason"] == "collision"), ranges
            if holds and not held:
                break
        assert e.estimator.stats.resets >= 1, e.estimator.stats
        assert holds >= 2 and backoffs >= 1, (holds, backoffs, ranges)
        assert min(ranges) > 0.3 + 0.1, ranges  # vehicle radius 0.3 m: kept clear
        # no drift towards the wall through the hold; out towards the 0.7 m clearance
        assert min(ranges) >= ranges[0] - 0.03 and max(ranges) >= ranges[0] + 0.03, ranges
    finally:
        e.close()


def test_registered_with_gymnasium(sim):
    register()
    e = gym.make(ENV_ID, scenario="paper-room", url=sim.url)
    try:
        assert e.spec.nondeterministic
        obs, _ = e.reset(seed=0)
        assert obs in e.observation_space
    finally:
        e.close()


def test_refuses_a_simulator_without_sim_control():
    with SimProcess(SimProcessConfig(scenario="paper-room", sim_control=False)) as plain, \
            pytest.raises(LinkError, match="--sim-control"):
        MavlinkNavEnv(scenario="paper-room", url=plain.url)


def test_bad_settings_are_refused_before_connecting():
    with pytest.raises(TypeError, match="unknown IndoorNavMavlink settings"):
        MavlinkNavEnv(scenario="paper-room", spead_factor=3)
    with pytest.raises(ValueError, match="speed_factor"):
        MavlinkEnvConfig(speed_factor=0)
    assert [r.selector for r in room_pool("paper-room,procedural:4-5")][1:] == [(-1.0, 4.0),
                                                                                (-1.0, 5.0)]
