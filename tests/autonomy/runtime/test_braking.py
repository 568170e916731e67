"""The braking shield's model and guarantee, against the fitted vehicle dynamics.

The shield (autonomy.braking) predicts the vehicle's motion with its own copy of the response
model; the simulated vehicle (simvehicle.physics) is the fit to PX4 SIH. The tests check the
prediction against the physics, the geometry of the scan arcs, and — as a hypothesis
property — that the shielded closed loop never comes closer than the minimum distance to an
obstacle the scan has shown, whatever the policy asks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autonomy.braking import (
    BrakingConfig,
    ResponseState,
    ScanArcs,
    admissible_speeds,
    clearance_m,
    predict_paths,
)
from autonomy.safety import SafetyConfig
from simvehicle.physics.config import DynamicsConfig
from simvehicle.physics.dynamics import step_dynamics
from simvehicle.physics.state import VehicleState
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.fast_shield import FastShield
from training.evaluate import evaluate

FITTED = DynamicsConfig()


def _fly(state: VehicleState, forward_m_s: float, yaw_rate_rad_s: float, duration_s: float):
    sp = np.array([[forward_m_s, 0.0, 0.0, yaw_rate_rad_s]])
    track = []
    for _ in range(int(round(duration_s / 0.01))):
        state = step_dynamics(state, sp, 0.01, FITTED)
        track.append(state.pos_ned_m[0, :2].copy())
    return state, np.array(track)


@pytest.mark.parametrize("before_m_s, before_s", [(1.0, 5.0), (0.5, 5.0), (1.0, 0.5), (1.0, 1.5),
                                                  (0.0, 1.0)])
@pytest.mark.parametrize("candidate_m_s", [0.0, 0.5, 1.0])
def test_prediction_follows_the_fitted_dynamics(before_m_s, before_s, candidate_m_s):
    """From the physics' own controller state, a setpoint held 0.6 s then braking: the
    prediction's farthest forward travel is within 5 cm of the physics, and with the default
    margin it is never shorter (conservative)."""
    zero = np.zeros((1, 3))
    state, _ = _fly(VehicleState(zero, zero.copy(), zero.copy(), np.zeros(1), np.zeros(1)),
                    before_m_s, 0.0, before_s)
    start = state.pos_ned_m[0, :2].copy()
    state, hold = _fly(state, candidate_m_s, 0.0, 0.6)
    _, brake = _fly(state, 0.0, 0.0, 3.0)
    physics = float((np.r_[hold, brake] - start)[:, 0].max())
    # yaw 0: the body frame is the NE frame
    zero_state, _ = _fly(VehicleState(zero, zero.copy(), zero.copy(), np.zeros(1), np.zeros(1)),
                         before_m_s, 0.0, before_s)
    response = ResponseState(zero_state.vel_ned_m_s[:, :2], zero_state.thrust_acc_ne_m_s2,
                             zero_state.vel_int_ne_m_s2, np.zeros((1, 2)))
    exact = BrakingConfig(response_margin=1.0)
    predicted = float(predict_paths(np.array([[candidate_m_s]]), np.zeros(1), response,
                                    exact)[0, 0, :, 0].max())
    assert predicted == pytest.approx(physics, abs=0.05)
    margin = float(predict_paths(np.array([[candidate_m_s]]), np.zeros(1), response,
                                 BrakingConfig())[0, 0, :, 0].max())
    assert margin >= physics - 0.005


def test_arcs_seen_from_where_the_vehicle_is_now():
    cfg = BrakingConfig()
    d = np.full(72, 1001, dtype=np.uint16)
    d[0] = 200  # 2 m straight ahead
    arcs = ScanArcs.from_scans(d[None], 5.0, 0.0, 1000.0, cfg)
    ahead = np.flatnonzero(np.isfinite(arcs.range_m[0]))
    assert ahead.tolist() == [0] and arcs.range_m[0, 0] == pytest.approx(2.0)
    moved = arcs.moved(np.array([0.5]), np.array([0.0]), np.array([0.0]))
    assert moved.range_m[0, 0] == pytest.approx(1.5)
    assert moved.half_width_rad[0, 0] == pytest.approx(math.radians(2.5) * 2.0 / 1.5)
    turned = arcs.moved(np.array([0.0]), np.array([0.0]), np.array([math.pi / 2]))
    # the vehicle turned 90 deg clockwise: the obstacle is now on its left (270 deg)
    assert turned.bearing_rad[0, 0] == pytest.approx(1.5 * math.pi)
    # a point 0.4 m in front of the arc is 1.6 m from it; one beside the arc's end, farther
    pts = np.array([[[[0.4, 0.0]], [[0.0, 1.0]]]])  # (1, 2 candidates, 1 point, 2)
    got = clearance_m(pts, arcs)[0]
    assert got[0] == pytest.approx(1.6)
    end = np.array([2.0 * math.cos(math.radians(2.5)), 2.0 * math.sin(math.radians(2.5))])
    assert got[1] == pytest.approx(float(np.hypot(*(end - [0.0, 1.0]))))
    # the second row of a batch is independent: no arcs -> inf
    both = ScanArcs.from_scans(np.stack([d, np.full(72, 1001, dtype=np.uint16)]), 5.0, 0.0,
                               1000.0, cfg)
    assert np.isinf(clearance_m(np.zeros((2, 1, 1, 2)), both)[1, 0])


def test_a_batch_gives_each_vehicle_its_own_verdict():
    cfg = BrakingConfig()
    d = np.full((3, 72), 1001, dtype=np.uint16)
    d[0, 0] = 400
    d[1, 0] = 60
    arcs = ScanArcs.from_scans(d, 5.0, 0.0, 1000.0, cfg)
    state = ResponseState.steady(np.zeros((3, 2)), np.zeros((3, 2)), cfg)
    v = admissible_speeds(np.ones(3), np.zeros(3), arcs, state, cfg)
    assert v.forward_m_s[0] == 1.0 and v.forward_m_s[2] == 1.0  # far, nothing
    assert v.forward_m_s[1] < 1.0 and v.limited_by == ["", "obstacle", ""]


CFG = NavEnvConfig(scenario="pillar-forest")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(start=st.integers(0, 15), yaw=st.floats(-math.pi, math.pi),
       actions=st.lists(st.integers(0, 14), min_size=30, max_size=30))
def test_shielded_loop_never_comes_closer_than_the_minimum_distance(start, yaw, actions):
    """Any start point and heading, any action sequence: with the shield, the vehicle (the
    fitted dynamics) keeps min_distance_m from every obstacle point its scan has shown."""
    sim = BatchedNavSim(CFG, 1)
    sim.seed(0)
    sim.reset_slots(np.arange(1))
    pts = sim.groups[0][0].points_ne_m
    sim.place(0, tuple(pts[start]), yaw, tuple(pts[(start + 5) % len(pts)]))
    safety = SafetyConfig()
    guard = FastShield(safety, sim, seed=0)
    seen: list[np.ndarray] = []
    min_d = safety.min_distance_m
    for a in actions:
        pos, yaw_now = sim.true_pose()
        acts, setpoints, _ = guard.filter(np.array([a]), np.array([True]))
        d = guard._scan_cm[0][:36].astype(np.float64)  # 36 beams, 10 deg apart
        hit = d <= 1000.0
        ang = yaw_now[0] + np.radians(10.0 * np.arange(36))[hit]
        r = d[hit] / 100.0
        seen.append(pos[0] + r[:, None] * np.column_stack([np.cos(ang), np.sin(ang)]))
        out = sim.step(acts, setpoints)
        now, _ = sim.true_pose()
        known = np.concatenate(seen) if seen else np.zeros((0, 2))
        if known.size:
            nearest = float(np.hypot(*(known - now[0]).T).min())
            assert nearest >= min_d - 0.05, (nearest, a)
        assert not out.collision[0]
        if out.terminated[0] or out.truncated[0]:
            break


def test_fast_eval_pillar_forest_collides_without_the_shield_and_not_with_it():
    from autonomy.policy import Policy
    from training.bundled import default_bundle_path

    policy = Policy.load(default_bundle_path())
    off = evaluate(policy, CFG, episodes=30, seed=3, num_envs=30)
    on = evaluate(policy, CFG, episodes=30, seed=3, num_envs=30, shield=SafetyConfig(),
                  scan_drop_pct=10.0)
    assert off.collision_rate > 0.0
    assert on.collision_rate == 0.0 and on.goal_rate >= off.goal_rate - 0.05
