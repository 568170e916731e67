"""The UKF estimator, tested the way estimation engineers test filters.

A seeded Monte-Carlo simulation (20 runs x 12 s) generates truth from a multicopter flying
straight and turning segments (with acceleration ramps between them) plus white acceleration
disturbances of known density; LOCAL_POSITION_NED arrives at 30 Hz, ATTITUDE at 100 Hz, each
with its own random phase and known white noise. Consistency is judged with NEES and NIS
against two-sided 95 % chi-square bounds; the remaining tests cover gating, ordering,
dropouts, staleness, yaw wrap, ODOMETRY frames and the goal outputs.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.stats import chi2

from autonomy.estimator import (
    IDX_YAW,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_NED,
    EstimatorConfig,
    VehicleEstimator,
    yaw_from_quaternion,
)

SIM_DT_S = 0.001
POS_HZ, ATT_HZ = 30.0, 100.0
POS_STD_M, VEL_STD_M_S, YAW_STD_RAD, RATE_STD_RAD_S = 0.1, 0.1, 0.03, 0.02
Q_ACC, Q_YAW = 0.05, 0.005  # truth disturbance PSDs = the filter's process noise
MC_RUNS, MC_DURATION_S, BURN_IN_S = 20, 12.0, 2.0
# PX4-like error of the reported velocity (docs/estimator.md: measured on a PX4 SITL flight)
VEL_ERR_STD_M_S, VEL_ERR_TAU_S = 0.18, 2.5

# (start s, forward speed m/s, yaw rate rad/s): straight, turn right, straight, slow left
# turn, turn in place. Changes are ramped at 0.5 m/s^2 and 0.2 rad/s^2.
SEGMENTS = ((0.0, 1.0, 0.0), (3.0, 1.0, 2 / 12), (7.0, 1.0, 0.0), (9.0, 0.5, -1 / 12),
            (10.5, 0.0, 2 / 12))
SPEED_RAMP_M_S2, RATE_RAMP_RAD_S2 = 0.5, 0.2


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _config(**overrides) -> EstimatorConfig:
    base = dict(
        accel_psd_m2_s3=Q_ACC, yaw_accel_psd_rad2_s3=Q_YAW, position_std_m=POS_STD_M,
        velocity_std_m_s=VEL_STD_M_S, yaw_std_rad=YAW_STD_RAD, yaw_rate_std_rad_s=RATE_STD_RAD_S,
        attitude_fusion_interval_s=0.0,  # the consistency tests fuse every (independent) sample
        # the truth's velocity measurements are white noise around the true velocity: the
        # six-state filter (the velocity-error model has its own Monte-Carlo below)
        reported_velocity_error_std_m_s=0.0,
    )
    base.update(overrides)
    return EstimatorConfig(**base)


def simulate_truth(runs: int, duration_s: float, seed: int) -> np.ndarray:
    """Truth states (steps + 1, runs, 6) at SIM_DT_S, vectorised over runs."""
    rng = np.random.default_rng(seed)
    steps = int(round(duration_s / SIM_DT_S))
    out = np.empty((steps + 1, runs, 6))
    x = np.zeros((runs, 6))
    x[:, 0:2] = rng.uniform(5.0, 25.0, (runs, 2))
    x[:, 4] = rng.uniform(-np.pi, np.pi, runs)
    block = np.array([[SIM_DT_S**3 / 3, SIM_DT_S**2 / 2], [SIM_DT_S**2 / 2, SIM_DT_S]])
    chol_acc = np.linalg.cholesky(block * Q_ACC)
    chol_yaw = np.linalg.cholesky(block * Q_YAW)
    speed, rate_cmd = 0.0, 0.0
    out[0] = x
    for k in range(steps):
        t = k * SIM_DT_S
        target_v, target_r = next((v, r) for t0, v, r in reversed(SEGMENTS) if t >= t0)
        dv = float(np.clip(target_v - speed, -SPEED_RAMP_M_S2 * SIM_DT_S, SPEED_RAMP_M_S2 * SIM_DT_S))
        dr = float(np.clip(target_r - rate_cmd, -RATE_RAMP_RAD_S2 * SIM_DT_S, RATE_RAMP_RAD_S2 * SIM_DT_S))
        speed += dv
        rate_cmd += dr
        n, e, vn, ve, yaw, r = x.T
        th = r * SIM_DT_S
        c, s = np.cos(th), np.sin(th)
        yaw_new = yaw + th
        noise = rng.standard_normal((runs, 3, 2))
        pn, pe, py = noise[:, 0] @ chol_acc.T, noise[:, 1] @ chol_acc.T, noise[:, 2] @ chol_yaw.T
        x = np.stack([
            n + vn * SIM_DT_S + pn[:, 0],
            e + ve * SIM_DT_S + pe[:, 0],
            c * vn - s * ve + dv * np.cos(yaw_new) + pn[:, 1],
            s * vn + c * ve + dv * np.sin(yaw_new) + pe[:, 1],
            _wrap(yaw_new + py[:, 0]),
            r + dr + py[:, 1],
        ], axis=1)
        out[k + 1] = x
    return out


def _truth_at(truth: np.ndarray, run: int, t_s: float) -> np.ndarray:
    return truth[int(round(t_s / SIM_DT_S)), run]


def _events(rng: np.random.Generator, duration_s: float, extra=()) -> list[tuple[float, str]]:
    tp = np.arange(0.0, duration_s, 1 / POS_HZ) + rng.uniform(0, 1 / POS_HZ)
    ta = np.arange(0.0, duration_s, 1 / ATT_HZ) + rng.uniform(0, 1 / ATT_HZ)
    ev = [(float(t), "pos") for t in tp if t < duration_s]
    ev += [(float(t), "att") for t in ta if t < duration_s]
    ev += [(float(t), "eval") for t in extra]
    return sorted(ev)


def _feed(est: VehicleEstimator, kind: str, t: float, xt: np.ndarray, rng: np.random.Generator,
          velocity_error=(0.0, 0.0)):
    if kind == "pos":
        z = xt[:4] + rng.standard_normal(4) * [POS_STD_M, POS_STD_M, VEL_STD_M_S, VEL_STD_M_S]
        z[2:4] += velocity_error
        return z, est.update_local_position(t, *z)
    z = xt[4:] + rng.standard_normal(2) * [YAW_STD_RAD, RATE_STD_RAD_S]
    return z, est.update_attitude(t, *z)


@dataclass
class MonteCarlo:
    nees: np.ndarray  # (runs, eval times)
    nis_pos: np.ndarray
    nis_att: np.ndarray
    err: np.ndarray  # (samples, 6) estimate - truth at eval times (yaw wrapped)
    raw_pos_err: np.ndarray
    raw_yaw_err: np.ndarray
    raw_vel_err: np.ndarray
    goal_z2: np.ndarray  # (samples, 2) squared normalised heading, distance errors
    gated: int


class _GaussMarkov:
    """A 2-D first-order Gauss-Markov process sampled exactly at increasing times."""

    def __init__(self, std: float, tau_s: float, rng: np.random.Generator) -> None:
        self.std, self.tau_s, self.rng = std, tau_s, rng
        self.t: float | None = None
        # no draw without an error: the six-state experiment keeps its random stream
        self.value = rng.standard_normal(2) * std if std > 0.0 else np.zeros(2)

    def at(self, t: float) -> np.ndarray:
        if self.t is not None and self.std > 0.0:
            phi = math.exp(-(t - self.t) / self.tau_s)
            self.value = phi * self.value + self.rng.standard_normal(2) * self.std * math.sqrt(1 - phi**2)
        self.t = t
        return self.value


def run_monte_carlo(runs: int = MC_RUNS, velocity_error_std_m_s: float = 0.0,
                    **config) -> MonteCarlo:
    """The seeded Monte-Carlo experiment shared by the consistency tests.

    ``velocity_error_std_m_s`` > 0 adds a Gauss-Markov error (tau VEL_ERR_TAU_S) to the
    reported velocity, as PX4's EKF output has; ``config`` overrides the filter's.
    """
    truth = simulate_truth(runs, MC_DURATION_S, seed=11)
    rng = np.random.default_rng(12)
    eval_t = np.arange(BURN_IN_S, MC_DURATION_S - 1e-9, 0.1)
    nees = np.zeros((runs, eval_t.size))
    nis_pos, nis_att, err, raw_pos, raw_yaw, raw_vel, goal_z2 = [], [], [], [], [], [], []
    gated = 0
    for run in range(runs):
        est = VehicleEstimator(_config(**config))
        velocity_error = _GaussMarkov(velocity_error_std_m_s, VEL_ERR_TAU_S, rng)
        goal = rng.uniform(0.0, 30.0, 2)
        k = 0
        for t, kind in _events(rng, MC_DURATION_S, eval_t):
            xt = _truth_at(truth, run, t)
            if kind == "eval":
                s = est.predict_to(t)
                d = s.x - xt
                d[IDX_YAW] = _wrap(d[IDX_YAW])
                nees[run, k] = d @ np.linalg.solve(s.P, d)
                err.append(d)
                if k % 10 == 0:
                    g = est.goal(goal, t)
                    dn, de = goal - xt[:2]
                    h_err = _wrap(g.heading_rad - (math.atan2(de, dn) - xt[IDX_YAW]))
                    d_err = g.distance_m - math.hypot(dn, de)
                    goal_z2.append([(h_err / g.sigma_heading_rad) ** 2, (d_err / g.sigma_distance_m) ** 2])
                k += 1
                continue
            z, res = _feed(est, kind, t, xt, rng,
                           velocity_error.at(t) if kind == "pos" else (0.0, 0.0))
            gated += res.status in ("gated", "reset")
            if t < BURN_IN_S:
                continue
            (nis_pos if kind == "pos" else nis_att).append(res.nis)
            if kind == "pos":
                raw_pos.append(z[:2] - xt[:2])
                raw_vel.append(z[2:4] - xt[2:4])
            else:
                raw_yaw.append(_wrap(z[0] - xt[IDX_YAW]))
    return MonteCarlo(
        nees, np.array(nis_pos), np.array(nis_att), np.array(err), np.array(raw_pos),
        np.array(raw_yaw), np.array(raw_vel), np.array(goal_z2), gated,
    )


@pytest.fixture(scope="module")
def mc() -> MonteCarlo:
    return run_monte_carlo()


def _bounds(dof: int, samples: int) -> tuple[float, float]:
    lo, hi = chi2.ppf([0.025, 0.975], dof * samples) / samples
    return float(lo), float(hi)


# ----------------------------------------------------------------------------- consistency


def test_nees_within_chi_square_bounds(mc):
    lo, hi = _bounds(6, MC_RUNS)  # run-averaged NEES at each time ~ chi2(6 M) / M
    per_time = mc.nees.mean(axis=0)
    inside = np.mean((per_time > lo) & (per_time < hi))
    assert lo < mc.nees.mean() < hi, (mc.nees.mean(), lo, hi)
    assert inside >= 0.85, f"only {inside:.2f} of times within [{lo:.2f}, {hi:.2f}]"


def test_nis_within_chi_square_bounds(mc):
    for nis, dim in ((mc.nis_pos, 4), (mc.nis_att, 2)):
        assert np.all(np.isfinite(nis))
        lo, hi = _bounds(dim, nis.size)  # time-averaged NIS (innovations are white)
        assert lo < nis.mean() < hi, (dim, nis.mean(), lo, hi)
    # the gate (p = 0.999) rejects about 0.1 % of good measurements, not more
    assert mc.gated <= 0.003 * (mc.nis_pos.size + mc.nis_att.size)


@pytest.fixture(scope="module")
def mc_velocity_error() -> MonteCarlo:
    """Reported velocities carry a PX4-like Gauss-Markov error; the filter models it."""
    return run_monte_carlo(
        velocity_error_std_m_s=VEL_ERR_STD_M_S, reported_velocity_error_std_m_s=VEL_ERR_STD_M_S,
        reported_velocity_error_tau_s=VEL_ERR_TAU_S,
    )


def test_velocity_error_model_is_consistent_on_px4_like_velocities(mc_velocity_error):
    mc = mc_velocity_error
    lo, hi = _bounds(6, MC_RUNS)
    per_time = mc.nees.mean(axis=0)
    assert lo < mc.nees.mean() < hi, (mc.nees.mean(), lo, hi)
    assert np.mean((per_time > lo) & (per_time < hi)) >= 0.85
    for nis, dim in ((mc.nis_pos, 4), (mc.nis_att, 2)):
        lo, hi = _bounds(dim, nis.size)
        assert lo < nis.mean() < hi, (dim, nis.mean(), lo, hi)
    assert mc.gated <= 0.003 * (mc.nis_pos.size + mc.nis_att.size)
    pos_rmse = np.sqrt(np.mean(np.sum(mc.err[:, :2] ** 2, axis=1)))
    assert pos_rmse < 0.5 * np.sqrt(np.mean(np.sum(mc.raw_pos_err**2, axis=1)))


def test_six_state_filter_is_inconsistent_on_px4_like_velocities():
    """Why the velocity-error states exist: without them the same data is overconfident."""
    mc = run_monte_carlo(runs=5, velocity_error_std_m_s=VEL_ERR_STD_M_S)
    lo, hi = _bounds(4, mc.nis_pos.size)
    assert mc.nis_pos.mean() > 1.5 * hi, mc.nis_pos.mean()
    assert mc.nees.mean() > 2 * _bounds(6, 5)[1], mc.nees.mean()


def test_estimate_is_more_accurate_than_the_raw_measurements(mc):
    pos_rmse = np.sqrt(np.mean(np.sum(mc.err[:, :2] ** 2, axis=1)))
    raw_pos_rmse = np.sqrt(np.mean(np.sum(mc.raw_pos_err**2, axis=1)))
    vel_rmse = np.sqrt(np.mean(np.sum(mc.err[:, 2:4] ** 2, axis=1)))
    raw_vel_rmse = np.sqrt(np.mean(np.sum(mc.raw_vel_err**2, axis=1)))
    yaw_rmse = np.sqrt(np.mean(mc.err[:, IDX_YAW] ** 2))
    raw_yaw_rmse = np.sqrt(np.mean(mc.raw_yaw_err**2))
    assert pos_rmse < 0.5 * raw_pos_rmse, (pos_rmse, raw_pos_rmse)
    assert vel_rmse < raw_vel_rmse, (vel_rmse, raw_vel_rmse)
    assert yaw_rmse < 0.5 * raw_yaw_rmse, (yaw_rmse, raw_yaw_rmse)


def test_goal_heading_and_distance_sigmas_match_their_errors(mc):
    samples = mc.goal_z2.shape[0]
    lo, hi = _bounds(1, samples)
    heading_z2, distance_z2 = mc.goal_z2.mean(axis=0)
    assert lo < heading_z2 < hi, (heading_z2, lo, hi)
    assert lo < distance_z2 < hi, (distance_z2, lo, hi)


# ----------------------------------------------------------------------------- helpers


def _converged(seconds: float = 3.0, seed: int = 5, **config) -> tuple[VehicleEstimator, np.ndarray, float]:
    """A filter that has flown the MC trajectory (one run) for ``seconds``."""
    truth = simulate_truth(1, seconds + 0.1, seed)
    rng = np.random.default_rng(seed)
    est = VehicleEstimator(_config(**config))
    t = 0.0
    for t, kind in _events(rng, seconds):
        _feed(est, kind, t, _truth_at(truth, 0, t), rng)
    return est, truth, t


def test_filter_shapes_and_noise_matrices():
    est, _, t = _converged(1.0)
    s = est.state
    assert s.x.shape == (6,) and s.P.shape == (6, 6)
    np.testing.assert_allclose(s.P, s.P.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(s.P) > 0)
    assert est.ukf.sigmas_f.shape == (13, 6)
    assert est.ukf.x.shape == (6,) and est.ukf.Q.shape == (6, 6)
    q = est.process_noise(0.1)
    assert q.shape == (6, 6)
    np.testing.assert_allclose(q, q.T)
    assert np.all(np.linalg.eigvalsh(q) >= -1e-15)
    np.testing.assert_array_equal(est.process_noise(0.0), np.zeros((6, 6)))
    assert q[0, 0] == pytest.approx(Q_ACC * 0.1**3 / 3)
    assert q[4, 5] == pytest.approx(Q_YAW * 0.1**2 / 2)
    assert -math.pi <= s.yaw_rad < math.pi and est.time_s == t


def test_sigma_points_and_update_are_filterpys():
    """The vectorised sigma points and update compute what filterpy's own loops do:
    MerweScaledSigmaPoints with scipy's Cholesky, and UnscentedKalmanFilter.update with a
    per-point hx, on the 8-state filter and a 4-component (position + velocity) message."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    est, _, t = _converged(2.0, reported_velocity_error_std_m_s=VEL_ERR_STD_M_S)
    cfg = est.config
    ref_points = MerweScaledSigmaPoints(est.ukf._dim_x, alpha=cfg.sigma_alpha,
                                        beta=cfg.sigma_beta, kappa=cfg.sigma_kappa)
    np.testing.assert_allclose(est._points.sigma_points(est.ukf.x, est.ukf.P),
                               ref_points.sigma_points(est.ukf.x, est.ukf.P), atol=1e-12)
    np.testing.assert_allclose(est._points.Wm, ref_points.Wm)
    np.testing.assert_allclose(est._points.Wc, ref_points.Wc)

    ref = copy.deepcopy(est)
    est._predict_in_place(t + 0.05)
    ref._predict_in_place(t + 0.05)
    x = est.ukf.x
    z = np.array([x[0] + 0.05, x[1] - 0.04, x[2] + x[6] + 0.1, x[3] + x[7] - 0.05])
    R = np.diag([0.01, 0.01, 0.04, 0.04])
    from autonomy.estimator import IDX_E, IDX_N, IDX_VE, IDX_VN, _Measurement

    meas = _Measurement("local_position", t + 0.05, z.copy(), np.diag(R).copy(),
                        (IDX_N, IDX_E, IDX_VN, IDX_VE), velocity_error=True)
    est.ukf.update(z, R=R, hx=meas.hx)  # the whole stack at once
    UnscentedKalmanFilter.update(ref.ukf, z, R=R, hx=meas.hx)  # filterpy: point by point
    for name in ("x", "P", "S", "SI", "K", "y", "sigmas_h"):
        np.testing.assert_allclose(getattr(est.ukf, name), getattr(ref.ukf, name),
                                   atol=1e-10, err_msg=name)
    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        est._points.sigma_points(est.ukf.x, -np.eye(est.ukf._dim_x))


def test_process_model_turns_velocity_with_yaw_rate():
    est = VehicleEstimator(_config())
    x = np.array([0.0, 0.0, 1.0, 0.0, 0.0, math.pi / 2])  # north at 1 m/s, turning right
    y = est.fx(x, 1.0)  # a quarter circle of radius 2/pi
    r = 2 / math.pi
    np.testing.assert_allclose(y[:4], [r, r, 0.0, 1.0], atol=1e-12)  # now heading east
    assert y[4] == pytest.approx(math.pi / 2)
    stack = est.fx(np.stack([x, x]), 1.0)
    np.testing.assert_allclose(stack, np.stack([y, y]))
    straight = VehicleEstimator(_config(coordinated_turn=False)).fx(x, 1.0)
    np.testing.assert_allclose(straight[:4], [1.0, 0.0, 1.0, 0.0])


# ----------------------------------------------------------------------------- gating


def test_a_50_m_jump_is_rejected_counted_and_leaves_the_estimate():
    est, _, t = _converged()
    before = est.stats
    t1 = t + 0.01
    expected = est.predict_to(t1)
    res = est.update_local_position(t1, expected.x[0] + 50.0, expected.x[1], expected.x[2], expected.x[3])
    assert res.status == "gated" and not res.accepted
    assert res.nis > res.gate > 0
    assert est.stats.gated == before.gated + 1
    assert est.stats.fused == before.fused
    np.testing.assert_allclose(est.state.x, expected.x, atol=1e-9)
    np.testing.assert_allclose(est.state.P, expected.P, atol=1e-12)
    assert est.health(t1).healthy


def test_a_persistent_jump_reinitialises_and_reports_it():
    est, _, t = _converged(max_consecutive_rejections=5)
    target = est.state.x[:2] + [30.0, -20.0]
    statuses = []
    for k in range(1, 7):
        tk = t + 0.033 * k
        statuses.append(est.update_local_position(tk, *target, 0.0, 0.0).status)
        if k == 3:
            health = est.health(tk)
            assert not health.healthy and "rejected" in health.reason
    assert statuses[:4] == ["gated"] * 4 and statuses[4] == "reset"
    assert statuses[5] == "fused"
    np.testing.assert_allclose(est.state.x[:2], target, atol=0.2)
    assert est.stats.resets == 1
    health = est.health(t + 0.25)
    assert not health.healthy and "re-initialised" in health.reason


def test_yaw_outlier_is_rejected_through_the_wrap():
    est, _, t = _converged()
    yaw = est.state.yaw_rad
    res = est.update_attitude(t + 0.01, float(_wrap(yaw + math.pi)), est.state.yaw_rate_rad_s)
    assert res.status == "gated"
    res = est.update_attitude(t + 0.02, float(_wrap(yaw + 2 * math.pi + 0.01)), est.state.yaw_rate_rad_s)
    assert res.status == "fused"  # 2 pi away is the same heading


# ----------------------------------------------------------------------------- ordering


def _stream(seconds: float, seed: int) -> list[tuple[float, str, np.ndarray]]:
    truth = simulate_truth(1, seconds + 0.1, seed)
    rng = np.random.default_rng(seed)
    out = []
    for t, kind in _events(rng, seconds):
        xt = _truth_at(truth, 0, t)
        if kind == "pos":
            z = xt[:4] + rng.standard_normal(4) * [POS_STD_M, POS_STD_M, VEL_STD_M_S, VEL_STD_M_S]
        else:
            z = xt[4:] + rng.standard_normal(2) * [YAW_STD_RAD, RATE_STD_RAD_S]
        out.append((t, kind, z))
    return out


def _apply(est: VehicleEstimator, t: float, kind: str, z: np.ndarray):
    if kind == "pos":
        return est.update_local_position(t, *z)
    return est.update_attitude(t, *z)


def test_late_messages_within_the_window_are_fused_in_time_order():
    stream = _stream(3.0, seed=21)
    in_order = VehicleEstimator(_config())
    for item in stream:
        _apply(in_order, *item)
    # after the first 0.2 s every position message arrives 40 ms late, behind newer attitude
    delayed = sorted(
        stream, key=lambda it: it[0] + (0.04 if it[1] == "pos" and it[0] > 0.2 else 0.0)
    )
    late = VehicleEstimator(_config())
    statuses = [_apply(late, *item).status for item in delayed]
    assert statuses.count("late_fused") > 50
    assert late.stats.late_fused == statuses.count("late_fused")
    assert late.stats.late_dropped == 0
    np.testing.assert_allclose(late.state.x, in_order.state.x, atol=1e-9)
    np.testing.assert_allclose(late.state.P, in_order.state.P, atol=1e-12)


def test_messages_older_than_the_window_are_dropped_and_counted():
    est, _, t = _converged()
    before = est.state
    res = est.update_local_position(t - 1.0, 0.0, 0.0, 0.0, 0.0)
    assert res.status == "late_dropped"
    assert est.stats.late_dropped == 1
    np.testing.assert_array_equal(est.state.x, before.x)


def test_a_clock_jump_backwards_restarts_the_filter():
    est, _, t = _converged(clock_reset_s=2.0)
    assert est.update_attitude(0.5, 0.1, 0.0).status == "waiting"
    assert not est.initialised and est.stats.clock_resets == 1
    assert est.update_local_position(0.52, 1.0, 2.0, 0.0, 0.0).status == "initialised"
    assert est.state.x[:2] == pytest.approx([1.0, 2.0])


# ----------------------------------------------------------------------------- health


def test_not_initialised_until_position_and_yaw():
    est = VehicleEstimator(_config())
    h = est.health(0.0)
    assert not h.healthy and "not initialised" in h.reason
    with pytest.raises(RuntimeError, match="not initialised"):
        _ = est.state
    assert est.update_local_position(0.0, 1.0, 2.0, 0.5, 0.0).status == "waiting"
    assert "position" in est.health(0.0).reason
    assert est.update_attitude(0.01, 0.2, 0.0).status == "initialised"
    assert est.state.x == pytest.approx([1.005, 2.0, 0.5, 0.0, 0.2, 0.0])
    assert est.health(0.02).healthy


def test_dropout_makes_the_estimate_stale_then_recovers():
    truth = simulate_truth(1, 8.1, seed=31)
    rng = np.random.default_rng(31)
    est = VehicleEstimator(_config())
    verdicts, sigmas = {}, []
    for t, kind in _events(rng, 8.0, extra=np.arange(0.5, 8.0, 0.25)):
        xt = _truth_at(truth, 0, t)
        if kind == "eval":
            verdicts[round(t, 2)] = est.health(t)
            if 3.0 <= t <= 5.0:
                sigmas.append(est.predict_to(t).sigma_position_m)
            continue
        if kind == "pos" and 3.0 <= t < 5.0:  # position dropout, attitude keeps coming
            continue
        _feed(est, kind, t, xt, rng)
    assert verdicts[2.75].healthy
    assert verdicts[3.25].healthy  # 0.25 s gap is within the 0.5 s limit
    for t in (3.75, 4.0, 4.75):
        assert not verdicts[t].healthy and "stale position" in verdicts[t].reason
        assert verdicts[t].position_age_s > 0.5
    assert np.all(np.diff(sigmas) > 0)  # uncertainty grows during the dropout
    assert verdicts[5.5].healthy
    err = est.state.x[:2] - _truth_at(truth, 0, est.time_s)[:2]
    assert np.linalg.norm(err) < 0.2


def test_large_uncertainty_is_unhealthy():
    est, _, t = _converged(max_position_sigma_m=0.01)
    h = est.health(t)
    assert not h.healthy and "position uncertainty" in h.reason and h.sigma_position_m > 0.01
    est, _, t = _converged(max_yaw_sigma_rad=0.001)
    h = est.health(t)
    assert not h.healthy and "yaw uncertainty" in h.reason


def test_stale_attitude_is_unhealthy():
    est, truth, t = _converged()
    rng = np.random.default_rng(0)
    for k in range(1, 30):
        tk = t + k / POS_HZ
        _feed(est, "pos", tk, _truth_at(truth, 0, min(tk, 3.0)), rng)
    h = est.health(t + 29 / POS_HZ)
    assert not h.healthy and "stale attitude" in h.reason


# ----------------------------------------------------------------------------- yaw wrap


def test_yaw_stays_continuous_through_plus_minus_pi():
    est = VehicleEstimator(_config())
    rng = np.random.default_rng(41)
    rate = 0.6  # rad/s from 3.0 rad: crosses +pi at 0.24 s and again at 10.7 s
    yaws, errors, statuses = [], [], []
    for t, kind in _events(rng, 12.0):
        true_yaw = float(_wrap(3.0 + rate * t))
        if kind == "pos":
            est.update_local_position(t, *(np.array([5.0, 5.0, 0.0, 0.0]) + rng.standard_normal(4) * 0.1))
        else:
            z = [float(_wrap(true_yaw + rng.normal(0, YAW_STD_RAD))), rate + rng.normal(0, RATE_STD_RAD_S)]
            res = est.update_attitude(t, *z)
            statuses.append(res.status)
            if res.status in ("waiting", "initialised"):
                continue
            yaws.append(est.state.yaw_rad)
            errors.append(float(_wrap(est.state.yaw_rad - true_yaw)))
    assert statuses.count("gated") <= 3 and statuses.count("reset") == 0, statuses.count("gated")
    yaws = np.array(yaws)
    assert np.all(yaws >= -math.pi) and np.all(yaws < math.pi)
    steps = _wrap(np.diff(yaws))
    assert np.max(np.abs(steps)) < 0.05  # no jump other than the 2 pi relabelling
    assert np.sum(np.abs(np.diff(yaws)) > math.pi) == 2  # it crossed the wrap twice
    assert np.sqrt(np.mean(np.square(errors[50:]))) < YAW_STD_RAD


# ----------------------------------------------------------------------------- prediction


def test_attitude_fusion_is_rate_capped_and_tracking_holds():
    """PX4's 100 Hz ATTITUDE is fused at most every attitude_fusion_interval_s (vehicle
    time); the rest is counted as decimated, and the yaw estimate still tracks a turn."""
    est = VehicleEstimator(_config(attitude_fusion_interval_s=0.04))
    rng = np.random.default_rng(7)
    rate = 0.5
    statuses, errors = [], []
    for t, kind in _events(rng, 6.0):
        if kind == "pos":
            est.update_local_position(t, 5.0, 5.0, 0.0, 0.0)
            continue
        true_yaw = float(_wrap(0.2 + rate * t))
        res = est.update_attitude(t, true_yaw + rng.normal(0, YAW_STD_RAD), rate)
        statuses.append(res.status)
        if t > 1.0:
            errors.append(float(_wrap(est.predict_to(t).yaw_rad - true_yaw)))
    fused = statuses.count("fused") + statuses.count("gated")
    assert est.stats.decimated == statuses.count("decimated") > 0
    assert 6.0 * 25 * 0.9 <= fused <= 6.0 * 25 + 2  # 25 Hz, not 100 Hz
    assert np.sqrt(np.mean(np.square(errors))) < 2 * YAW_STD_RAD
    assert est.health(6.0).healthy
    # 0 fuses every message; a step back in time is never decimated (a clock reset)
    every = VehicleEstimator(_config(attitude_fusion_interval_s=0.0))
    every.update_local_position(0.0, 0, 0, 0, 0)
    assert [every.update_attitude(t, 0.0, 0.0).status for t in (0.0, 0.01, 0.02)] == [
        "initialised", "fused", "fused"]
    with pytest.raises(ValueError, match="attitude_fusion_interval_s"):
        EstimatorConfig(attitude_fusion_interval_s=-0.1)


def test_predict_to_extrapolates_without_touching_the_filter():
    est, _, t = _converged()
    x0, p0, stats0 = est.state.x.copy(), est.state.P.copy(), est.stats
    p = est.predict_to(t + 0.5)
    np.testing.assert_array_equal(est.state.x, x0)
    np.testing.assert_array_equal(est.state.P, p0)
    assert est.stats == stats0 and est.time_s == t
    assert p.t_s == t + 0.5
    assert np.linalg.norm(p.x[:2] - x0[:2] - 0.5 * x0[2:4]) < 0.05
    assert p.sigma_position_m > est.state.sigma_position_m
    assert est.predict_to(t - 0.1).t_s == t  # slightly earlier: the current estimate
    with pytest.raises(ValueError, match="before the estimate time"):
        est.predict_to(t - 5.0)


def test_a_prediction_to_the_filter_time_equals_filterpys_zero_time_prediction():
    # ATTITUDE and LOCAL_POSITION_NED share stamps: the second skips the unscented
    # prediction (identity, Q = 0) and only redraws the sigma points
    est, _, t = _converged()
    ref = copy.deepcopy(est)
    ref.ukf.Q = ref.process_noise(0.0)
    ref.ukf.predict(dt=0.0)  # filterpy's own prediction over zero time
    est._predict_in_place(t)
    np.testing.assert_allclose(est.ukf.sigmas_f, ref.ukf.sigmas_f, atol=1e-9)
    np.testing.assert_allclose(est.ukf.x, ref.ukf.x, atol=1e-9)
    np.testing.assert_allclose(est.ukf.P, ref.ukf.P, atol=1e-9)
    assert est.time_s == t


def test_goal_outputs_on_a_known_state():
    est = VehicleEstimator(_config())
    est.update_local_position(0.0, 0.0, 0.0, 0.0, 0.0)
    est.update_attitude(0.0, 0.0, 0.0)  # at the origin facing north
    g = est.goal([0.0, 10.0])
    assert g.heading_rad == pytest.approx(math.pi / 2)
    assert g.distance_m == pytest.approx(10.0)
    # sigma_distance = position sigma; sigma_heading^2 = yaw var + (pos sigma / d)^2
    assert g.sigma_distance_m == pytest.approx(POS_STD_M, rel=1e-6)
    assert g.sigma_heading_rad == pytest.approx(math.hypot(YAW_STD_RAD, POS_STD_M / 10.0), rel=1e-6)
    at_goal = est.goal([0.0, 0.0])
    assert at_goal.sigma_heading_rad == pytest.approx(math.pi)
    with pytest.raises(ValueError, match="goal_ne_m"):
        est.goal([1.0, 2.0, 3.0])


# ----------------------------------------------------------------------------- odometry


def _fly_odometry(velocity_frame: int) -> tuple[VehicleEstimator, list, np.ndarray]:
    """5 s of ODOMETRY at 30 Hz, flying forward at 1 m/s with yaw 2.5 rad, body velocity."""
    rng = np.random.default_rng(51)
    est = VehicleEstimator(_config())
    yaw, speed = 2.5, 1.0
    results = []
    for k in range(150):
        t = k / POS_HZ
        n, e = 10 + speed * math.cos(yaw) * t, 10 + speed * math.sin(yaw) * t
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        results.append(est.update_odometry(
            t, n + rng.normal(0, POS_STD_M), e + rng.normal(0, POS_STD_M),
            speed + rng.normal(0, VEL_STD_M_S), rng.normal(0, VEL_STD_M_S),
            yaw_from_quaternion(*q) + rng.normal(0, YAW_STD_RAD), rng.normal(0, RATE_STD_RAD_S),
            velocity_frame=velocity_frame,
        ))
    truth = np.array([n, e, speed * math.cos(yaw), speed * math.sin(yaw), yaw, 0.0])
    return est, results, truth


def test_odometry_with_body_frame_velocity_is_consistent():
    est, results, truth = _fly_odometry(MAV_FRAME_BODY_FRD)
    assert all(r.status == "fused" for r in results[30:])
    s = est.state
    z = (s.x - truth) / s.sigma
    assert np.all(np.abs(z) < 3.0), z
    # the truth here has no disturbance, so the filter may only be conservative (NIS < 6)
    nis = np.array([r.nis for r in results[30:]])
    assert nis.mean() < _bounds(6, nis.size)[1]
    # the same numbers read as north/east velocity contradict the positions: gated
    _, wrong, _ = _fly_odometry(MAV_FRAME_LOCAL_NED)
    assert sum(r.status in ("gated", "reset") for r in wrong) > 50


def test_odometry_frames_reset_counter_and_variances():
    est = VehicleEstimator(_config())
    est.update_odometry(0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, reset_counter=3)
    assert est.initialised
    assert est.update_odometry(0.03, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, reset_counter=3).status == "fused"
    res = est.update_odometry(0.06, 8.0, -4.0, 0.0, 0.0, 0.0, 0.0, reset_counter=4)
    assert res.status == "reset" and est.state.x[:2] == pytest.approx([8.0, -4.0])
    est.update_odometry(0.09, 8.0, -4.0, 0.0, 0.0, position_variance_m2=4.0)
    assert est.state.P[0, 0] > POS_STD_M**2 * 0.5  # a 2 m sigma barely moves the variance
    with pytest.raises(ValueError, match="pose frame"):
        est.update_odometry(0.1, 0, 0, 0, 0, pose_frame=MAV_FRAME_LOCAL_FRD)
    with pytest.raises(ValueError, match="velocity frame"):
        est.update_odometry(0.1, 0, 0, 0, 0, velocity_frame=MAV_FRAME_LOCAL_FRD)


# ----------------------------------------------------------------------------- bad input


def test_bad_input_is_reported():
    est = VehicleEstimator(_config())
    with pytest.raises(ValueError, match="finite"):
        est.update_attitude(float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError, match="seconds"):
        est.update_attitude("soon", 0.0, 0.0)
    assert est.update_attitude(0.0, float("nan"), float("nan")).status == "invalid"
    assert est.stats.invalid == 1
    with pytest.raises(ValueError, match="gate_probability"):
        EstimatorConfig(gate_probability=1.0)
    with pytest.raises(ValueError, match="position_std_m"):
        EstimatorConfig(position_std_m=0.0)
    with pytest.raises(ValueError, match="reorder_window_s"):
        EstimatorConfig(reorder_window_s=10.0, clock_reset_s=5.0)
    with pytest.raises(ValueError, match="EstimatorConfig"):
        VehicleEstimator(config={"position_std_m": 1.0})


def test_yaw_from_quaternion():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        assert yaw_from_quaternion(*q) == pytest.approx(yaw)
    assert math.isnan(yaw_from_quaternion(float("nan"), 0, 0, 0))


def summary(result: MonteCarlo) -> dict:
    """The figures quoted in docs/estimator.md."""
    lo6, hi6 = _bounds(6, MC_RUNS)
    per_time = result.nees.mean(axis=0)

    def rmse(a):
        return float(np.sqrt(np.mean(np.sum(np.atleast_2d(a.T).T ** 2, axis=1))))

    return {
        "runs": MC_RUNS, "duration_s": MC_DURATION_S,
        "nees_mean": float(result.nees.mean()), "nees_bounds_per_time": [lo6, hi6],
        "nees_fraction_of_times_inside": float(np.mean((per_time > lo6) & (per_time < hi6))),
        "nis_position_mean": float(result.nis_pos.mean()),
        "nis_position_bounds": list(_bounds(4, result.nis_pos.size)),
        "nis_attitude_mean": float(result.nis_att.mean()),
        "nis_attitude_bounds": list(_bounds(2, result.nis_att.size)),
        "gated": result.gated,
        "position_rmse_m": rmse(result.err[:, :2]), "raw_position_rmse_m": rmse(result.raw_pos_err),
        "velocity_rmse_m_s": rmse(result.err[:, 2:4]), "raw_velocity_rmse_m_s": rmse(result.raw_vel_err),
        "yaw_rmse_rad": rmse(result.err[:, IDX_YAW]), "raw_yaw_rmse_rad": rmse(result.raw_yaw_err),
        "goal_heading_z2_mean": float(result.goal_z2[:, 0].mean()),
        "goal_distance_z2_mean": float(result.goal_z2[:, 1].mean()),
        "goal_z2_bounds": list(_bounds(1, result.goal_z2.shape[0])),
    }


if __name__ == "__main__":
    import json
    import time

    start = time.perf_counter()
    figures = summary(run_monte_carlo())
    figures["elapsed_s"] = time.perf_counter() - start
    print(json.dumps(figures, indent=2))
