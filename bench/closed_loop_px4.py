"""Closed-loop fidelity: the simulated vehicle replaying a real PX4 flight's setpoints.

The recording ``px4-sitl-flight-1`` (shared reference data) is a PX4 SITL (SIH quadrotor)
flown by the project's runtime: body forward velocity + yaw-rate setpoints, streamed at
25 Hz and changed at every decision (``flight.jsonl``), PX4's state in ``telemetry.tlog``
(LOCAL_POSITION_NED 30 Hz, ATTITUDE 100 Hz, the tracked target POSITION_TARGET_LOCAL_NED
10 Hz). This script feeds the recorded setpoint sequence through the simulated vehicle
(``simvehicle.physics.step_dynamics`` with ``DynamicsConfig()``, the fitted PX4 response
that ``uavnav sim`` flies) in windows of ``--window-s`` (10 s) over the offboard part of
the flight, each window restarted from PX4's state at its start, and reports the
trajectory error against PX4's per window (horizontal position, horizontal velocity, yaw
RMSE; final horizontal position error), with medians and p95 over the windows.

Variants (all in one batched replay, one simulated vehicle per window and variant):

* ``model``: the decisions' setpoints, applied after the delay measured against PX4's
  echoed target;
* ``no_delay``: the same, applied at the decision times (timing);
* ``px4_yaw``: the forward setpoint rotated into NED with PX4's recorded yaw instead of
  the simulated one (how much the yaw response accounts for);
* ``estimate_error``: the setpoint minus PX4's velocity-estimate error ``b`` taken from the
  recording (reported velocity minus the derivative of reported position, both averaged
  over ``--smooth-s``): PX4's controller tracks its estimated velocity, so the vehicle
  moves at setpoint - b; the window starts at the reported velocity minus b;
* ``estimate_error_px4_yaw``: both;
* controls that must fail: ``zero_setpoint`` (hover) and ``shifted`` (the setpoint
  sequence of ``--shift-s`` later).

    .venv/bin/python bench/closed_loop_px4.py [--json] [--png FILE] [--flight DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autonomy.link.tlog import read_tlog as read_tlog_strict  # noqa: E402
from simvehicle.physics import (  # noqa: E402
    DynamicsConfig,
    VehicleState,
    body_to_ned,
    ned_to_body,
    step_dynamics,
    wrap_angle,
)

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_FLIGHT = REPO_ROOT / ".." / "shared" / "data" / "px4-sitl-flight-1"
PX4_SYSTEM, PX4_COMPONENT = 1, 1  # component 196 is the range bridge
GRAVITY_M_S2 = 9.80665
MSG_IDS = {
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "lpos",
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: "att",
    mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: "target",
}
# POSITION_TARGET_LOCAL_NED type_mask while PX4 tracks a velocity + yaw-rate setpoint
# (position ignored); other masks are PX4's own take-off / hold targets.
TARGET_VELOCITY_MASK = 7
STEP_S = 0.01  # replay time step (the setpoint may change on any step)


@dataclass(frozen=True)
class Flight:
    """One recorded flight, PX4's messages as arrays on their own time grids (vehicle s).

    lpos: t_s (K,), pos_ned_m (K, 3), vel_ned_m_s (K, 3).
    att: att_t_s (M,), yaw_rad (M,) unwrapped, yaw_rate_rad_s, roll_rad, pitch_rad (M,).
    target: target_t_s (P,), target_vel_ned_m_s (P, 3), target_yaw_rate_rad_s (P,),
    target_type_mask (P,).
    decisions: decision_t_s (D,), decision_setpoint (D, 2) [forward m/s, yaw rate rad/s]
    as sent; offboard_start_s / offboard_end_s from the decision log's events.
    """

    t_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    att_t_s: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    target_t_s: np.ndarray
    target_vel_ned_m_s: np.ndarray
    target_yaw_rate_rad_s: np.ndarray
    target_type_mask: np.ndarray
    decision_t_s: np.ndarray
    decision_setpoint: np.ndarray
    offboard_start_s: float
    offboard_end_s: float

    def setpoint_at(self, t_s: np.ndarray, delay_s: float) -> np.ndarray:
        """(len(t), 2) setpoint in force at ``t_s`` if each decision took effect
        ``delay_s`` after its time stamp; zero before the first (offboard starts at 0)."""
        idx = np.searchsorted(self.decision_t_s + delay_s, t_s, side="right") - 1
        out = np.zeros((np.size(t_s), 2))
        ok = idx >= 0
        out[ok] = self.decision_setpoint[idx[ok]]
        return out


def read_tlog(path: Path, t_max_s: float | None = None) -> dict[str, list]:
    """PX4's (system 1, component 1) LOCAL_POSITION_NED, ATTITUDE and
    POSITION_TARGET_LOCAL_NED, through the runtime's strict tlog reader (CRC-checked;
    only those message types are decoded), up to vehicle time ``t_max_s`` when given."""
    out: dict[str, list] = {kind: [] for kind in MSG_IDS.values()}
    for rec in read_tlog_strict(path, message_ids=frozenset(MSG_IDS)).messages:
        msg = rec.msg
        if msg.get_srcSystem() != PX4_SYSTEM or msg.get_srcComponent() != PX4_COMPONENT:
            continue
        if t_max_s is not None and msg.time_boot_ms > 1000.0 * t_max_s:
            break
        out[MSG_IDS[msg.get_msgId()]].append(msg)
    return out


def load_flight(directory: Path = DEFAULT_FLIGHT, t_max_s: float | None = None) -> Flight:
    """Read ``telemetry.tlog`` and ``flight.jsonl`` of a recorded flight (up to vehicle
    time ``t_max_s`` when given: a shorter stretch loads faster)."""
    directory = Path(directory)
    tlog, log = directory / "telemetry.tlog", directory / "flight.jsonl"
    for p in (tlog, log):
        if not p.is_file():
            raise FileNotFoundError(f"recorded flight file not found: {p}")
    msgs = read_tlog(tlog, t_max_s)
    if not msgs["lpos"] or not msgs["att"]:
        raise ValueError(f"{tlog} holds no LOCAL_POSITION_NED / ATTITUDE from PX4")
    lp, att, tg = msgs["lpos"], msgs["att"], msgs["target"]
    dec_t, dec_sp, events = [], [], {}
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        if "event" in rec:
            events.setdefault(rec["event"], float(rec["t_s"]))
        elif rec.get("setpoint") is not None:
            dec_t.append(float(rec["t_s"]))
            dec_sp.append([float(v) for v in rec["setpoint"]])
    if "offboard started" not in events or not dec_t:
        raise ValueError(f"{log} has no 'offboard started' event or no decisions")
    end = events.get("hold", dec_t[-1] + (dec_t[-1] - dec_t[-2] if len(dec_t) > 1 else 0.5))
    if t_max_s is not None:
        end = min(end, t_max_s)
    return Flight(
        t_s=np.array([m.time_boot_ms for m in lp]) / 1000.0,
        pos_ned_m=np.array([[m.x, m.y, m.z] for m in lp]),
        vel_ned_m_s=np.array([[m.vx, m.vy, m.vz] for m in lp]),
        att_t_s=np.array([m.time_boot_ms for m in att]) / 1000.0,
        yaw_rad=np.unwrap([m.yaw for m in att]),
        yaw_rate_rad_s=np.array([m.yawspeed for m in att]),
        roll_rad=np.array([m.roll for m in att]),
        pitch_rad=np.array([m.pitch for m in att]),
        target_t_s=np.array([m.time_boot_ms for m in tg]) / 1000.0,
        target_vel_ned_m_s=np.array([[m.vx, m.vy, m.vz] for m in tg]).reshape(-1, 3),
        target_yaw_rate_rad_s=np.array([m.yaw_rate for m in tg]),
        target_type_mask=np.array([m.type_mask for m in tg], dtype=np.int64),
        decision_t_s=np.array(dec_t),
        decision_setpoint=np.array(dec_sp).reshape(-1, 2),
        offboard_start_s=events["offboard started"],
        offboard_end_s=float(end),
    )


def setpoint_delay(flight: Flight, delays_s: np.ndarray | None = None) -> dict[str, float]:
    """When a decision's setpoint reaches PX4's controller: the delays (after the
    decision's time stamp) for which the reconstructed setpoint matches every echoed
    velocity target (yaw rate within 1e-3 rad/s, horizontal speed within 0.02 m/s).
    The echo comes at 10 Hz, so the bound is the overlap over all setpoint changes."""
    if delays_s is None:
        delays_s = np.arange(0.0, 0.3001, 0.002)
    sel = (flight.target_type_mask == TARGET_VELOCITY_MASK) & (
        flight.target_t_s >= flight.offboard_start_s
    ) & (flight.target_t_s <= flight.offboard_end_s)
    t = flight.target_t_s[sel]
    rate = flight.target_yaw_rate_rad_s[sel]
    speed = np.hypot(flight.target_vel_ned_m_s[sel, 0], flight.target_vel_ned_m_s[sel, 1])
    mismatches = np.empty(delays_s.shape[0], dtype=np.int64)
    for k, d in enumerate(delays_s):
        sp = flight.setpoint_at(t, float(d))
        bad = (np.abs(sp[:, 1] - rate) > 1e-3) | (np.abs(np.abs(sp[:, 0]) - speed) > 0.02)
        mismatches[k] = int(np.count_nonzero(bad))
    best = mismatches.min()
    ok = delays_s[mismatches == best]
    return {
        "targets_compared": int(t.shape[0]),
        "mismatches_at_best": int(best),
        "mismatches_at_zero_delay": int(mismatches[0]),
        "delay_min_s": round(float(ok.min()), 4),
        "delay_max_s": round(float(ok.max()), 4),
        "delay_s": round(float(0.5 * (ok.min() + ok.max())), 4),
    }


def _box_mean(t: np.ndarray, y: np.ndarray, tq: np.ndarray, span_s: float) -> np.ndarray:
    """Mean of the piecewise-linear ``y(t)`` over [tq - span/2, tq + span/2], per column."""
    dt = np.diff(t)
    mid = 0.5 * (y[1:] + y[:-1]) * dt[:, None]
    cum = np.vstack([np.zeros((1, y.shape[1])), np.cumsum(mid, axis=0)])

    def integral(tx: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(tx, t, cum[:, j]) for j in range(y.shape[1])])

    lo, hi = tq - 0.5 * span_s, tq + 0.5 * span_s
    return (integral(hi) - integral(lo)) / span_s


def velocity_estimate_error(flight: Flight, span_s: float = 1.0) -> np.ndarray:
    """b (K, 3) on the LOCAL_POSITION_NED grid: reported velocity minus the derivative of
    reported position, both averaged over ``span_s`` (a central difference of position),
    so that white noise and the 30 Hz grid do not dominate."""
    t, p = flight.t_s, flight.pos_ned_m
    half = 0.5 * span_s
    lo = np.clip(t - half, t[0], t[-1])
    hi = np.clip(t + half, t[0], t[-1])
    width = np.maximum(hi - lo, 1e-9)
    dpos = np.column_stack(
        [(np.interp(hi, t, p[:, j]) - np.interp(lo, t, p[:, j])) for j in range(3)]
    ) / width[:, None]
    vmean = np.empty_like(dpos)
    # Same averaging window for the velocity (trimmed the same way at the ends).
    cum_src = _box_mean(t, flight.vel_ned_m_s, t, span_s)
    inner = (t - half >= t[0]) & (t + half <= t[-1])
    vmean[inner] = cum_src[inner]
    vmean[~inner] = flight.vel_ned_m_s[~inner]
    return vmean - dpos


def estimate_error_stats(flight: Flight, span_s: float = 1.0) -> dict[str, float]:
    """Std per horizontal axis and the 1/e correlation time of the offboard part of b."""
    b = velocity_estimate_error(flight, span_s)
    sel = (flight.t_s >= flight.offboard_start_s) & (flight.t_s <= flight.offboard_end_s)
    bh = b[sel, :2] - b[sel, :2].mean(axis=0)
    dt = float(np.median(np.diff(flight.t_s)))
    var = np.sum(bh**2)
    tau = float("nan")
    for lag in range(1, bh.shape[0] // 2):
        if np.sum(bh[lag:] * bh[:-lag]) / var < math.exp(-1.0):
            tau = lag * dt
            break
    return {
        "span_s": span_s,
        "std_north_m_s": round(float(bh[:, 0].std()), 4),
        "std_east_m_s": round(float(bh[:, 1].std()), 4),
        "std_down_m_s": round(float(b[sel, 2].std()), 4),
        "correlation_time_s": round(tau, 2),
    }


@dataclass(frozen=True)
class Variant:
    """How the replayed setpoint is built (see the module docstring)."""

    name: str
    delay: bool = True  # apply the measured delay (else 0)
    shift_s: float = 0.0  # take the setpoint this much later in the recording
    zero: bool = False  # hover instead of the recorded sequence
    px4_yaw: bool = False  # rotate the forward setpoint with PX4's yaw
    estimate_error: bool = False  # command setpoint - b, start at v_reported - b


VARIANTS = (
    Variant("model"),
    Variant("no_delay", delay=False),
    Variant("px4_yaw", px4_yaw=True),
    Variant("estimate_error", estimate_error=True),
    Variant("estimate_error_px4_yaw", estimate_error=True, px4_yaw=True),
    Variant("zero_setpoint", zero=True),
    Variant("shifted", shift_s=2.0),
)
CONTROLS = ("zero_setpoint", "shifted")


def window_starts(flight: Flight, window_s: float) -> np.ndarray:
    """Starts of the consecutive full windows over the offboard part of the flight."""
    count = int(math.floor((flight.offboard_end_s - flight.offboard_start_s) / window_s + 1e-9))
    return flight.offboard_start_s + window_s * np.arange(count)


def _interp_rows(tq: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(tq, t, y[:, j]) for j in range(y.shape[1])])


def initial_state(
    flight: Flight,
    t0: np.ndarray,
    config: DynamicsConfig,
    setpoint_ned: np.ndarray,
    velocity_offset: np.ndarray | None = None,
) -> VehicleState:
    """PX4's state at the times ``t0`` (N,): position, velocity (minus ``velocity_offset``),
    yaw and yaw rate interpolated from the recording. The velocity controller's state
    follows from the recorded tilt: the thrust's horizontal acceleration is
    -g [R e_z]_ne / [R e_z]_d of the attitude, and the integral is what the PI law needs
    on top of its P term to command that (``setpoint_ned`` (N, 2) in force at t0)."""
    pos = _interp_rows(t0, flight.t_s, flight.pos_ned_m)
    vel = _interp_rows(t0, flight.t_s, flight.vel_ned_m_s)
    if velocity_offset is not None:
        vel = vel - velocity_offset
    yaw = np.interp(t0, flight.att_t_s, flight.yaw_rad)
    rate = np.interp(t0, flight.att_t_s, flight.yaw_rate_rad_s)
    roll = np.interp(t0, flight.att_t_s, flight.roll_rad)
    pitch = np.interp(t0, flight.att_t_s, flight.pitch_rad)
    # Body z axis in NED for ZYX Euler angles: the third column of R(yaw, pitch, roll).
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    zn = cy * sp * cr + sy * sr
    ze = sy * sp * cr - cy * sr
    zd = cp * cr
    thrust = -GRAVITY_M_S2 * np.column_stack([zn, ze]) / zd[:, None]
    integral = thrust - (setpoint_ned - vel[:, :2]) / config.tau_xy_s
    return VehicleState(
        pos_ned_m=pos,
        vel_ned_m_s=vel,
        acc_ned_m_s2=np.zeros_like(pos),
        yaw_rad=wrap_angle(yaw),
        yaw_rate_rad_s=rate,
        thrust_acc_ne_m_s2=thrust,
        vel_int_ne_m_s2=integral,
    )


@dataclass
class ReplayResult:
    """Simulated and recorded trajectories of every (variant, window) on the replay grid.

    t_rel_s (T,); starts_s (W,); per variant name: sim_pos (T, W, 3), sim_vel (T, W, 3),
    sim_yaw (T, W) unwrapped; rec_* the recording interpolated to the same times.
    """

    t_rel_s: np.ndarray
    starts_s: np.ndarray
    delay_s: float
    sim_pos: dict[str, np.ndarray] = field(default_factory=dict)
    sim_vel: dict[str, np.ndarray] = field(default_factory=dict)
    sim_yaw: dict[str, np.ndarray] = field(default_factory=dict)
    rec_pos: np.ndarray | None = None
    rec_vel: np.ndarray | None = None
    rec_dpos_vel: np.ndarray | None = None
    rec_yaw: np.ndarray | None = None


def replay_windows(
    flight: Flight,
    window_s: float = 10.0,
    variants: tuple[Variant, ...] = VARIANTS,
    config: DynamicsConfig | None = None,
    delay_s: float | None = None,
    smooth_s: float = 1.0,
    starts_s: np.ndarray | None = None,
) -> ReplayResult:
    """Replay every window under every variant as one batch (vehicle = variant x window).

    Each step of ``STEP_S`` holds the setpoint in force at its start; the body setpoint is
    rebuilt every step from the NED one, so that ``px4_yaw`` and ``estimate_error`` can be
    expressed: v_sp_ned = R(yaw_ref) [forward, 0] - b, body = R(yaw_sim)^T v_sp_ned.
    """
    config = DynamicsConfig() if config is None else config
    if delay_s is None:
        delay_s = setpoint_delay(flight)["delay_s"]
    starts = window_starts(flight, window_s) if starts_s is None else np.asarray(starts_s)
    if starts.shape[0] == 0:
        raise ValueError("the offboard part of the flight is shorter than one window")
    nv, nw = len(variants), starts.shape[0]
    steps = int(round(window_s / STEP_S))
    t_rel = STEP_S * np.arange(steps + 1)
    b_lpos = velocity_estimate_error(flight, smooth_s)
    # (T, W) absolute times, per variant the setpoint and NED references.
    t_abs = starts[None, :] + t_rel[:, None]
    flat = t_abs.ravel()
    rec_yaw = np.interp(flat, flight.att_t_s, flight.yaw_rad).reshape(t_abs.shape)
    b = _interp_rows(flat, flight.t_s, b_lpos).reshape(t_abs.shape + (3,))
    fwd = np.zeros((nv, steps + 1, nw))
    rate = np.zeros((nv, steps + 1, nw))
    offset = np.zeros((nv, steps + 1, nw, 3))
    fwd_before = np.zeros((nv, nw))  # the setpoint PX4 tracked just before each start
    for k, v in enumerate(variants):
        if not v.zero:
            delay = delay_s if v.delay else 0.0
            sp = flight.setpoint_at(flat + v.shift_s, delay)
            fwd[k] = sp[:, 0].reshape(t_abs.shape)
            rate[k] = sp[:, 1].reshape(t_abs.shape)
            fwd_before[k] = flight.setpoint_at(starts + v.shift_s - 1e-6, delay)[:, 0]
        if v.estimate_error:
            offset[k] = b
    px4_yaw = np.array([v.px4_yaw for v in variants])
    # Batch layout: vehicle index = k * nw + w.
    n = nv * nw
    sp0_ne = np.column_stack(body_to_ned(np.tile(rec_yaw[0], nv), fwd_before.ravel(), 0.0))
    state = initial_state(
        flight,
        np.tile(starts, nv),
        config,
        sp0_ne - offset[:, 0].reshape(n, 3)[:, :2],
        velocity_offset=offset[:, 0].reshape(n, 3),
    )
    sim_pos = np.empty((steps + 1, n, 3))
    sim_vel = np.empty((steps + 1, n, 3))
    sim_yaw = np.empty((steps + 1, n))
    sp = np.zeros((n, 4))
    use_px4_yaw = np.repeat(px4_yaw, nw)
    # Simulated yaw unwrapped from the recording's (unwrapped) yaw at the window start.
    yaw_unwrapped = np.tile(rec_yaw[0], nv)
    prev = state.yaw_rad.copy()
    for i in range(steps + 1):
        sim_pos[i] = state.pos_ned_m
        sim_vel[i] = state.vel_ned_m_s
        yaw_unwrapped += wrap_angle(state.yaw_rad - prev)
        prev = state.yaw_rad
        sim_yaw[i] = yaw_unwrapped
        if i == steps:
            break
        yaw_ref = np.where(use_px4_yaw, np.tile(rec_yaw[i], nv), state.yaw_rad)
        north, east = body_to_ned(yaw_ref, fwd[:, i].ravel(), 0.0)
        off = offset[:, i].reshape(n, 3)
        sp[:, 0], sp[:, 1] = ned_to_body(state.yaw_rad, north - off[:, 0], east - off[:, 1])
        sp[:, 2] = -off[:, 2]
        sp[:, 3] = rate[:, i].ravel()
        state = step_dynamics(state, sp, STEP_S, config)
    out = ReplayResult(t_rel_s=t_rel, starts_s=starts, delay_s=float(delay_s))
    for k, v in enumerate(variants):
        cols = slice(k * nw, (k + 1) * nw)
        out.sim_pos[v.name] = sim_pos[:, cols]
        out.sim_vel[v.name] = sim_vel[:, cols]
        out.sim_yaw[v.name] = sim_yaw[:, cols]
    out.rec_pos = _interp_rows(flat, flight.t_s, flight.pos_ned_m).reshape(t_abs.shape + (3,))
    out.rec_vel = _interp_rows(flat, flight.t_s, flight.vel_ned_m_s).reshape(t_abs.shape + (3,))
    out.rec_dpos_vel = out.rec_vel - b
    out.rec_yaw = rec_yaw
    return out


def _percentile(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def window_errors(result: ReplayResult, name: str) -> dict[str, np.ndarray]:
    """Per-window errors (W,) of one variant against PX4's reported trajectory, as time
    averages over the replay grid: horizontal position RMSE, vertical position RMSE,
    horizontal velocity RMSE (against the reported velocity and against the derivative
    of the reported position), yaw RMSE; the final horizontal position error."""
    dp = result.sim_pos[name] - result.rec_pos
    dv = result.sim_vel[name] - result.rec_vel
    dvp = result.sim_vel[name] - result.rec_dpos_vel
    dyaw = wrap_angle(result.sim_yaw[name] - result.rec_yaw)

    def rms(x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean(x, axis=0))

    return {
        "pos_rmse_m": rms(np.sum(dp[..., :2] ** 2, axis=-1)),
        "alt_rmse_m": rms(dp[..., 2] ** 2),
        "vel_rmse_m_s": rms(np.sum(dv[..., :2] ** 2, axis=-1)),
        "vel_rmse_vs_dpos_m_s": rms(np.sum(dvp[..., :2] ** 2, axis=-1)),
        "yaw_rmse_rad": rms(dyaw**2),
        "final_pos_err_m": np.hypot(dp[-1, :, 0], dp[-1, :, 1]),
    }


def summarize(result: ReplayResult) -> dict[str, dict]:
    """Per variant: median, p95 and max over windows of each error, plus the windows."""
    return {name: _stats(window_errors(result, name)) for name in result.sim_pos}


def dead_reckoning_errors(result: ReplayResult) -> dict[str, np.ndarray]:
    """The same errors for PX4's own reported velocity integrated from each window's
    start (no model at all): what the kinematic inconsistency of PX4's estimate alone
    does to a trajectory that follows the reported velocity exactly."""
    t = result.t_rel_s
    v = result.rec_vel
    steps = 0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None, None]
    pos = result.rec_pos[0] + np.concatenate([np.zeros_like(v[:1]), np.cumsum(steps, axis=0)])
    probe = ReplayResult(t_rel_s=t, starts_s=result.starts_s, delay_s=result.delay_s)
    probe.sim_pos["dead_reckoning"] = pos
    probe.sim_vel["dead_reckoning"] = v
    probe.sim_yaw["dead_reckoning"] = result.rec_yaw
    probe.rec_pos, probe.rec_vel = result.rec_pos, result.rec_vel
    probe.rec_dpos_vel, probe.rec_yaw = result.rec_dpos_vel, result.rec_yaw
    return window_errors(probe, "dead_reckoning")


def _stats(errs: dict[str, np.ndarray]) -> dict[str, dict]:
    return {
        "median": {k: round(float(np.median(v)), 4) for k, v in errs.items()},
        "p95": {k: round(_percentile(v, 95.0), 4) for k, v in errs.items()},
        "max": {k: round(float(np.max(v)), 4) for k, v in errs.items()},
        "windows": {k: [round(float(x), 4) for x in v] for k, v in errs.items()},
    }


def run(
    flight: Flight,
    window_s: float = 10.0,
    smooth_s: float = 1.0,
    config: DynamicsConfig | None = None,
) -> tuple[dict, ReplayResult]:
    """The whole bench on a loaded flight: (JSON-ready dict, replay result)."""
    delay = setpoint_delay(flight)
    result = replay_windows(
        flight, window_s, config=config, delay_s=delay["delay_s"], smooth_s=smooth_s
    )
    variants = summarize(result)
    reference = _stats(dead_reckoning_errors(result))
    model = variants["model"]["median"]["pos_rmse_m"]
    explained = {
        name: round(1.0 - variants[name]["median"]["pos_rmse_m"] / model, 3)
        for name in variants
        if name not in CONTROLS and name != "model"
    }
    out = {
        "flight": {
            "offboard_s": [round(flight.offboard_start_s, 3), round(flight.offboard_end_s, 3)],
            "decisions": int(flight.decision_t_s.shape[0]),
            "local_position_samples": int(flight.t_s.shape[0]),
        },
        "window_s": window_s,
        "windows": int(result.starts_s.shape[0]),
        "replay_step_s": STEP_S,
        "setpoint_timing": delay,
        "velocity_estimate_error": estimate_error_stats(flight, smooth_s),
        "variants": variants,
        "reference_dead_reckoning_reported_velocity": reference,
        "share_of_model_median_pos_rmse_removed": explained,
    }
    return out, result


def plot(path: Path, result: ReplayResult, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(14, 6.2), gridspec_kw={"width_ratios": [1, 1.25]})
    rec = result.rec_pos
    for w in range(result.starts_s.shape[0]):
        lab = w == 0
        ax.plot(rec[:, w, 1], rec[:, w, 0], color="k", lw=1.6,
                label="PX4 (LOCAL_POSITION_NED)" if lab else None)
        for name, color in (("model", "C3"), ("estimate_error_px4_yaw", "C2")):
            p = result.sim_pos[name][:, w]
            ax.plot(p[:, 1], p[:, 0], color=color, lw=1.0,
                    label=f"replay: {name}" if lab else None)
        ax.plot(rec[0, w, 1], rec[0, w, 0], "o", color="k", ms=3)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{result.starts_s.shape[0]} windows of {result.t_rel_s[-1]:.0f} s, each from PX4's state")
    idx = np.arange(result.starts_s.shape[0])
    series = [
        ("model", summary["variants"]["model"], "C3"),
        ("estimate_error", summary["variants"]["estimate_error"], "C1"),
        ("estimate_error_px4_yaw", summary["variants"]["estimate_error_px4_yaw"], "C2"),
        ("PX4 velocity integrated", summary["reference_dead_reckoning_reported_velocity"], "0.5"),
    ]
    width = 0.2
    for j, (name, stats, color) in enumerate(series):
        ax2.bar(idx + (j - 1.5) * width, stats["windows"]["pos_rmse_m"], width, color=color,
                label=f"{name} (median {stats['median']['pos_rmse_m']:.2f} m)")
    ax2.set_xticks(idx, [f"{s:.0f}" for s in result.starts_s], rotation=60, fontsize=7)
    ax2.set_xlabel("window start [s vehicle time]")
    ax2.set_ylabel("horizontal position RMSE over the window [m]")
    ax2.grid(alpha=0.3, axis="y")
    ax2.legend(fontsize=8, loc="upper left")
    fig.suptitle("Closed-loop replay of a PX4 SITL flight's setpoints through the simulated vehicle")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _table(out: dict) -> str:
    cols = ("pos_rmse_m", "vel_rmse_m_s", "vel_rmse_vs_dpos_m_s", "yaw_rmse_rad",
            "alt_rmse_m", "final_pos_err_m")
    rows = dict(out["variants"])
    rows["dead_reckoning"] = out["reference_dead_reckoning_reported_velocity"]
    lines = [f"{'variant':24s} " + " ".join(f"{c:>22s}" for c in cols) + "   (median / p95)"]
    for name, s in rows.items():
        lines.append(f"{name:24s} " + " ".join(
            f"{s['median'][c]:>11.3f} /{s['p95'][c]:>8.3f}" for c in cols))
    t = out["setpoint_timing"]
    lines.append(f"setpoint delay {t['delay_min_s']:.3f}-{t['delay_max_s']:.3f} s "
                 f"({t['mismatches_at_best']} of {t['targets_compared']} echoed targets differ)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", type=Path, default=DEFAULT_FLIGHT,
                    help="folder with telemetry.tlog and flight.jsonl")
    ap.add_argument("--window-s", type=float, default=10.0, help="replay window length")
    ap.add_argument("--smooth-s", type=float, default=1.0,
                    help="averaging span of the velocity-estimate error b")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--png", type=Path, default=None, help="write the figure here")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    try:
        flight = load_flight(args.flight)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc} (pass --flight DIR)", file=sys.stderr)
        return 2
    out, result = run(flight, args.window_s, args.smooth_s)
    if args.png is not None:
        plot(args.png, result, out)
        out["png"] = str(args.png)
    out["wall_s"] = round(time.perf_counter() - t_start, 2)
    print(json.dumps(out, indent=2) if args.json else _table(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
