"""Fit the simulated multicopter's response parameters to a PX4 SITL recording.

Replays the recorded setpoint sequence (body forward velocity + yaw rate, see the data
README) through ``simvehicle.physics`` from the recorded initial state, fits the
horizontal velocity-loop and yaw parameters (``FITTED``) by least squares on the
body-frame velocity and yaw-rate errors, and prints JSON: the fitted parameters with
their standard errors, RMSE (horizontal speed, body velocity, yaw rate) for the starting
guess from PX4 default gains, for the current ``DynamicsConfig()`` defaults and for the
fit, and the gust setting (``DisturbanceConfig``) whose effect matches the velocity error
the model leaves.

    .venv/bin/python bench/fit_px4_response.py [--csv FILE] [--png FILE]

Candidate parameter sets are simulated together, one per vehicle, so one batched replay
gives the residuals and the whole finite-difference Jacobian.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from simvehicle.physics import DynamicsConfig, DynamicsParams, VehicleState, step_dynamics
from simvehicle.physics.recording import (
    Recording,
    load_recording,
    recorded_body_velocity,
    replay,
    replay_errors,
    sim_yaw_rate_at_att,
)

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CSV = REPO_ROOT / ".." / "shared" / "data" / "px4-sih-response-seed1.csv"

FITTED = (
    "tau_xy_s",
    "ki_xy_1_s2",
    "drag_xy_1_s",
    "jerk_max_xy_m_s3",
    "tau_yaw_s",
    "yaw_acc_max_rad_s2",
)
# Starting guess: PX4 default velocity gains MPC_XY_VEL_P_ACC = 1.8 (tau = 1 / 1.8 s) and
# MPC_XY_VEL_I_ACC = 0.4, a drag of 1 /s, MPC_JERK_AUTO = 4 m/s^3; a quick yaw lag.
PX4_NOMINAL = {
    "tau_xy_s": 1.0 / 1.8,
    "ki_xy_1_s2": 0.4,
    "drag_xy_1_s": 1.0,
    "jerk_max_xy_m_s3": 4.0,
    "tau_yaw_s": 0.2,
    "yaw_acc_max_rad_s2": 1.0,
}
# Lower bounds on time constants keep them >= 5 default sub-steps (DynamicsConfig check).
BOUNDS = {
    "tau_xy_s": (0.15, 5.0),
    "ki_xy_1_s2": (0.01, 5.0),
    "drag_xy_1_s": (0.01, 6.0),
    "jerk_max_xy_m_s3": (0.1, 100.0),
    "tau_yaw_s": (0.15, 3.0),
    "yaw_acc_max_rad_s2": (0.05, 20.0),
    "acc_max_xy_m_s2": (0.1, 10.0),
}
# The plain first-order-lag variant (no integral, no drag) for comparison.
FIRST_ORDER = ("tau_xy_s", "acc_max_xy_m_s2", "jerk_max_xy_m_s3")
FIRST_ORDER_START = {"tau_xy_s": 0.8, "acc_max_xy_m_s2": 1.5, "jerk_max_xy_m_s3": 4.0}
# Residual scales: errors of this size count as one unit (roughly the noise floor seen in
# the recording's steady segments), so velocity and yaw rate weigh alike.
VEL_SCALE_M_S = 0.1
RATE_SCALE_RAD_S = 0.03
LOG_STEP = 0.02  # finite-difference step in log-parameter space


YAW = ("tau_yaw_s", "yaw_acc_max_rad_s2")
HORIZONTAL = ("tau_xy_s", "ki_xy_1_s2", "drag_xy_1_s", "jerk_max_xy_m_s3")


def log_bounds(names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    return np.log([BOUNDS[k][0] for k in names]), np.log([BOUNDS[k][1] for k in names])


class Objective:
    """Scaled residuals of many parameter sets of ``names`` from one batched replay.

    ``groups``: which residuals count, "velocity" (body forward and right velocity) and/or
    "yaw_rate". Parameters are handled as logarithms (positive, relative steps).
    """

    def __init__(
        self,
        recording: Recording,
        base: DynamicsConfig,
        names: tuple[str, ...],
        groups: tuple[str, ...],
    ) -> None:
        self.rec = recording
        self.base = base
        self.names = names
        self.groups = groups
        self.rec_fwd, self.rec_right = recorded_body_velocity(recording)
        self.evaluations = 0
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def configs(self, thetas: np.ndarray) -> list[DynamicsConfig]:
        return [
            dataclasses.replace(self.base, **dict(zip(self.names, np.exp(row), strict=True)))
            for row in np.atleast_2d(thetas)
        ]

    def residuals(self, thetas: np.ndarray) -> np.ndarray:
        """(M, R) residual rows for M log-parameter sets."""
        configs = self.configs(thetas)
        result = replay(self.rec, DynamicsParams.from_configs(configs))
        self.evaluations += len(configs)
        parts = []
        if "velocity" in self.groups:
            norm = VEL_SCALE_M_S * math.sqrt(result.fwd_m_s.shape[0])
            parts.append((result.fwd_m_s - self.rec_fwd[:, None]) / norm)
            parts.append((result.right_m_s - self.rec_right[:, None]) / norm)
        if "yaw_rate" in self.groups:
            rate = sim_yaw_rate_at_att(self.rec, result)
            norm = RATE_SCALE_RAD_S * math.sqrt(rate.shape[0])
            parts.append((rate - self.rec.att_yaw_rate_rad_s[:, None]) / norm)
        return np.concatenate(parts, axis=0).T

    def _both(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(theta, dtype=np.float64).tobytes()
        if key not in self._cache:
            p = theta.shape[0]
            batch = np.vstack([theta, theta + LOG_STEP * np.eye(p)])
            res = self.residuals(batch)
            jac = ((res[1:] - res[0]) / LOG_STEP).T
            self._cache = {key: (res[0], jac)}
        return self._cache[key]

    def fun(self, theta: np.ndarray) -> np.ndarray:
        return self._both(theta)[0]

    def jac(self, theta: np.ndarray) -> np.ndarray:
        return self._both(theta)[1]

    def best_of(self, thetas: np.ndarray) -> np.ndarray:
        cost = np.sum(self.residuals(thetas) ** 2, axis=1)
        return thetas[int(np.argmin(cost))]

    def solve(self, start: np.ndarray, max_nfev: int):
        lo, hi = log_bounds(self.names)
        return least_squares(
            self.fun, np.clip(start, lo, hi), jac=self.jac, bounds=(lo, hi), max_nfev=max_nfev
        )


def fit_horizontal(
    recording: Recording,
    base: DynamicsConfig,
    names: tuple[str, ...],
    start: dict[str, float],
    max_nfev: int,
) -> DynamicsConfig:
    """Least-squares fit of the horizontal parameters ``names`` on the velocity errors,
    from the best of 48 starting points spread around ``start``."""
    rng = np.random.default_rng(0)
    obj = Objective(recording, base, names, ("velocity",))
    centre = np.log([start[k] for k in names])
    starts = np.vstack([centre, centre + rng.uniform(-1.2, 1.2, size=(47, len(names)))])
    lo, hi = log_bounds(names)
    sol = obj.solve(obj.best_of(np.clip(starts, lo, hi)), max_nfev)
    return obj.configs(sol.x)[0]


def fit(recording: Recording, base: DynamicsConfig, max_nfev: int):
    """Yaw first (its residuals do not depend on the horizontal parameters), then the
    horizontal loop with that yaw, then all together. Returns (config, least-squares result
    of the joint fit)."""
    yaw_obj = Objective(recording, base, YAW, ("yaw_rate",))
    grid = np.log([(t, a) for t in np.geomspace(0.15, 1.5, 8) for a in np.geomspace(0.1, 5.0, 8)])
    yaw_sol = yaw_obj.solve(yaw_obj.best_of(grid), max_nfev)
    base = yaw_obj.configs(yaw_sol.x)[0]
    base = fit_horizontal(recording, base, HORIZONTAL, PX4_NOMINAL, max_nfev)
    joint = Objective(recording, base, FITTED, ("velocity", "yaw_rate"))
    sol = joint.solve(np.log([getattr(base, k) for k in FITTED]), max_nfev)
    return joint.configs(sol.x)[0], sol


def relative_standard_errors(sol) -> np.ndarray:
    """Standard errors of the log-parameters (= relative errors) from the Jacobian,
    assuming independent residuals (optimistic: the real errors are correlated in time)."""
    dof = max(1, sol.fun.shape[0] - sol.x.shape[0])
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * (2.0 * sol.cost / dof)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def velocity_error_stats(recording: Recording, fitted: DynamicsConfig) -> tuple[float, float]:
    """RMS (per axis) and 1 s autocorrelation of the NED horizontal velocity error
    (recorded - fitted model), mean removed."""
    result = replay(recording, fitted)
    c, s = np.cos(recording.yaw_rad), np.sin(recording.yaw_rad)
    fwd, right = result.fwd_m_s[:, 0], result.right_m_s[:, 0]
    sim_v = np.column_stack([c * fwd - s * right, s * fwd + c * right])
    err = recording.vel_ned_m_s[:, :2] - sim_v
    err = err - err.mean(axis=0)
    lag = max(1, int(round(1.0 / float(np.median(np.diff(recording.t_s))))))
    rho = float(np.sum(err[lag:] * err[:-lag]) / np.sum(err[:-lag] ** 2))
    return float(np.sqrt(np.mean(err**2))), rho


def gust_response(
    fitted: DynamicsConfig, taus_s: np.ndarray, dt_s: float = 0.05, duration_s: float = 400.0
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity RMS per unit gust std and 1 s autocorrelation of a hovering vehicle pushed
    by Ornstein-Uhlenbeck gusts of correlation time ``taus_s`` (one vehicle each)."""
    rng = np.random.default_rng(1)
    n = taus_s.shape[0]
    state = VehicleState.zeros(n)
    state.pos_ned_m[:, 2] = -1.5
    decay = np.exp(-dt_s / taus_s)[:, None]
    drive = np.sqrt(1.0 - decay**2)
    wind = rng.normal(size=(n, 2))
    sp = np.zeros((n, 4))
    steps = int(duration_s / dt_s)
    vel = np.empty((steps, n, 2))
    for i in range(steps):
        state = step_dynamics(state, sp, dt_s, fitted, wind)
        vel[i] = state.vel_ned_m_s[:, :2]
        wind = wind * decay + drive * rng.normal(size=(n, 2))
    vel = vel[int(20.0 / dt_s) :]
    vel -= vel.mean(axis=0)
    lag = int(round(1.0 / dt_s))
    rms = np.sqrt(np.mean(vel**2, axis=(0, 2)))
    rho = np.sum(vel[lag:] * vel[:-lag], axis=(0, 2)) / np.sum(vel[:-lag] ** 2, axis=(0, 2))
    return rms, rho


def gust_estimate(recording: Recording, fitted: DynamicsConfig) -> dict[str, float]:
    """Gust std and correlation time whose velocity response matches the model's error:
    the correlation time by the 1 s autocorrelation, the std by the RMS (linear model)."""
    err_rms, err_rho = velocity_error_stats(recording, fitted)
    taus = np.array([0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0])
    rms, rho = gust_response(fitted, taus)
    best = int(np.argmin(np.abs(rho - err_rho)))
    return {
        "velocity_error_rms_m_s": err_rms,
        "velocity_error_autocorr_1s": err_rho,
        "wind_gust_tau_s": float(taus[best]),
        "wind_gust_std_m_s": float(err_rms / rms[best]),
    }


def errors_json(recording: Recording, config: DynamicsConfig) -> dict[str, float]:
    errs = replay_errors(recording, replay(recording, config))
    return {f"rmse_{k}": round(float(v[0]), 4) for k, v in errs.items()}


def plot(path: Path, recording: Recording, fitted: DynamicsConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    result = replay(recording, fitted)
    t = recording.t_s - recording.t_s[0]
    rec_speed = np.hypot(recording.vel_ned_m_s[:, 0], recording.vel_ned_m_s[:, 1])
    fig, axes = plt.subplots(2, 1, figsize=(13, 6.5), sharex=True)
    ax = axes[0]
    ax.plot(t, recording.cmd_fwd_m_s, color="0.6", lw=1, label="setpoint (forward)")
    ax.plot(t, rec_speed, color="C0", lw=1, label="PX4 SIH recording")
    ax.plot(t, result.speed_m_s[:, 0], color="C3", lw=1.2, label="uavnav model (fitted)")
    ax.set_ylabel("horizontal speed [m/s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ta = recording.att_t_s - recording.t_s[0]
    ax.plot(t, recording.cmd_yaw_rate_rad_s, color="0.6", lw=1, label="setpoint")
    ax.plot(ta, recording.att_yaw_rate_rad_s, color="C0", lw=0.8, label="PX4 SIH recording")
    ax.plot(t, result.yaw_rate_rad_s[:, 0], color="C3", lw=1.2, label="uavnav model (fitted)")
    ax.set_ylabel("yaw rate [rad/s] (+ = clockwise)")
    ax.set_xlabel("time since start of offboard hover [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle("Response to body-frame velocity / yaw-rate setpoints: PX4 SIH vs model")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", type=Path, default=DEFAULT_CSV, help="PX4 response recording")
    ap.add_argument("--png", type=Path, default=None, help="write a plot of the fit here")
    ap.add_argument("--max-iterations", type=int, default=40, help="least-squares iterations")
    ap.add_argument(
        "--first-order-baseline",
        action="store_true",
        help="also fit the plain first-order lag (no integral, no drag) and report its RMSE",
    )
    args = ap.parse_args(argv)
    try:
        recording = load_recording(args.csv)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc} (pass --csv FILE)", file=sys.stderr)
        return 2
    base = DynamicsConfig()
    t_start = time.perf_counter()
    fitted, sol = fit(recording, base, args.max_iterations)
    fitted_values = {k: float(getattr(fitted, k)) for k in FITTED}
    rel_se = relative_standard_errors(sol)
    nominal = dataclasses.replace(base, **PX4_NOMINAL)
    out = {
        "csv": args.csv.name,
        "duration_s": round(recording.duration_s, 2),
        "samples": int(recording.t_s.shape[0]),
        "fitted": {k: round(v, 4) for k, v in fitted_values.items()},
        "relative_standard_error_optimistic": {
            k: round(float(e), 4) for k, e in zip(FITTED, rel_se, strict=True)
        },
        "rmse": {
            "px4_nominal_start": errors_json(recording, nominal),
            "defaults": errors_json(recording, base),
            "fitted": errors_json(recording, fitted),
        },
        "suggested_disturbance": {
            k: round(v, 3) for k, v in gust_estimate(recording, fitted).items()
        },
        "optimizer": {
            "status": int(sol.status),
            "cost": round(float(sol.cost), 6),
            "wall_s": round(time.perf_counter() - t_start, 1),
        },
    }
    if args.first_order_baseline:
        plain = dataclasses.replace(fitted, ki_xy_1_s2=0.0, drag_xy_1_s=0.0)
        plain = fit_horizontal(
            recording, plain, FIRST_ORDER, FIRST_ORDER_START, args.max_iterations
        )
        out["first_order_baseline"] = {
            "fitted": {k: round(float(getattr(plain, k)), 4) for k in FIRST_ORDER},
            "rmse": errors_json(recording, plain),
        }
    out["optimizer"]["wall_s"] = round(time.perf_counter() - t_start, 1)
    if args.png is not None:
        plot(args.png, recording, fitted)
        out["png"] = str(args.png)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
