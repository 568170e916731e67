"""Replay a recorded PX4 setpoint sequence through the model and score the match.

The recording format is the one of ``px4-sih-response-seed1.csv`` (shared reference data):
columns ``kind,t_ms,phase,cmd_vx,cmd_yaw_rate,x,y,z,vx,vy,vz,roll,pitch,yaw,yaw_rate``;
``kind`` is ``lpos`` (LOCAL_POSITION_NED, NED metres and m/s) or ``att`` (ATTITUDE, rad and
rad/s); ``cmd_vx`` / ``cmd_yaw_rate`` are the body-forward velocity and yaw-rate setpoints in
force when the row arrived. Used by ``bench/fit_px4_response.py`` and the physics tests.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import DynamicsConfig, DynamicsParams, as_params
from .dynamics import step_dynamics
from .state import VehicleState, ned_to_body

# Phases left out of the replay: before offboard control starts, PX4's take-off and landing
# (the vehicle then follows PX4's own setpoints, not the recorded ones).
SKIPPED_PHASES = ("prestream", "climb", "land")


@dataclass(frozen=True)
class Recording:
    """Setpoints and response on the LOCAL_POSITION_NED time grid, plus ATTITUDE samples.

    t_s (K,), cmd_fwd_m_s (K,), cmd_yaw_rate_rad_s (K,), pos_ned_m (K, 3),
    vel_ned_m_s (K, 3), yaw_rad (K,) (ATTITUDE yaw interpolated to t_s, unwrapped),
    phase (K,) str; att_t_s (M,), att_yaw_rate_rad_s (M,).
    """

    t_s: np.ndarray
    cmd_fwd_m_s: np.ndarray
    cmd_yaw_rate_rad_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    yaw_rad: np.ndarray
    phase: np.ndarray
    att_t_s: np.ndarray
    att_yaw_rate_rad_s: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def initial_state(self, num_vehicles: int = 1) -> VehicleState:
        """The recorded state at the first sample, copied for ``num_vehicles`` vehicles."""
        att_rate0 = float(np.interp(self.t_s[0], self.att_t_s, self.att_yaw_rate_rad_s))
        n = int(num_vehicles)
        return VehicleState(
            pos_ned_m=np.tile(self.pos_ned_m[0], (n, 1)),
            vel_ned_m_s=np.tile(self.vel_ned_m_s[0], (n, 1)),
            acc_ned_m_s2=np.zeros((n, 3)),
            yaw_rad=np.full(n, (self.yaw_rad[0] + np.pi) % (2 * np.pi) - np.pi),
            yaw_rate_rad_s=np.full(n, att_rate0),
        )


def load_recording(path: str | Path, skip_phases: tuple[str, ...] = SKIPPED_PHASES) -> Recording:
    """Read a PX4 response CSV; keep the span from the first to the last row whose phase is
    not in ``skip_phases``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PX4 response recording not found: {path}")
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    needed = {"kind", "t_ms", "phase", "cmd_vx", "cmd_yaw_rate", "vx", "vy", "yaw_rate"}
    if not rows or not needed <= set(rows[0]):
        raise ValueError(f"{path} is not a PX4 response recording: need columns {sorted(needed)}")
    keep = [r["phase"] not in skip_phases for r in rows]
    first = keep.index(True)
    last = len(keep) - 1 - keep[::-1].index(True)
    lpos = [r for r in rows if r["kind"] == "lpos"]
    att = [r for r in rows if r["kind"] == "att"]
    t0, t1 = float(rows[first]["t_ms"]), float(rows[last]["t_ms"])

    def col(rs: list[dict[str, str]], name: str) -> np.ndarray:
        return np.array([float(r[name]) for r in rs])

    att_t = col(att, "t_ms") / 1000.0
    att_yaw = np.unwrap(col(att, "yaw"))
    lpos_t_ms = col(lpos, "t_ms")
    sel = (lpos_t_ms >= t0) & (lpos_t_ms <= t1)
    lpos = [r for r, s in zip(lpos, sel, strict=True) if s]
    t = lpos_t_ms[sel] / 1000.0
    att_sel = (att_t >= t0 / 1000.0) & (att_t <= t1 / 1000.0)
    return Recording(
        t_s=t,
        cmd_fwd_m_s=col(lpos, "cmd_vx"),
        cmd_yaw_rate_rad_s=col(lpos, "cmd_yaw_rate"),
        pos_ned_m=np.column_stack([col(lpos, k) for k in ("x", "y", "z")]),
        vel_ned_m_s=np.column_stack([col(lpos, k) for k in ("vx", "vy", "vz")]),
        yaw_rad=np.interp(t, att_t, att_yaw),
        phase=np.array([r["phase"] for r in lpos]),
        att_t_s=att_t[att_sel],
        att_yaw_rate_rad_s=col(att, "yaw_rate")[att_sel],
    )


@dataclass(frozen=True)
class Replay:
    """Simulated response on the recording's grid, one column per simulated vehicle.

    speed_m_s, fwd_m_s, right_m_s (K, N): horizontal speed and body-frame velocity
    (in each vehicle's own yaw); yaw_rate_rad_s (K, N); pos_ned_m (K, N, 3).
    """

    speed_m_s: np.ndarray
    fwd_m_s: np.ndarray
    right_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    pos_ned_m: np.ndarray


def replay(
    recording: Recording, config: DynamicsConfig | DynamicsParams, num_vehicles: int = 1
) -> Replay:
    """Feed the recorded setpoints through ``step_dynamics`` from the recorded start.

    Over each interval between two samples the setpoint in force at its start is held;
    the vertical setpoint is 0 (the recording holds altitude). ``config`` may carry one
    parameter set per vehicle (``DynamicsParams.from_configs``) to score many at once.
    """
    n = int(num_vehicles)
    if isinstance(config, DynamicsParams) and config.batch_size is not None:
        n = config.batch_size
    params = as_params(config, n)
    k = recording.t_s.shape[0]
    state = recording.initial_state(n)
    out_v = np.empty((k, n, 3))
    out_p = np.empty((k, n, 3))
    out_yaw = np.empty((k, n))
    out_rate = np.empty((k, n))
    sp = np.zeros((n, 4))
    dts = np.diff(recording.t_s)
    for i in range(k):
        out_v[i] = state.vel_ned_m_s
        out_p[i] = state.pos_ned_m
        out_yaw[i] = state.yaw_rad
        out_rate[i] = state.yaw_rate_rad_s
        if i + 1 < k:
            sp[:, 0] = recording.cmd_fwd_m_s[i]
            sp[:, 3] = recording.cmd_yaw_rate_rad_s[i]
            state = step_dynamics(state, sp, dts[i], params)
    fwd, right = ned_to_body(out_yaw, out_v[..., 0], out_v[..., 1])
    return Replay(
        speed_m_s=np.hypot(out_v[..., 0], out_v[..., 1]),
        fwd_m_s=fwd,
        right_m_s=right,
        yaw_rate_rad_s=out_rate,
        pos_ned_m=out_p,
    )


def recorded_body_velocity(recording: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Recorded (forward, right) velocity in the recorded yaw, (K,) each."""
    v = recording.vel_ned_m_s
    return ned_to_body(recording.yaw_rad, v[:, 0], v[:, 1])


def sim_yaw_rate_at_att(recording: Recording, result: Replay) -> np.ndarray:
    """Simulated yaw rate interpolated to the ATTITUDE sample times, (M, N)."""
    return np.column_stack(
        [
            np.interp(recording.att_t_s, recording.t_s, result.yaw_rate_rad_s[:, j])
            for j in range(result.yaw_rate_rad_s.shape[1])
        ]
    )


def replay_errors(recording: Recording, result: Replay) -> dict[str, np.ndarray]:
    """RMSE of the replay against the recording, one value per simulated vehicle (N,).

    speed: horizontal speed (m/s); fwd / right: body-frame velocity components, each in
    its own yaw (m/s); yaw_rate: at the ATTITUDE sample times (rad/s).
    """
    rec_speed = np.hypot(recording.vel_ned_m_s[:, 0], recording.vel_ned_m_s[:, 1])
    rec_fwd, rec_right = recorded_body_velocity(recording)
    sim_rate = sim_yaw_rate_at_att(recording, result)

    def rmse(sim: np.ndarray, rec: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean((sim - rec[:, None]) ** 2, axis=0))

    return {
        "speed_m_s": rmse(result.speed_m_s, rec_speed),
        "fwd_m_s": rmse(result.fwd_m_s, rec_fwd),
        "right_m_s": rmse(result.right_m_s, rec_right),
        "yaw_rate_rad_s": rmse(sim_rate, recording.att_yaw_rate_rad_s),
    }
