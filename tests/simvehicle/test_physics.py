"""Batched multicopter physics: response, frames, collisions, determinism, PX4 fit."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simvehicle.disturbance import DisturbanceConfig, initial_gusts, next_gusts
from simvehicle.physics import (
    SETPOINT_FIELDS,
    BatchedMulticopter,
    DynamicsConfig,
    DynamicsParams,
    VehicleState,
    step_dynamics,
    step_with_collisions,
)
from simvehicle.world.geometry import Box, Cylinder, Geometry

RECORDING = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "px4-sih-response-seed1.csv"
)
ALT_M = -1.5
# A pure first-order lag: no integral, no drag, limits far away.
LAG = DynamicsConfig(
    tau_xy_s=0.5,
    ki_xy_1_s2=0.0,
    drag_xy_1_s=0.0,
    acc_max_xy_m_s2=1e3,
    jerk_max_xy_m_s3=1e6,
    max_substep_s=0.005,
)
HOLD = settings(derandomize=True, max_examples=40, deadline=None)


def hovering(n: int, yaw_rad: float = 0.0, pos_ne=(10.0, 10.0)) -> VehicleState:
    s = VehicleState.zeros(n)
    s.pos_ned_m[:] = (pos_ne[0], pos_ne[1], ALT_M)
    s.yaw_rad[:] = yaw_rad
    return s


def fly(state, setpoint, seconds, config=DynamicsConfig(), dt_s=0.05):
    """Step under a constant setpoint; return the final state and the speed history."""
    sp = np.tile(np.asarray(setpoint, dtype=float), (state.num_vehicles, 1))
    speeds = []
    for _ in range(int(round(seconds / dt_s))):
        state = step_dynamics(state, sp, dt_s, config)
        speeds.append(np.hypot(state.vel_ned_m_s[:, 0], state.vel_ned_m_s[:, 1]))
    return state, np.array(speeds)


# ---------------------------------------------------------------- step responses


def test_setpoint_fields_order():
    assert SETPOINT_FIELDS == ("vx_fwd_m_s", "vy_right_m_s", "vz_down_m_s", "yaw_rate_rad_s")


def test_first_order_limit_reaches_63_percent_at_tau():
    dt = 0.01
    _, speed = fly(hovering(1), (1.0, 0, 0, 0), 5 * LAG.tau_xy_s, LAG, dt)
    t = np.arange(1, speed.shape[0] + 1) * dt
    at_tau = float(np.interp(LAG.tau_xy_s, t, speed[:, 0]))
    assert at_tau == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    assert speed[-1, 0] == pytest.approx(1.0 - math.exp(-5.0), abs=0.01)


def test_default_step_response_shape_and_final_value():
    dt = 0.05
    _, speed = fly(hovering(1), (1.0, 0, 0, 0), 40.0, dt_s=dt)
    t = np.arange(1, speed.shape[0] + 1) * dt
    t63 = t[np.argmax(speed[:, 0] >= 1.0 - math.exp(-1.0))]
    # The PX4 SIH recording crosses 63 % about 1.1 s after a 1 m/s step.
    assert 0.8 <= t63 <= 1.5
    # Integral action removes the drag's steady-state error.
    assert speed[-1, 0] == pytest.approx(1.0, abs=0.01)
    assert speed.max() < 1.05


def test_acceleration_and_jerk_limits_respected():
    cfg = DynamicsConfig(acc_max_xy_m_s2=0.5, drag_xy_1_s=0.0, jerk_max_xy_m_s3=2.0)
    state = hovering(1)
    sp = np.array([[5.0, 0.0, 0.0, 0.0]])
    dt = 0.05
    prev_v, prev_thr = state.vel_ned_m_s.copy(), state.thrust_acc_ne_m_s2.copy()
    for _ in range(100):
        state = step_dynamics(state, sp, dt, cfg)
        dv = np.linalg.norm(state.vel_ned_m_s[0, :2] - prev_v[0, :2]) / dt
        dthr = np.linalg.norm(state.thrust_acc_ne_m_s2[0] - prev_thr[0]) / dt
        assert dv <= cfg.acc_max_xy_m_s2 + 1e-9
        assert dthr <= cfg.jerk_max_xy_m_s3 + 1e-9
        assert np.linalg.norm(state.thrust_acc_ne_m_s2[0]) <= cfg.acc_max_xy_m_s2 + 1e-9
        prev_v, prev_thr = state.vel_ned_m_s.copy(), state.thrust_acc_ne_m_s2.copy()
    assert np.linalg.norm(state.thrust_acc_ne_m_s2[0]) == pytest.approx(0.5, abs=1e-9)


def test_horizontal_speed_setpoint_is_clipped():
    cfg = DynamicsConfig(vel_max_xy_m_s=2.0)
    _, speed = fly(hovering(1), (30.0, 0, 0, 0), 40.0, cfg)
    assert speed[-1, 0] == pytest.approx(2.0, abs=0.03)


def test_substep_length_barely_changes_the_response():
    fine = dataclasses.replace(DynamicsConfig(), max_substep_s=0.002)
    sp = (1.0, 0.0, 0.0, 2.0 / 12.0)
    _, coarse_speed = fly(hovering(1), sp, 10.0, dt_s=0.1)
    _, fine_speed = fly(hovering(1), sp, 10.0, fine, dt_s=0.1)
    assert np.max(np.abs(coarse_speed - fine_speed)) < 0.01  # 1 % of the setpoint


# ---------------------------------------------------------------- frames and signs


@pytest.mark.parametrize(
    ("yaw_deg", "setpoint", "direction_ne"),
    [
        (90.0, (1.0, 0.0), (0.0, 1.0)),  # facing east, forward -> east
        (0.0, (0.0, 1.0), (0.0, 1.0)),  # facing north, right -> east
        (180.0, (1.0, 0.0), (-1.0, 0.0)),  # facing south, forward -> south
        (-90.0, (0.0, 1.0), (1.0, 0.0)),  # facing west, right -> north
    ],
)
def test_body_velocity_is_rotated_by_yaw(yaw_deg, setpoint, direction_ne):
    start = hovering(1, math.radians(yaw_deg))
    end, _ = fly(start, (setpoint[0], setpoint[1], 0.0, 0.0), 10.0)
    moved = end.pos_ned_m[0, :2] - start.pos_ned_m[0, :2]
    assert np.linalg.norm(moved) > 5.0
    np.testing.assert_allclose(moved / np.linalg.norm(moved), direction_ne, atol=1e-9)


def test_positive_yaw_rate_turns_clockwise():
    start = hovering(1)
    end, _ = fly(start, (1.0, 0.0, 0.0, 2.0 / 12.0), 6.0)
    assert end.yaw_rad[0] > 0.5  # yaw grows: clockwise seen from above
    assert end.yaw_rate_rad_s[0] == pytest.approx(2.0 / 12.0, abs=1e-3)
    # Flying north and turning clockwise curves towards the east (right).
    assert end.pos_ned_m[0, 1] - start.pos_ned_m[0, 1] > 0.3


@HOLD
@given(
    yaw0=st.floats(-math.pi, math.pi - 1e-9),
    rate=st.floats(-3.0, 3.0),
    dt=st.floats(0.01, 2.0),
)
def test_yaw_stays_wrapped(yaw0, rate, dt):
    end = step_dynamics(hovering(1, yaw0), np.array([[0.0, 0.0, 0.0, rate]]), dt, DynamicsConfig())
    assert -math.pi <= end.yaw_rad[0] < math.pi


def test_ground_clamps_z_and_vertical_speed():
    state = hovering(1)
    state.pos_ned_m[0, 2] = -0.1
    for _ in range(60):
        state = step_dynamics(state, np.array([[0.0, 0.0, 1.5, 0.0]]), 0.05, DynamicsConfig())
        assert state.pos_ned_m[0, 2] <= 0.0
    assert state.pos_ned_m[0, 2] == 0.0
    assert state.vel_ned_m_s[0, 2] == 0.0
    # Climbing from the ground works and follows the climb-rate limit.
    state, _ = fly(state, (0.0, 0.0, -5.0, 0.0), 3.0)
    assert state.vel_ned_m_s[0, 2] == pytest.approx(-DynamicsConfig().vel_max_up_m_s, abs=1e-3)


# ---------------------------------------------------------------- batching and determinism


def mixed_batch(n: int, seed: int) -> tuple[VehicleState, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = VehicleState.zeros(n)
    s.pos_ned_m[:] = np.column_stack(
        [rng.uniform(5, 25, n), rng.uniform(5, 25, n), np.full(n, ALT_M)]
    )
    s.yaw_rad[:] = rng.uniform(-math.pi, math.pi, n)
    s.vel_ned_m_s[:, :2] = rng.uniform(-1, 1, (n, 2))
    sp = np.column_stack(
        [
            rng.choice([0.0, 0.5, 1.0], n),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(-0.5, 0.5, n),
            rng.choice([-2 / 12, -1 / 12, 0.0, 1 / 12, 2 / 12], n),
        ]
    )
    return s, sp


def test_batch_equals_separate_runs():
    batch, sp = mixed_batch(6, seed=3)
    singles = [batch.select([i]) for i in range(6)]
    for _ in range(40):
        batch = step_dynamics(batch, sp, 0.05, DynamicsConfig())
        singles = [
            step_dynamics(s, sp[i : i + 1], 0.05, DynamicsConfig()) for i, s in enumerate(singles)
        ]
    for i, s in enumerate(singles):
        np.testing.assert_allclose(batch.pos_ned_m[i], s.pos_ned_m[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.vel_ned_m_s[i], s.vel_ned_m_s[0], rtol=0, atol=1e-12)
        assert batch.yaw_rad[i] == pytest.approx(s.yaw_rad[0], abs=1e-12)


def test_per_vehicle_parameters_equal_separate_runs():
    slow = DynamicsConfig(tau_xy_s=1.5, tau_yaw_s=1.0)
    fast = DynamicsConfig()
    params = DynamicsParams.from_configs([slow, fast])
    state = hovering(2)
    both, _ = fly(state, (1.0, 0.0, 0.0, 0.1), 3.0, params)
    alone_slow, _ = fly(state.select([0]), (1.0, 0.0, 0.0, 0.1), 3.0, slow)
    alone_fast, _ = fly(state.select([1]), (1.0, 0.0, 0.0, 0.1), 3.0, fast)
    np.testing.assert_allclose(both.vel_ned_m_s[0], alone_slow.vel_ned_m_s[0], atol=1e-12)
    np.testing.assert_allclose(both.vel_ned_m_s[1], alone_fast.vel_ned_m_s[0], atol=1e-12)
    assert not np.allclose(both.vel_ned_m_s[0], both.vel_ned_m_s[1])


def noisy_sim(seed: int) -> BatchedMulticopter:
    dist = DisturbanceConfig(
        pos_noise_std_m=0.05,
        vel_noise_std_m_s=0.05,
        yaw_noise_std_rad=0.01,
        yaw_rate_noise_std_rad_s=0.01,
        wind_gust_std_m_s=0.3,
        wind_gust_tau_s=1.0,
    )
    sim = BatchedMulticopter(4, disturbance=dist, rng=np.random.default_rng(seed))
    sim.reset(np.arange(4), np.array([10.0, 10.0, ALT_M]), 0.3)
    return sim


def rollout(sim: BatchedMulticopter) -> list[np.ndarray]:
    _, sp = mixed_batch(4, seed=1)
    out = []
    for _ in range(30):
        sim.step(sp, 0.05)
        m = sim.measured()
        out += [sim.state.pos_ned_m.copy(), m.pos_ned_m, m.vel_ned_m_s, m.yaw_rad]
    return out


def test_same_seed_same_rollout_with_noise_and_gusts():
    a, b, c = rollout(noisy_sim(7)), rollout(noisy_sim(7)), rollout(noisy_sim(8))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, z) for x, z in zip(a, c, strict=True))


def test_gusts_push_vehicles_and_noise_only_touches_measurements():
    sim = noisy_sim(5)
    for _ in range(40):
        sim.step(np.zeros((4, 4)), 0.05)
    assert np.all(np.hypot(sim.state.vel_ned_m_s[:, 0], sim.state.vel_ned_m_s[:, 1]) > 1e-4)
    truth = sim.state.copy()
    m = sim.measured()
    np.testing.assert_array_equal(sim.state.pos_ned_m, truth.pos_ned_m)
    assert np.all(m.pos_ned_m != truth.pos_ned_m)
    assert np.all((-math.pi <= m.yaw_rad) & (m.yaw_rad < math.pi))


def test_disturbances_off_by_default():
    sim = BatchedMulticopter(3, rng=np.random.default_rng(0))
    sim.reset(slice(None), np.array([5.0, 5.0, ALT_M]), 0.0)
    for _ in range(20):
        sim.step(np.zeros((3, 4)), 0.05)
    np.testing.assert_array_equal(sim.state.vel_ned_m_s, 0.0)
    m = sim.measured()
    np.testing.assert_array_equal(m.pos_ned_m, sim.state.pos_ned_m)
    assert m.pos_ned_m is not sim.state.pos_ned_m


def test_gust_process_has_the_configured_statistics():
    cfg = DisturbanceConfig(wind_gust_std_m_s=0.4, wind_gust_tau_s=2.0)
    rng = np.random.default_rng(0)
    g0 = initial_gusts(4000, cfg, rng)
    g = g0
    for _ in range(10):
        g = next_gusts(g, 0.2, cfg, rng)  # 2 s = one correlation time
    assert np.std(g) == pytest.approx(0.4, rel=0.05)
    corr = np.mean(g * g0) / np.mean(g0 * g0)
    assert corr == pytest.approx(math.exp(-1.0), abs=0.04)


# ---------------------------------------------------------------- collisions


def thin_wall_room(angle_deg: float = 0.0, thickness_m: float = 0.02) -> Geometry:
    wall = Box(15.0, 15.0, thickness_m, 8.0, math.radians(angle_deg))
    return Geometry(30.0, 30.0, boxes=(wall,))


def test_fast_vehicle_stops_before_thin_wall_at_large_dt():
    geom = thin_wall_room()
    r = 0.3
    state = hovering(1, 0.0, pos_ne=(4.0, 15.0))  # 11 m short of the wall
    state.vel_ned_m_s[0, 0] = 12.0
    state.thrust_acc_ne_m_s2[0, 0] = DynamicsConfig().acc_max_xy_m_s2  # full tilt north
    sp = np.array([[12.0, 0.0, 0.0, 0.0]])
    out, res = step_with_collisions(state, sp, 1.0, DynamicsConfig(), geom, r)
    assert res.collided[0]
    face_n = 15.0 - 0.01
    # Stopped at the first point of contact: at most 1 mm into the radius band.
    assert face_n - r <= out.pos_ned_m[0, 0] < face_n - r + 1e-3
    np.testing.assert_array_equal(out.vel_ned_m_s[0], 0.0)
    assert r - 1e-3 < res.clearance_m[0] < r
    assert res.num_substeps >= math.ceil(12.0 / (0.5 * r))


@HOLD
@given(
    speed=st.floats(4.0, 12.0),
    dt=st.floats(0.2, 1.0),
    angle=st.floats(-60.0, 60.0),
    thickness=st.floats(0.0, 0.2),
    offset_e=st.floats(-2.0, 2.0),
)
def test_no_tunnelling_through_thin_walls(speed, dt, angle, thickness, offset_e):
    geom = thin_wall_room(angle, thickness)
    # Long time sub-steps, so that only the travel limit keeps the vehicle from skipping.
    coarse = DynamicsConfig(max_substep_s=0.12, tau_z_s=1.0, tau_yaw_s=1.0)
    sim = BatchedMulticopter(1, geom, config=coarse, rng=np.random.default_rng(0))
    sim.reset(0, np.array([10.0, 15.0 + offset_e, ALT_M]), 0.0)
    sim.state.vel_ned_m_s[0, 0] = speed
    sim.state.thrust_acc_ne_m_s2[0, 0] = min(speed, coarse.acc_max_xy_m_s2)
    sp = np.array([[speed, 0.0, 0.0, 0.0]])
    wall_center = np.array([15.0, 15.0])
    normal = np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
    for _ in range(int(math.ceil(12.0 / dt))):
        res = sim.step(sp, dt)
        side = float((sim.state.pos_ned_m[0, :2] - wall_center) @ normal)
        assert side < 0.0, "vehicle ended up on the far side of the wall"
        if res.collided[0]:
            break
    assert res.collided[0]


def test_collision_iff_clearance_below_radius_at_rest():
    geom = Geometry(
        10.0, 10.0, boxes=(Box(5.0, 5.0, 2.0, 1.0, 0.4),), cylinders=(Cylinder(2.0, 7.0, 0.5),)
    )
    rng = np.random.default_rng(11)
    n, r = 400, 0.3
    pos = np.column_stack([rng.uniform(-0.5, 10.5, n), rng.uniform(-0.5, 10.5, n)])
    sim = BatchedMulticopter(n, geom, vehicle_radius_m=r, rng=rng)
    sim.reset(np.ones(n, dtype=bool), np.column_stack([pos, np.full(n, ALT_M)]), 0.0)
    res = sim.step(np.zeros((n, 4)), 0.05)
    expected = geom.clearance(pos) < r
    assert expected.any() and (~expected).any()
    np.testing.assert_array_equal(res.collided, expected)
    np.testing.assert_allclose(res.clearance_m, geom.clearance(pos), atol=1e-12)


@HOLD
@given(seed=st.integers(0, 10_000), dt=st.sampled_from([0.05, 0.1, 0.5]))
def test_result_invariant_collided_iff_clearance_below_radius(seed, dt):
    geom = Geometry(
        12.0, 12.0, boxes=(Box(6.0, 6.0, 3.0, 0.5, 0.7),), cylinders=(Cylinder(3.0, 9.0, 0.8),)
    )
    n, r = 32, 0.25
    state, sp = mixed_batch(n, seed)
    state.pos_ned_m[:, :2] = np.random.default_rng(seed).uniform(1.0, 11.0, (n, 2))
    sp[:, 0] *= 3.0
    for _ in range(10):
        state, res = step_with_collisions(state, sp, dt, DynamicsConfig(), geom, r)
        np.testing.assert_array_equal(res.collided, res.clearance_m < r)
        np.testing.assert_array_equal(state.vel_ned_m_s[res.collided], 0.0)
        np.testing.assert_allclose(
            res.clearance_m, geom.clearance(state.pos_ned_m[:, :2]), atol=1e-12
        )


def busy_room() -> Geometry:
    return Geometry(
        30.0,
        30.0,
        boxes=(Box(10.0, 10.0, 6.0, 0.3, 0.2), Box(20.0, 18.0, 0.5, 7.0)),
        cylinders=(Cylinder(14.0, 22.0, 2.0), Cylinder(17.0, 8.0, 1.5)),
    )


def assert_same_step(a, b):
    (sa, ra), (sb, rb) = a, b
    np.testing.assert_array_equal(ra.collided, rb.collided)
    np.testing.assert_array_equal(ra.clearance_m, rb.clearance_m)
    assert ra.num_substeps == rb.num_substeps
    for name in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2", "yaw_rad", "yaw_rate_rad_s",
                 "thrust_acc_ne_m_s2", "vel_int_ne_m_s2"):
        np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name), err_msg=name)



def test_one_vehicle_float_path_equals_the_batched_path(monkeypatch):
    """A batch of one steps in Python floats (ScalarSubstepIntegrator): the same operations
    as the batched integrator, so the same flights, collisions and stops, to rounding."""
    from simvehicle.physics import dynamics

    geom = busy_room()
    integ = dynamics.make_integrator(np.zeros((1, 4)), DynamicsParams.from_config(
        DynamicsConfig()), 0.02, None)
    assert isinstance(integ, dynamics.ScalarSubstepIntegrator)
    batch, sp = mixed_batch(12, seed=6)
    sp[:, 0] *= 3.0
    sp[:4, 2] = 2.0  # some descend to the ground
    batch.pos_ned_m[:4, 2] = -0.3
    rng = np.random.default_rng(6)
    collided = 0
    for i in range(12):
        wind = rng.normal(0.0, 0.5, (1, 2)) if i % 2 else None
        flights = []
        for scalar in (True, False):
            monkeypatch.setattr(dynamics, "USE_SCALAR_PATH", scalar)
            state, hits = batch.select([i]), []
            for k in range(60):
                turn = sp[i : i + 1].copy()
                turn[0, 3] *= (-1) ** (k // 20)
                state, res = step_with_collisions(state, turn, 0.04 + 0.3 * (k % 7 == 0),
                                                  DynamicsConfig(), geom, 0.3, wind)
                hits.append(res.collided[0])
            flights.append((state, hits))
        (a, ha), (b, hb) = flights
        assert ha == hb
        collided += any(ha)
        for name in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2", "yaw_rad", "yaw_rate_rad_s",
                     "thrust_acc_ne_m_s2", "vel_int_ne_m_s2"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12,
                                       err_msg=name)
    assert 0 < collided < 12

@pytest.mark.parametrize("dt", [0.05, 0.5])
def test_skipping_provably_clear_checks_gives_identical_results(monkeypatch, dt):
    from simvehicle.physics import collision

    geom = busy_room()
    state, sp = mixed_batch(96, seed=5)
    sp[:, 0] *= 4.0
    fast = step_with_collisions(state, sp, dt, DynamicsConfig(), geom, 0.3)
    monkeypatch.setattr(collision, "PRUNE_CHECKS", False)
    full = step_with_collisions(state, sp, dt, DynamicsConfig(), geom, 0.3)
    if dt == 0.5:
        assert fast[1].collided.any() and not fast[1].collided.all()
    assert_same_step(fast, full)


def test_short_history_blocks_give_identical_results(monkeypatch):
    from simvehicle.physics import collision

    geom = busy_room()
    state, sp = mixed_batch(64, seed=8)
    sp[:, 0] *= 6.0
    whole = step_with_collisions(state, sp, 1.0, DynamicsConfig(), geom, 0.3)
    monkeypatch.setattr(collision, "_HISTORY_FLOATS", 3 * 64 * 4)  # 3 sub-steps per block
    blocks = step_with_collisions(state, sp, 1.0, DynamicsConfig(), geom, 0.3)
    assert whole[1].num_substeps > 3 and whole[1].collided.sum() >= 3
    assert_same_step(whole, blocks)


def plain_bisection(geometry, start, end, radius):
    """The contact search as specified: one clearance evaluation per halving."""
    lo = np.zeros(len(start))
    hi = np.where(geometry.clearance(start[:, :2]) < radius, 0.0, 1.0)
    delta = end - start
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        inside = geometry.clearance(start[:, :2] + mid[:, None] * delta[:, :2]) < radius
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    return start + hi[:, None] * delta


def test_contact_point_is_the_plain_bisection_result():
    from simvehicle.physics import contact_point

    # Two pillars 0.7 m apart: segments between them leave and re-enter contact, so the
    # bisection does not always end on the first contact along the segment.
    geom = Geometry(10.0, 10.0, cylinders=(Cylinder(5.0, 4.6, 0.2), Cylinder(5.0, 5.4, 0.2)),
                    boxes=(Box(2.0, 8.0, 1.0, 1.0, 0.5),))
    rng = np.random.default_rng(3)
    k, r = 400, 0.3
    start = np.column_stack([rng.uniform(4.0, 6.0, k), rng.uniform(3.5, 6.5, k),
                             np.full(k, ALT_M)])
    start[:40, :2] = rng.uniform(1.0, 3.0, (40, 2))  # near the box
    start[40:50, :2] = [0.1, 5.0]  # starting in contact with the west wall
    end = start.copy()
    end[:, :2] += rng.uniform(-1.2, 1.2, (k, 2))
    end[40:50, :2] = [0.2, 5.5]
    keep = geom.clearance(end[:, :2]) < r
    start, end = start[keep], end[keep]
    points, clearance = contact_point(geom, start, end, r)
    expected = plain_bisection(geom, start, end, r)
    np.testing.assert_array_equal(points, expected)
    np.testing.assert_array_equal(clearance, geom.clearance(expected[:, :2]))
    frac_free = geom.clearance(start[:, :2]) >= r
    assert frac_free.sum() > 40 and (~frac_free).sum() >= 10
    inside_path = [geom.clearance(s[:2] + np.linspace(0, 1, 64)[:, None] * (e - s)[:2]) < r
                   for s, e in zip(start, end, strict=True)]
    assert any((np.diff(p.astype(int)) < 0).any() for p in inside_path)  # leaves contact


def test_moving_vehicles_by_hand_between_steps_is_seen():
    """The stepper remembers the clearance of the last positions; edits must not fool it."""
    geom = busy_room()
    sim = BatchedMulticopter(8, geom, rng=np.random.default_rng(0))
    sim.reset(slice(None), np.column_stack([np.linspace(3, 27, 8), np.full(8, 25.0),
                                            np.full(8, ALT_M)]), 0.0)
    sp = np.tile([1.0, 0.0, 0.0, 0.0], (8, 1))
    sim.step(sp, 0.5)
    sim.state.pos_ned_m[2, :2] = (0.28, 12.0)  # already touching the south wall
    sim.state.yaw_rad[2] = math.pi
    before = sim.state.copy()
    res = sim.step(sp, 0.5)
    pure = step_with_collisions(before, sp, 0.5, DynamicsConfig(), geom, 0.3)
    assert res.collided[2]
    assert_same_step((sim.state, res), pure)


def test_without_geometry_nothing_collides():
    sim = BatchedMulticopter(2, None, rng=np.random.default_rng(0))
    sim.reset([0, 1], np.array([[-50.0, -50.0, ALT_M], [1.0, 1.0, ALT_M]]), [0.0, 1.0])
    res = sim.step(np.tile([5.0, 0.0, 0.0, 0.0], (2, 1)), 1.0)
    assert not res.collided.any()
    assert np.all(np.isinf(res.clearance_m))


def test_reset_zeroes_motion_of_selected_vehicles_only():
    sim = BatchedMulticopter(3, rng=np.random.default_rng(0))
    sim.reset(slice(None), np.array([5.0, 5.0, ALT_M]), 0.0)
    for _ in range(20):
        sim.step(np.tile([1.0, 0.0, 0.0, 0.1], (3, 1)), 0.05)
    sim.reset(np.array([True, False, True]), np.array([[1.0, 2.0, -3.0], [4.0, 5.0, -6.0]]), 4.0)
    s = sim.state
    np.testing.assert_array_equal(s.pos_ned_m[[0, 2]], [[1.0, 2.0, -3.0], [4.0, 5.0, -6.0]])
    np.testing.assert_array_equal(s.vel_ned_m_s[[0, 2]], 0.0)
    np.testing.assert_array_equal(s.vel_int_ne_m_s2[[0, 2]], 0.0)
    assert s.yaw_rad[0] == pytest.approx(4.0 - 2 * math.pi)
    assert s.vel_ned_m_s[1, 0] > 0.1


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda sim: sim.step(np.zeros((2, 3)), 0.05), "shape"),
        (lambda sim: sim.step(np.full((2, 4), np.nan), 0.05), "finite"),
        (lambda sim: sim.step(np.zeros((2, 4)), 0.0), "dt_s"),
        (lambda sim: sim.reset(0, np.array([1.0, 1.0, 0.5]), 0.0), "z must be <= 0"),
        (lambda sim: sim.reset([0, 1], np.zeros((3, 3)), 0.0), "pos_ned_m"),
    ],
)
def test_bad_input_is_refused_with_a_clear_message(call, message):
    sim = BatchedMulticopter(2, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=message):
        call(sim)


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="tau_xy_s"):
        DynamicsConfig(tau_xy_s=-1.0)
    with pytest.raises(ValueError, match="max_substep_s"):
        DynamicsConfig(max_substep_s=0.2)
    with pytest.raises(ValueError, match="wind_gust_std_m_s"):
        DisturbanceConfig(wind_gust_std_m_s=-0.1)
    with pytest.raises(ValueError, match="2 vehicles"):
        BatchedMulticopter(3, config=DynamicsParams.from_configs([LAG, LAG]))


# ---------------------------------------------------------------- fit to PX4


def test_defaults_replay_px4_recording_within_bounds():
    """Bounds: the fitted defaults give 0.065 m/s (speed) and 0.026 rad/s (yaw rate);
    the recording's own noise and drift when hovering are 0.02-0.07 m/s and 0.017 rad/s.
    A plain first-order lag fitted to the same data reaches only 0.094 m/s, PX4-default
    gains with a 0.2 s yaw lag 0.042 rad/s: the bounds fail for either."""
    if not RECORDING.is_file():
        pytest.skip(f"shared PX4 recording not present ({RECORDING.name}); nothing to compare")
    from simvehicle.physics.recording import load_recording, replay, replay_errors

    rec = load_recording(RECORDING)
    errs = replay_errors(rec, replay(rec, DynamicsConfig()))
    assert errs["speed_m_s"][0] < 0.075
    assert errs["yaw_rate_rad_s"][0] < 0.030
    plain = DynamicsConfig(
        tau_xy_s=0.995,
        ki_xy_1_s2=0.0,
        drag_xy_1_s=0.0,
        acc_max_xy_m_s2=2.60,
        jerk_max_xy_m_s3=4.28,
    )
    assert replay_errors(rec, replay(rec, plain))["speed_m_s"][0] > 0.075
# ---------------------------------------------------------------- golden rollout

GOLDEN = Path(__file__).resolve().parent / "data" / "golden_rollout.npz"
# A 30 m x 30 m room laid out like paper-room (kept here so that editing the scenario file
# does not move the pinned numbers), plus a rotated thin wall.
GOLDEN_ROOM = Geometry(
    30.0,
    30.0,
    boxes=(
        Box(15.0, 15.0, 3.0, 3.0),
        Box(8.0, 18.0, 6.0, 0.6),
        Box(22.0, 15.0, 0.6, 6.0),
        Box(15.0, 6.5, 4.0, 1.2, math.radians(35.0)),
        Box(24.0, 24.0, 5.0, 0.05, math.radians(-50.0)),
    ),
    cylinders=(Cylinder(6.0, 25.0, 0.6), Cylinder(24.0, 7.0, 0.8), Cylinder(10.0, 9.0, 0.5)),
)
PAPER_SPEEDS_M_S = np.array([1.0, 0.5, 0.0])
PAPER_RATES_RAD_S = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / 12.0


def golden_rollouts() -> dict[str, np.ndarray]:
    """Seeded rollouts whose every number is pinned by ``golden_rollout.npz``.

    "paper": 24 vehicles, 40 decision steps of 0.5 s, paper actions at 1.5x speed, reset
    to a random free point on collision, 36-beam lidar. "fast": 8 vehicles with their own
    parameters, gusts, 1 s steps at up to 6 m/s (more sub-steps), some descending to the
    ground, 180-beam lidar. "free": ``step_dynamics`` of a mixed batch, ground included.
    """
    from simvehicle.lidar import LidarConfig, cast, to_obstacle_distance

    out: dict[str, np.ndarray] = {}

    def free_points(rng, k):
        pts = np.empty((0, 2))
        while len(pts) < k:
            cand = rng.uniform(0.5, 29.5, (4 * k, 2))
            pts = np.vstack([pts, cand[GOLDEN_ROOM.clearance(cand) > 1.0]])
        return pts[:k]

    def run(name, sim, rng, steps, dt, speed_scale, lidar, vz=None):
        n = sim.num_vehicles

        def reset(idx):
            pos = np.column_stack([free_points(rng, idx.size), np.full(idx.size, ALT_M)])
            sim.reset(idx, pos, rng.uniform(-math.pi, math.pi, idx.size))

        reset(np.arange(n))
        sp = np.zeros((n, 4))
        rec = {k: [] for k in ("pos", "yaw", "collided", "clearance", "num_substeps")}
        for _ in range(steps):
            sp[:, 0] = PAPER_SPEEDS_M_S[rng.integers(0, 3, n)] * speed_scale
            sp[:, 3] = PAPER_RATES_RAD_S[rng.integers(0, 5, n)]
            if vz is not None:
                sp[:, 2] = vz
            res = sim.step(sp, dt)
            rec["pos"].append(sim.state.pos_ned_m.copy())
            rec["yaw"].append(sim.state.yaw_rad.copy())
            rec["collided"].append(res.collided)
            rec["clearance"].append(res.clearance_m)
            rec["num_substeps"].append(res.num_substeps)
            s = sim.state
            ranges = cast(GOLDEN_ROOM, s.pos_ned_m[:, :2], s.yaw_rad, lidar)
            od = to_obstacle_distance(ranges, lidar).distances_cm
            hit = np.flatnonzero(res.collided)
            if hit.size:
                reset(hit)
        for k, v in rec.items():
            out[f"{name}_{k}"] = np.array(v)
        s = sim.state
        for k in ("vel_ned_m_s", "acc_ned_m_s2", "yaw_rate_rad_s", "thrust_acc_ne_m_s2",
                  "vel_int_ne_m_s2"):
            out[f"{name}_final_{k}"] = getattr(s, k).copy()
        out[f"{name}_last_obstacle_distance_cm"] = od

    rng = np.random.default_rng(2024)
    sim = BatchedMulticopter(24, GOLDEN_ROOM, vehicle_radius_m=0.3, rng=np.random.default_rng(1))
    run("paper", sim, rng, 40, 0.5, 1.5, LidarConfig())
    configs = [DynamicsConfig(tau_xy_s=0.5 + 0.05 * i, jerk_max_xy_m_s3=2.5 + 0.4 * i)
               for i in range(8)]
    sim = BatchedMulticopter(
        8,
        GOLDEN_ROOM,
        vehicle_radius_m=0.25,
        config=DynamicsParams.from_configs(configs),
        disturbance=DisturbanceConfig(wind_gust_std_m_s=0.4, wind_gust_tau_s=1.0),
        rng=np.random.default_rng(2),
    )
    run("fast", sim, rng, 12, 1.0, 6.0, LidarConfig(num_beams=180),
        vz=np.array([0.0, 0.0, 1.5, 1.5, -0.5, 0.0, 1.0, 0.0]))
    state, sp = mixed_batch(6, seed=4)
    state.pos_ned_m[:3, 2] = -0.2
    sp[:3, 2] = 1.5
    for _ in range(20):
        state = step_dynamics(state, sp, 0.1, DynamicsConfig())
    out["free_pos"] = state.pos_ned_m
    out["free_vel"] = state.vel_ned_m_s
    out["free_yaw"] = state.yaw_rad
    out["free_rate"] = state.yaw_rate_rad_s
    return out


def test_dynamics_match_the_pinned_golden_rollout():
    """The dynamics, collisions and lidar views are pinned: trained policies depend on them.

    If this fails after an intended change of the model, regenerate the file with
    ``python tests/simvehicle/test_physics.py --write-golden`` and say so in the change.
    """
    golden = np.load(GOLDEN)
    now = golden_rollouts()
    assert sorted(golden.files) == sorted(now)
    for key in golden.files:
        want, got = golden[key], now[key]
        assert got.shape == want.shape, key
        if want.dtype.kind == "f":
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(got, want, err_msg=key)
    assert golden["paper_collided"].sum() >= 5 and golden["fast_collided"].sum() >= 3
    assert golden["fast_num_substeps"].max() > 20
    assert (golden["fast_pos"][:, :, 2] == 0.0).any()  # some reached the ground


if __name__ == "__main__":
    import sys

    if "--write-golden" in sys.argv:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(GOLDEN, **golden_rollouts())
        print(f"wrote {GOLDEN}")
