"""How a real PX4 SITL vehicle brakes (also while yawing) against the shield's braking model.

    .venv/bin/python bench/px4_braking.py [--flight DIR ...] [--threshold-m 0.02]

Each DIR holds a runtime flight: ``flight.jsonl`` (one record per 0.5 s decision, written by
autonomy/runtime.py) and ``telemetry.tlog`` (PX4's MAVLink telemetry; only system 1
component 1 is read: LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED; the runtime's
own SET_POSITION_TARGET_LOCAL_NED is not in the log). Default: the shared PX4 SITL flights 1
and 3. Prints one JSON object.

Events. Every decision k at vehicle time t_k (PX4 time_boot_ms) with 2 s of flight after it
is an event. From t_k the model of autonomy/braking.py (``step_response`` with a
``BrakingConfig``) runs on a 0.02 s grid for 2 s; its velocity and displacement at 0.5, 1.0
and 2.0 s are compared with the measured ones. The setpoints fed to it are the ones the
runtime sent from t_k on, each taking effect ``delay_s`` after its decision (the previous one
stays until then), a body setpoint turning with the measured yaw as PX4 applies it. That is
the shield's own prediction with the schedule that was really flown: the shield's schedule
(hold for decision_period_s + delay_s, then setpoint zero, from ``predict_paths``) is what
was flown only where the next decisions stop; that literal prediction is ``shield_exact``.
A stop: the shield's setpoint speed drops to <= 0.05 m/s from >= 0.3 m/s (the sent speed
rarely does: it carries the runtime's velocity-error compensation, ~0.1-0.3 m/s;
``stops_by_sent`` counts those); a stop counts at a horizon only while the shield's setpoint
stays <= 0.05 m/s up to it. Turning: |mean measured yaw rate over the first 0.5 s| >= 0.05
rad/s. Reported per view and state (``px4_steady``, ``px4_observer``, ``shield_steady``,
``shield_exact``), for the stops and for all events, each turning / straight.

Controller state at t_k (thrust acceleration, integral): ``steady`` =
``ResponseState.steady(measured velocity, previous decision's setpoint)`` (as asked; wrong
where the vehicle is still accelerating); ``observer`` = the model run over the 1 s before
t_k on the flown setpoints, its velocity then replaced by the measured one (what the runtime's
shield does between decisions).

Views:
* ``px4`` (used for the fits): PX4's own velocity estimate (LOCAL_POSITION_NED vx, vy: what
  its controller tracks), the setpoints sent (``sent_m_s``; flight 1 predates it and sent the
  shield's setpoint), travel = the integral of that velocity.
* ``shield``: what the shield sees, only on flights that log ``sent_m_s`` (the runtime that
  compensates PX4's velocity error) and only while its estimator is healthy: the runtime's
  estimate velocity, the shield's setpoint (``setpoint[0]``, ``right_m_s``), travel = the
  change of LOCAL_POSITION_NED's position (the pose the room bridge ray-casts and collides
  with), speed measured = the estimate at the later decisions.

Frames and signs: local NED (north, east; m, m/s); body FRD at t_k (x forward, y right),
fixed over the event; yaw clockwise from north (rad), yaw rate + clockwise (rad/s). Travel at
horizon h: |d| of the measured displacement d; the prediction p's travel along it: p . d / |d|;
under-prediction = |d| - p . d / |d| (m; + = the vehicle went farther than predicted along
where it went, the unsafe sign); over-prediction = its negative; ratio = |d| / |p| (only where
|p| >= 0.05 m; < 1 = the model is conservative). Speeds in m/s; speed error = predicted -
measured.

Fit (px4 view, each state): a grid over delay_s, jerk_max_m_s3, response_tau_s and
response_margin (ki, drag at their defaults), on sets of (event, horizon) pairs: the stops at
0.5, 1, 2 s (braking); every decision at 0.5 s (the hold the shield predicts before braking);
``both`` (what the shield's hold-then-brake path relies on); every decision at all horizons
(the model's general fidelity, later setpoints included). ``conservative``: among the points
whose under-prediction never exceeds ``--threshold-m`` on the set, the smallest margin, then
the smallest delay, then the smallest median over-prediction (``closest``: the smallest
maximum when none qualifies); ``frontier``: per delay the smallest such margin;
``default_tau_jerk_delay_margin_over``: the same with tau and jerk at their defaults;
``least_squares``: the (tau, jerk, delay) at margin 1 with the smallest RMS velocity error
(the model that describes PX4 best); ``default``: the shield's defaults on the same set.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from autonomy.braking import BrakingConfig, ResponseState, predict_paths, step_response

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
DEFAULT_FLIGHTS = (SHARED_DATA / "px4-sitl-flight-1", SHARED_DATA / "px4-sitl-flight-3")

DT_S = 0.02
HORIZONS_S = (0.5, 1.0, 2.0)
WARM_S = 1.0  # the observer's run-in before t_k
STOP_FROM_M_S, STOP_TO_M_S = 0.3, 0.05
TURNING_RAD_S = 0.05
MIN_PREDICTED_M = 0.05  # ratios only where the prediction travels this far
MAX_GAP_S = 0.75  # decisions farther apart than this break an event
VIEWS = ("px4", "shield")
STATES = ("steady", "observer")

DELAYS_S = tuple(round(0.05 * i, 2) for i in range(9))  # 0 .. 0.4
JERKS_M_S3 = (1.0, 1.5, 2.0, 2.5, 3.0, 3.37, 4.0, 5.0, 6.0)
TAUS_S = (0.4, 0.5, 0.55, 0.6, 0.638, 0.7, 0.8, 0.9, 1.0)
MARGINS = tuple(round(1.0 + 0.05 * i, 2) for i in range(11))  # 1.0 .. 1.5


@dataclass
class Flight:
    """One flight: PX4 telemetry (time s, NED) and the runtime's decisions (body FRD)."""

    name: str
    lp_t: np.ndarray  # (M,) LOCAL_POSITION_NED
    lp_pos: np.ndarray  # (M, 2) north, east m
    lp_vel: np.ndarray  # (M, 2) m/s
    att_t: np.ndarray  # (A,) ATTITUDE
    yaw: np.ndarray  # (A,) unwrapped, rad
    tg_t: np.ndarray  # (P,) POSITION_TARGET_LOCAL_NED (may be empty)
    tg_vel: np.ndarray  # (P, 2) m/s
    t: np.ndarray  # (K,) decision times
    sent: np.ndarray  # (K, 2) forward, right m/s sent
    meant: np.ndarray  # (K, 2) the shield's setpoint
    rate_cmd: np.ndarray  # (K,) the shield's yaw rate, rad/s
    est_vel: np.ndarray  # (K, 2) the runtime's estimate (nan if none)
    healthy: np.ndarray  # (K,) estimator healthy at the decision
    has_sent: bool


def _unique_sorted(t: np.ndarray, *cols: np.ndarray) -> tuple[np.ndarray, ...]:
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([np.ones(min(1, t.size), bool), np.diff(t) > 0])
    return (t[keep], *(c[order][keep] for c in cols))


def load_flight(path: Path) -> Flight:
    lp, att, tg = [], [], []
    log = mavutil.mavlink_connection(str(path / "telemetry.tlog"))
    kinds = ["LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED"]
    while (m := log.recv_match(type=kinds)) is not None:
        if m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
            continue
        ts = m.time_boot_ms / 1000.0
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            lp.append((ts, m.x, m.y, m.vx, m.vy))
        elif kind == "ATTITUDE":
            att.append((ts, m.yaw))
        elif m.coordinate_frame == 1 and math.isfinite(m.vx) and math.isfinite(m.vy):
            tg.append((ts, m.vx, m.vy))
    lp_a, att_a = np.array(lp), np.array(att)
    tg_a = np.array(tg) if tg else np.zeros((0, 3))
    lp_t, lp_pos, lp_vel = _unique_sorted(lp_a[:, 0], lp_a[:, 1:3], lp_a[:, 3:5])
    att_t, yaw = _unique_sorted(att_a[:, 0], att_a[:, 1])
    tg_t, tg_vel = _unique_sorted(tg_a[:, 0], tg_a[:, 1:3])
    recs = [json.loads(line) for line in (path / "flight.jsonl").read_text().splitlines()
            if line.strip()]
    recs = [r for r in recs if "event" not in r and "setpoint" in r]
    has_sent = all(r.get("sent_m_s") is not None for r in recs)
    meant = np.array([[r["setpoint"][0], r.get("right_m_s") or 0.0] for r in recs], float)
    sent = np.array([r["sent_m_s"] for r in recs], float) if has_sent else meant.copy()
    nan2 = [math.nan, math.nan]
    est = np.array([[r["estimate"]["v_north_m_s"], r["estimate"]["v_east_m_s"]]
                    if r.get("estimate") else nan2 for r in recs], float)
    healthy = np.array([bool(r.get("estimate")) and "estimator_unhealthy"
                        not in r.get("interventions", []) for r in recs])
    return Flight(path.name, lp_t, lp_pos, lp_vel, att_t, np.unwrap(yaw), tg_t, tg_vel,
                  np.array([r["t_s"] for r in recs], float), sent, meant,
                  np.array([r["setpoint"][1] for r in recs], float), est, healthy, has_sent)


def to_body(v_ned: np.ndarray, psi: np.ndarray | float) -> np.ndarray:
    """NED (..., 2) -> body FRD (forward, right) at yaw ``psi``."""
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * v_ned[..., 0] + s * v_ned[..., 1],
                     -s * v_ned[..., 0] + c * v_ned[..., 1]], axis=-1)


def turned(v_body: np.ndarray, a: np.ndarray) -> np.ndarray:
    """A body vector of a vehicle that has turned by ``a`` (rad, + clockwise) since, in the
    earlier body frame (with ``a`` = yaw: body -> NED)."""
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * v_body[..., 0] - s * v_body[..., 1],
                     s * v_body[..., 0] + c * v_body[..., 1]], axis=-1)


@dataclass
class Events:
    """E events over all flights. Per view: initial and previous-setpoint body vectors (E, 2),
    setpoint schedules (D, E, N, 2) per delay (``warm_sp`` (D, E, W, 2) before t_k), measured
    displacement and velocity at the horizons (E, H, 2), whether the view applies (E,)."""

    flight: list[str]
    t: np.ndarray
    yaw_rate: np.ndarray  # (E,) mean measured over the first 0.5 s, rad/s
    stop: np.ndarray  # (E,) bool
    v0: dict
    prev_sp: dict
    sp: dict
    warm_v0: dict
    warm_sp: dict
    disp: dict
    vel: dict
    valid: dict
    shield_valid: np.ndarray  # (E, H) the shield's own schedule (hold, then zero) was flown
    meant_now: np.ndarray  # (E, 2) the shield's setpoint at t_k
    rate_cmd_now: np.ndarray  # (E,) its yaw rate


def _schedule(f: Flight, t0: float, offsets_s: np.ndarray, psi0: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Decision index (D, n) in force at t0 + offsets for each delay, and the yaw turned."""
    j = np.stack([np.searchsorted(f.t, t0 + offsets_s - d, side="right") - 1 for d in DELAYS_S])
    return np.maximum(j, 0), np.interp(t0 + offsets_s, f.att_t, f.yaw) - psi0


def build_events(flights: list[Flight]) -> Events:
    n = int(round(HORIZONS_S[-1] / DT_S))
    w = int(round(WARM_S / DT_S))
    h_idx = [int(round(h / DT_S)) for h in HORIZONS_S]
    tau = np.arange(n + 1) * DT_S
    mid = (np.arange(n) + 0.5) * DT_S
    warm_mid = (np.arange(w) + 0.5) * DT_S - WARM_S
    c: dict[str, list] = {}

    def add(key: str, value: object) -> None:
        c.setdefault(key, []).append(value)

    for f in flights:
        speed_meant = np.hypot(f.meant[:, 0], f.meant[:, 1])
        for k in range(2, len(f.t) - 1):
            t0 = f.t[k]
            last = np.searchsorted(f.t, t0 + HORIZONS_S[-1], side="right")
            if last >= len(f.t) or t0 + HORIZONS_S[-1] > f.lp_t[-1] \
                    or t0 - WARM_S - DELAYS_S[-1] < max(f.t[0], f.lp_t[0]) \
                    or np.diff(f.t[k - 2:last + 1]).max() > MAX_GAP_S:
                continue
            psi0 = float(np.interp(t0, f.att_t, f.yaw))
            v_b = to_body(np.stack([np.interp(t0 + tau, f.lp_t, f.lp_vel[:, i])
                                    for i in (0, 1)], -1), psi0)
            travel = np.concatenate([[[0.0, 0.0]],
                                     np.cumsum(0.5 * (v_b[1:] + v_b[:-1]) * DT_S, axis=0)])
            pos = np.stack([np.interp(t0 + tau, f.lp_t, f.lp_pos[:, i]) for i in (0, 1)], -1)
            j, rel = _schedule(f, t0, mid, psi0)
            jw, rel_w = _schedule(f, t0, warm_mid, psi0)
            add("flight", f.name)
            add("t", t0)
            add("rate", (np.interp(t0 + 0.5, f.att_t, f.yaw) - psi0) / 0.5)
            add("stop", speed_meant[k] <= STOP_TO_M_S and speed_meant[k - 1] >= STOP_FROM_M_S)
            for view, sp in (("px4", f.sent), ("shield", f.meant)):
                add(f"sp_{view}", turned(sp[j], rel))
                add(f"warm_sp_{view}", turned(sp[jw], rel_w))
                add(f"prev_{view}", sp[k - 1])
            add("v0_px4", v_b[0])
            add("warm_v0_px4", to_body(np.array([np.interp(t0 - WARM_S, f.lp_t, f.lp_vel[:, i])
                                                 for i in (0, 1)]), psi0))
            add("v0_shield", to_body(f.est_vel[k], psi0))
            add("warm_v0_shield", to_body(f.est_vel[k - 2], psi0))
            add("disp_px4", travel[h_idx])
            add("disp_shield", to_body(pos[h_idx] - pos[0], psi0))
            add("vel_px4", v_b[h_idx])
            vel_sh = np.full((len(HORIZONS_S), 2), np.nan)
            for i, h in enumerate(HORIZONS_S):
                jj = int(np.argmin(np.abs(f.t - (t0 + h))))
                if abs(f.t[jj] - t0 - h) < 0.05:
                    vel_sh[i] = to_body(f.est_vel[jj], psi0)
            add("vel_shield", vel_sh)
            add("valid_px4", True)
            add("valid_shield", f.has_sent and bool(f.healthy[k - 2:last + 1].all()))
            later = (f.t > t0) & (f.t < t0 + np.array(HORIZONS_S)[:, None] - 0.05)
            add("shield_valid", ~(later & (speed_meant > STOP_TO_M_S)).any(axis=1))
            add("meant", f.meant[k])
            add("rate_cmd", f.rate_cmd[k])
    a = {key: np.array(v) for key, v in c.items() if key != "flight"}

    def per_view(prefix: str, transpose: bool = False) -> dict:
        return {v: a[f"{prefix}_{v}"].transpose(1, 0, 2, 3) if transpose else a[f"{prefix}_{v}"]
                for v in VIEWS}

    return Events(c["flight"], a["t"], a["rate"], a["stop"].astype(bool), per_view("v0"),
                  per_view("prev"), per_view("sp", True), per_view("warm_v0"),
                  per_view("warm_sp", True), per_view("disp"), per_view("vel"),
                  {v: a[f"valid_{v}"].astype(bool) for v in VIEWS},
                  a["shield_valid"].astype(bool), a["meant"], a["rate_cmd"])


def simulate(ev: Events, view: str, cfg: BrakingConfig, state: str = "steady"
             ) -> tuple[np.ndarray, np.ndarray]:
    """The model's (displacement at margin 1, velocity), each (D, E, H, 2), one per delay."""
    sp = ev.sp[view]
    d = sp.shape[0]
    v0 = np.broadcast_to(np.nan_to_num(ev.v0[view]), (d, *ev.v0[view].shape))
    if state == "steady":
        st = ResponseState.steady(v0, np.broadcast_to(ev.prev_sp[view], v0.shape), cfg)
        thr, integ = st.thrust_m_s2, st.integral_m_s2
    else:  # the observer: the model over the flown setpoints, then the measured velocity
        warm = ev.warm_sp[view]
        wv = np.broadcast_to(np.nan_to_num(ev.warm_v0[view]), v0.shape)
        st = ResponseState.steady(wv, warm[:, :, 0], cfg)
        v, thr, integ = st.vel_m_s, st.thrust_m_s2, st.integral_m_s2
        for i in range(warm.shape[2]):
            v, thr, integ = step_response(v, thr, integ, warm[:, :, i], DT_S, cfg)
    v = v0.copy()
    h_idx = {int(round(h / DT_S)): i for i, h in enumerate(HORIZONS_S)}
    p = np.zeros_like(v)
    disp = np.empty((d, v.shape[1], len(HORIZONS_S), 2))
    vel = np.empty_like(disp)
    for i in range(sp.shape[2]):
        v, thr, integ = step_response(v, thr, integ, sp[:, :, i], DT_S, cfg)
        p = p + v * DT_S
        if i + 1 in h_idx:
            disp[:, :, h_idx[i + 1]] = p
            vel[:, :, h_idx[i + 1]] = v
    return disp, vel


def under_m(meas: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Measured travel minus the prediction's travel along it, (..., H)."""
    travel = np.linalg.norm(meas, axis=-1)
    u = meas / np.maximum(travel, 1e-9)[..., None]
    return travel - (pred * u).sum(axis=-1)


def _r(x: float) -> float | None:
    return None if not np.isfinite(x) else round(float(x), 3)


def compare(ev: Events, meas: np.ndarray, pred: np.ndarray, speed_m: np.ndarray,
            speed_p: np.ndarray, mask: np.ndarray) -> dict:
    """Per horizon over the events of ``mask`` (E, H): travel ratio, worst under-prediction
    (and where), median over-prediction, measured speed and the median speed error."""
    out = {}
    under = under_m(meas, pred)
    travel_p = np.linalg.norm(pred, axis=-1)
    ratio = np.linalg.norm(meas, axis=-1) / np.maximum(travel_p, 1e-9)
    for i, h in enumerate(HORIZONS_S):
        m = mask[:, i]
        if not m.any():
            out[f"{h:.1f}s"] = {"n": 0}
            continue
        rm = m & (travel_p[:, i] >= MIN_PREDICTED_M)
        worst = int(np.flatnonzero(m)[np.argmax(under[m, i])])
        sm = m & np.isfinite(speed_m[:, i])
        out[f"{h:.1f}s"] = {
            "n": int(m.sum()),
            "ratio_median": _r(np.median(ratio[rm, i])) if rm.any() else None,
            "ratio_max": _r(ratio[rm, i].max()) if rm.any() else None,
            "worst_under_m": _r(under[worst, i]),
            "worst_at": f"{ev.flight[worst]} t={ev.t[worst]:.2f}",
            "median_over_m": _r(np.median(-under[m, i])),
            "speed_measured_median": _r(np.median(speed_m[sm, i])) if sm.any() else None,
            "speed_error_median": _r(np.median(speed_p[sm, i] - speed_m[sm, i]))
            if sm.any() else None,
        }
    return out


def grouped(ev: Events, view: str, disp: np.ndarray, speed: np.ndarray,
            extra: np.ndarray | None = None) -> dict:
    """compare() of a prediction (displacement (E, H, 2), speed (E, H)) on the stops and on
    all events, each turning / straight; ``extra`` (E, H): only where true."""
    turning = np.abs(ev.yaw_rate) >= TURNING_RAD_S
    base = np.repeat(ev.valid[view][:, None], len(HORIZONS_S), axis=1)
    if extra is not None:
        base = base & extra
    speed_m = np.linalg.norm(ev.vel[view], axis=-1)
    sets = {"stop": ev.stop[:, None] & ev.shield_valid, "all": np.ones_like(base)}
    return {kind: {g: compare(ev, ev.disp[view], disp, speed_m, speed, base & sel & gm[:, None])
                   for g, gm in (("turning", turning), ("straight", ~turning))}
            for kind, sel in sets.items()}


def shield_exact(ev: Events, cfg: BrakingConfig) -> tuple[np.ndarray, np.ndarray]:
    """``predict_paths`` as the shield calls it at each decision (shield view, steady state):
    its setpoint held hold_s while turning at the commanded rate, then zero. Displacement
    (E, H, 2) with the margin and speed (E, H)."""
    speed = np.hypot(ev.meant_now[:, 0], ev.meant_now[:, 1])[:, None]
    offs = np.arctan2(ev.meant_now[:, 1], ev.meant_now[:, 0])[:, None]
    st = ResponseState.steady(np.nan_to_num(ev.v0["shield"]), ev.prev_sp["shield"], cfg)
    paths, spd = predict_paths(speed, ev.rate_cmd_now, st, replace(cfg, horizon_s=HORIZONS_S[-1]),
                               offs, with_speed=True)
    idx = [int(round(h / cfg.step_s)) for h in HORIZONS_S]
    return paths[:, 0, idx], spd[:, 0, idx]


def target_latency(f: Flight) -> dict | None:
    """When PX4's reported velocity target (POSITION_TARGET_LOCAL_NED) follows a setpoint that
    changed by >= 0.2 m/s, after the decision time (an upper bound: it streams at ~10 Hz)."""
    if f.tg_t.size == 0:
        return None
    lat = []
    sp_ned = turned(f.sent, np.interp(f.t, f.att_t, f.yaw))
    for k in range(1, len(f.t)):
        old, new = sp_ned[k - 1], sp_ned[k]
        if np.hypot(*(new - old)) < 0.2:
            continue
        for i in np.flatnonzero((f.tg_t > f.t[k] - 0.2) & (f.tg_t < f.t[k] + 0.5)):
            if np.hypot(*(f.tg_vel[i] - new)) < np.hypot(*(f.tg_vel[i] - old)):
                lat.append(f.tg_t[i] - f.t[k])
                break
    if not lat:
        return None
    a = np.array(lat)
    return {"n": len(a), "median_s": _r(np.median(a)), "max_s": _r(a.max())}


def grid_rows(ev: Events, state: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per (tau, jerk, delay) grid point (params (G, 3)), on the px4 view: the predicted
    travel along the measured displacement at margin 1 (G, E, H) m and the velocity error
    (G, E, H) m/s."""
    base = BrakingConfig()
    meas = ev.disp["px4"]
    u = meas / np.maximum(np.linalg.norm(meas, axis=-1), 1e-9)[..., None]
    params, alongs, verrs = [], [], []
    for tau_s in TAUS_S:
        for jerk in JERKS_M_S3:
            cfg = replace(base, response_tau_s=tau_s, jerk_max_m_s3=jerk)
            disp, vel = simulate(ev, "px4", cfg, state)
            alongs.append((disp * u[None]).sum(axis=-1).astype(np.float32))  # (D, E, H)
            verrs.append(np.linalg.norm(vel - ev.vel["px4"][None], axis=-1).astype(np.float32))
            params += [(tau_s, jerk, delay) for delay in DELAYS_S]
    return np.array(params), np.concatenate(alongs), np.concatenate(verrs)


def fit(ev: Events, params: np.ndarray, along: np.ndarray, verr: np.ndarray, sel: np.ndarray,
        threshold_m: float) -> dict:
    """The fits of the module docstring on the (event, horizon) pairs ``sel`` (E, H)."""
    travel = np.linalg.norm(ev.disp["px4"], axis=-1)[sel]
    a = along[:, sel]
    rows = []  # tau, jerk, delay, margin, max under, median over, p99 under, rms velocity error
    rms = np.sqrt(np.mean(verr[:, sel].astype(np.float64) ** 2, axis=1))
    for margin in MARGINS:
        under = travel[None] - margin * a
        rows.append(np.column_stack([params, np.full(len(params), margin), under.max(axis=1),
                                     np.median(-under, axis=1),
                                     np.percentile(under, 99, axis=1), rms]))
    r = np.concatenate(rows)

    def describe(i: int) -> dict:
        tau_s, jerk, delay, margin = (float(x) for x in r[i, :4])
        return {"response_tau_s": tau_s, "jerk_max_m_s3": jerk, "delay_s": delay,
                "response_margin": margin, "max_under_m": _r(r[i, 4]),
                "p99_under_m": _r(r[i, 6]), "median_over_m": _r(r[i, 5]),
                "rms_velocity_error_m_s": _r(r[i, 7])}

    out: dict = {"pairs": int(sel.sum())}
    ok = np.flatnonzero(r[:, 4] <= threshold_m)
    if ok.size:
        order = np.lexsort((r[ok, 5], r[ok, 2], r[ok, 3]))  # margin, then delay, then over
        out["conservative"] = describe(int(ok[order[0]]))
        frontier = []  # [delay, margin, tau, jerk, median over-prediction]
        for delay in DELAYS_S:
            g = ok[np.isclose(r[ok, 2], delay)]
            if g.size:
                i = int(g[np.lexsort((r[g, 5], r[g, 3]))[0]])
                frontier.append([delay, float(r[i, 3]), float(r[i, 0]), float(r[i, 1]),
                                 _r(r[i, 5])])
        out["frontier_delay_margin_tau_jerk_over"] = frontier
    else:
        out["conservative"] = None
        out["closest"] = describe(int(np.argmin(r[:, 4])))
    d = BrakingConfig()
    dyn = np.isclose(r[:, 0], d.response_tau_s) & np.isclose(r[:, 1], d.jerk_max_m_s3)
    at_default = []  # [delay, smallest margin, median over-prediction] at the default tau, jerk
    for delay in DELAYS_S:
        g = np.flatnonzero(dyn & np.isclose(r[:, 2], delay) & (r[:, 4] <= threshold_m))
        if g.size:
            i = int(g[np.argmin(r[g, 3])])
            at_default.append([delay, float(r[i, 3]), _r(r[i, 5])])
    out["default_tau_jerk_delay_margin_over"] = at_default
    m1 = np.flatnonzero(r[:, 3] == 1.0)
    out["least_squares"] = describe(int(m1[np.argmin(r[m1, 7])]))
    at = np.flatnonzero(dyn & np.isclose(r[:, 2], d.delay_s)
                        & np.isclose(r[:, 3], d.response_margin))
    out["default"] = describe(int(at[0])) if at.size else None
    return out


def stop_table(ev: Events, px4_speed: np.ndarray, sh_speed: np.ndarray,
               ex_speed: np.ndarray) -> list[list]:
    """Per stop: speed at the stop and 0.5 s later, measured vs predicted (default model)."""
    rows = []
    for e in np.flatnonzero(ev.stop):
        sh = ev.valid["shield"][e]
        rows.append([f"{ev.flight[e]} t={ev.t[e]:.2f}", _r(ev.yaw_rate[e]),
                     _r(np.linalg.norm(ev.v0["px4"][e])), _r(np.linalg.norm(ev.vel["px4"][e, 0])),
                     _r(px4_speed[e, 0]),
                     _r(np.linalg.norm(ev.v0["shield"][e])) if sh else None,
                     _r(np.linalg.norm(ev.vel["shield"][e, 0])) if sh else None,
                     _r(sh_speed[e, 0]) if sh else None, _r(ex_speed[e, 0]) if sh else None])
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flight", action="append", type=Path,
                    help="flight directory (flight.jsonl, telemetry.tlog); repeatable")
    ap.add_argument("--threshold-m", type=float, default=0.02,
                    help="largest under-prediction the conservative fit allows (m)")
    args = ap.parse_args(argv)
    started = time.perf_counter()
    flights = [load_flight(p) for p in (args.flight or DEFAULT_FLIGHTS)]
    ev = build_events(flights)
    cfg = BrakingConfig()
    di = DELAYS_S.index(round(cfg.delay_s, 2))
    pred = {}
    for view, state in (("px4", "steady"), ("px4", "observer"), ("shield", "steady")):
        d, v = simulate(ev, view, cfg, state)
        pred[view, state] = (d[di] * cfg.response_margin, np.linalg.norm(v[di], axis=-1))
    ex_d, ex_v = shield_exact(ev, cfg)
    turning = np.abs(ev.yaw_rate) >= TURNING_RAD_S
    out: dict = {
        "flights": [{
            "name": f.name, "decisions": len(f.t), "sent_logged": f.has_sent,
            "events": sum(n == f.name for n in ev.flight),
            "stops": int(sum(s for n, s in zip(ev.flight, ev.stop, strict=True) if n == f.name)),
            "stops_by_sent": int(np.sum((np.hypot(*f.sent[1:].T) <= STOP_TO_M_S)
                                        & (np.hypot(*f.sent[:-1].T) >= STOP_FROM_M_S))),
            "px4_target_latency_s": target_latency(f)} for f in flights],
        "events": {kind: {"turning": int((sel & turning).sum()),
                          "straight": int((sel & ~turning).sum()),
                          "shield_view": int((sel & ev.valid["shield"]).sum())}
                   for kind, sel in (("stop", ev.stop), ("all", np.ones_like(ev.stop)))},
        "default_model": {
            "config": {k: getattr(cfg, k) for k in (
                "response_tau_s", "response_ki_1_s2", "response_drag_1_s", "jerk_max_m_s3",
                "delay_s", "response_margin", "decision_period_s")},
            **{f"{view}_{state}": grouped(ev, view, *p) for (view, state), p in pred.items()},
            "shield_exact": grouped(ev, "shield", ex_d, ex_v, ev.shield_valid),
            "stop_speed_0p5s_columns": [
                "event", "yaw_rate_rad_s", "px4_v0", "px4_measured", "px4_predicted_steady",
                "shield_v0", "shield_measured", "shield_predicted_steady",
                "shield_exact_predicted"],
            "stop_speed_0p5s": stop_table(ev, pred["px4", "steady"][1],
                                          pred["shield", "steady"][1], ex_v),
        },
        "fit": {"criterion_m": args.threshold_m, "grid": {
            "delay_s": list(DELAYS_S), "jerk_max_m_s3": list(JERKS_M_S3),
            "response_tau_s": list(TAUS_S), "response_margin": list(MARGINS)}},
    }
    stops = ev.stop[:, None] & ev.shield_valid
    hold = np.zeros_like(stops)
    hold[:, 0] = True
    sets = {"stops_0.5_1_2s": stops, "every_decision_0.5s": hold, "both": stops | hold,
            "every_decision_0.5_1_2s": np.ones_like(stops)}
    for state in STATES:
        params, along, verr = grid_rows(ev, state)
        out["fit"][state] = {kind: fit(ev, params, along, verr, sel, args.threshold_m)
                             for kind, sel in sets.items()}
    out["run_time_s"] = round(time.perf_counter() - started, 1)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
