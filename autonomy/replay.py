"""Replay a recorded flight offline through the runtime's own pipeline.

``replay(tlog, policy, goals)`` feeds every message of a telemetry log (what a link received,
:mod:`autonomy.link.tlog`) in file order into a :class:`ReplayLink` — the link's telemetry
half (target-system selection, newest message per type, the vehicle clock from
``time_boot_ms``, telemetry age on the recorded receive clock) — and from there into an
unmodified :class:`~autonomy.runtime.PolicyRuntime`: ``feed_pipeline`` (estimator, range
store), ``decide`` (observation, policy, safety shield). Nothing is sent anywhere; the
setpoints the runtime would command are recorded. Decisions are taken at the decision
times of the flight log when one is given (so each one can be set next to the logged one),
else every decision period once the vehicle is in OFFBOARD with a healthy estimate and a
range scan, as the runtime's loop does.

What is measured against the autopilot's own telemetry (PX4's LOCAL_POSITION_NED and
ATTITUDE, i.e. its EKF2 output): position error of the estimate predicted to each
LOCAL_POSITION_NED time *before* that message is fused (an honest one-step prediction, not
the posterior that has just absorbed it); velocity error of the estimated velocity and of
the estimated *reported* velocity (velocity + the modelled source error) against PX4's
reported one; yaw error at each ATTITUDE time. Gate rejections, re-initialisations and the
NIS of every update come from the estimator's own :class:`UpdateResult`s.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.estimator import EstimatorConfig, UpdateResult, VehicleEstimator
from autonomy.link.base import LinkError, TelemetryHub, VehicleLink
from autonomy.link.tlog import Tlog
from autonomy.link.topology import ROLE_AUTOPILOT, ROLE_RANGE
from autonomy.policy import Policy
from autonomy.runtime import FLIGHT_LOG, PolicyRuntime, RuntimeConfig, feed_pipeline
from autonomy.safety import SafetyShield

PX4_OFFBOARD = (6, 0)
SETTLE_S = 1.0  # errors are scored from this long after the estimator initialises


class ReplayLink(TelemetryHub, VehicleLink):
    """A vehicle link fed from a log: telemetry as a live link has it, no transport.

    Messages are routed by the component they came from exactly as a live link routes them
    (:mod:`autonomy.link.topology`: the autopilot's state from the autopilot alone, range
    data from every component of its system merged, duplicate frames dropped).
    ``telemetry_age_s`` is measured on the recorded receive clock. Commands raise
    :class:`LinkError`; ``set_velocity_body`` stores the setpoint in ``setpoint``.
    """

    def __init__(self) -> None:
        self._init_telemetry()
        self.target_system = 0
        self.now_wall_s = -math.inf
        self.setpoint: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._sent = 0

    def receive(self, msg: Any, wall_s: float) -> bool:
        """Take one recorded message; True when the link delivers it (the autopilot's own,
        or range data of a component of its system)."""
        self.now_wall_s = wall_s
        role = self._ingest(msg, duplicate_key=(msg.get_seq(), msg.get_crc()), now_s=wall_s)
        self.target_system = self.topology.target_system
        return role in (ROLE_AUTOPILOT, ROLE_RANGE)

    @property
    def telemetry_age_s(self) -> float:
        return self.now_wall_s - self._last_rx_wall

    async def connect(self, timeout_s: float = 10.0) -> None:
        return None

    async def close(self) -> None:
        return None

    def _offline(self, *_: Any) -> None:
        raise LinkError("a replay link is offline: it records setpoints but sends no commands")

    async def arm(self) -> None:
        self._offline()

    async def disarm(self) -> None:
        self._offline()

    async def takeoff(self) -> None:
        self._offline()

    async def land(self) -> None:
        self._offline()

    async def hold(self) -> None:
        self._offline()

    async def start_offboard(self) -> None:
        self._offline()

    async def stop_offboard(self) -> None:
        self._offline()

    async def get_param(self, name: str) -> float:
        self._offline()
        return math.nan

    async def set_param(self, name: str, value: float) -> float:
        self._offline()
        return math.nan

    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float) -> None:
        self.setpoint = (float(forward_m_s), float(right_m_s), float(down_m_s),
                         float(yaw_rate_rad_s))
        self._sent += 1

    @property
    def setpoints_sent(self) -> int:
        return self._sent


class _RecordingEstimator:
    """The runtime's estimator with every update's :class:`UpdateResult` kept."""

    def __init__(self, estimator: VehicleEstimator) -> None:
        self._est = estimator
        self.results: list[tuple[str, float, UpdateResult]] = []

    def update_local_position(self, t_s: float, *args: float) -> UpdateResult:
        res = self._est.update_local_position(t_s, *args)
        self.results.append(("local_position", t_s, res))
        return res

    def update_attitude(self, t_s: float, *args: float) -> UpdateResult:
        res = self._est.update_attitude(t_s, *args)
        self.results.append(("attitude", t_s, res))
        return res

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)


class _ReplayRuntime(PolicyRuntime):
    """PolicyRuntime whose log records are kept in memory instead of a file."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.records: list[dict[str, Any]] = []

    def _write(self, record: dict[str, Any]) -> None:
        self.records.append(record)


@dataclass
class ReplayReport:
    """Everything :func:`replay` measured; ``to_json()`` for machines, ``summary()`` for people."""

    tlog: str
    messages: dict[str, int]
    vehicle_time_s: tuple[float, float]
    estimator: dict[str, Any]
    gated_times_s: list[float]
    reset_times_s: list[float]
    unhealthy_spans: list[dict[str, Any]]
    errors: dict[str, float]
    nis: dict[str, dict[str, float]]
    decisions: dict[str, Any]
    series: dict[str, np.ndarray] = field(repr=False, default_factory=dict)
    records: list[dict[str, Any]] = field(repr=False, default_factory=list)
    """the replayed runtime's flight-log records (decisions and events), as it logs them"""

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("series")
        out.pop("records")
        return out

    def summary(self) -> str:
        e, d, s = self.errors, self.decisions, self.estimator
        lines = [
            f"replay of {self.tlog}: vehicle time {self.vehicle_time_s[0]:.1f}-"
            f"{self.vehicle_time_s[1]:.1f} s, {sum(self.messages.values())} messages",
            f"estimator: {s['fused']} fused, {s['gated']} gated, {s['resets']} "
            f"re-initialisations, {s['late_fused']} fused late, {s['late_dropped']} dropped; "
            f"unhealthy {e['unhealthy_fraction'] * 100:.1f} % of the time "
            f"({len(self.unhealthy_spans)} spans)",
            f"estimate vs the autopilot's: position RMSE {e['position_rmse_m']:.3f} m (max "
            f"{e['position_max_m']:.3f} m), reported-velocity RMSE "
            f"{e['reported_velocity_rmse_m_s']:.3f} m/s, yaw RMSE {e['yaw_rmse_rad']:.4f} rad",
        ]
        for kind, n in self.nis.items():
            lines.append(f"NIS {kind}: mean {n['mean']:.2f} (dim {n['dim']:.0f}), p95 "
                         f"{n['p95']:.2f}, max {n['max']:.2f}, gate {n['gate']:.2f}, "
                         f"{n['gated']:.0f} of {n['count']:.0f} gated")
        if d["count"]:
            lines.append(f"decisions: {d['count']}" + (
                f"; vs the flight log: same action {d['same_action']}/{d['compared']}, same "
                f"safety action {d['same_safety_action']}/{d['compared']}"
                if d["compared"] else "") + f"; interventions {d['interventions']}"
                + (f" (logged {d['logged_interventions']})" if d["compared"] else ""))
        return "\n".join(lines)


def read_flight_log(path: str | Path) -> list[dict[str, Any]]:
    """The runtime's flight.jsonl as a list of records; ValueError naming the bad line."""
    path = Path(path)
    out = []
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the flight log: {exc}") from None
    for no, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{no}: not a JSON record ({exc.msg}); is this a "
                             f"{FLIGHT_LOG} written by `uavnav fly`?") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("t_s"), int | float | None):
            raise ValueError(f"{path}:{no}: a flight-log record needs a numeric t_s")
        out.append(rec)
    return out


def goals_from_flight_log(records: list[dict[str, Any]]) -> list[tuple[float, float]]:
    """Goals of a logged flight: the ``offboard started`` event's list, else the goals that
    ``goal N reached`` events name, in order."""
    for rec in records:
        if rec.get("event") == "offboard started" and rec.get("goals_ne_m"):
            return [(float(n), float(e)) for n, e in rec["goals_ne_m"]]
    reached = [r for r in records if str(r.get("event", "")).endswith("reached")
               and "goal_ne_m" in r]
    return [(float(r["goal_ne_m"][0]), float(r["goal_ne_m"][1])) for r in reached]


def _nis_stats(results: list[tuple[str, float, UpdateResult]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for kind in sorted({k for k, _, _ in results}):
        rs = [r for k, _, r in results if k == kind and math.isfinite(r.nis)]
        if not rs:
            continue
        nis = np.array([r.nis for r in rs])
        out[kind] = {
            "count": float(nis.size), "dim": float(rs[0].dim_z), "gate": float(rs[0].gate),
            "mean": float(nis.mean()), "p50": float(np.percentile(nis, 50)),
            "p95": float(np.percentile(nis, 95)), "max": float(nis.max()),
            "gated": float(sum(r.status in ("gated", "reset") for r in rs)),
        }
    return out


def _unhealthy_spans(samples: list[tuple[float, bool, str]]) -> list[dict[str, Any]]:
    spans: list[dict[str, Any]] = []
    for t, ok, reason in samples:
        if ok:
            if spans and spans[-1]["end_s"] is None:
                spans[-1]["end_s"] = t
            continue
        kind = re.sub(r"\d+(\.\d+)?", "N", reason)  # "rejected 3 times" ~ "rejected 4 times"
        if not spans or spans[-1]["end_s"] is not None:
            spans.append({"start_s": t, "end_s": None, "reasons": [kind]})
        elif kind not in spans[-1]["reasons"]:
            spans[-1]["reasons"].append(kind)
    if spans and spans[-1]["end_s"] is None:
        spans[-1]["end_s"] = samples[-1][0]
    return spans


def _rms(a: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a else math.nan


def replay(
    tlog: Tlog,
    policy: Policy | None,
    goals: list[tuple[float, float]] | None = None,
    *,
    flight_log: list[dict[str, Any]] | None = None,
    estimator_config: EstimatorConfig | None = None,
    shield: SafetyShield | None = None,
    runtime_config: RuntimeConfig | None = None,
) -> ReplayReport:
    """Replay ``tlog`` (see the module docstring). ``policy`` None: estimator only."""
    link = ReplayLink()
    estimator = _RecordingEstimator(VehicleEstimator(estimator_config))
    logged = [r for r in (flight_log or []) if "event" not in r and "action" in r]
    if goals is None:
        goals = goals_from_flight_log(flight_log or [])
    runtime = None
    if policy is not None:
        if not goals:
            raise ValueError("replay needs the flight's goals to take decisions: pass them "
                             "(--goal N,E) or the flight log that names them")
        runtime = _ReplayRuntime(link, policy, goals, shield=shield, config=runtime_config,
                                 estimator=estimator)  # type: ignore[arg-type]
    counts: Counter = Counter()
    pos_err: list[float] = []
    vel_err: list[float] = []
    rep_vel_err: list[float] = []
    yaw_err: list[float] = []
    health: list[tuple[float, bool, str]] = []
    series: dict[str, list[Any]] = {k: [] for k in ("t", "px4_ne", "est_ne", "err")}
    init_t: float | None = None
    times = [float(r["t_s"]) for r in logged]
    next_i = 0
    next_t: float | None = None
    done = False
    t_first = t_last = None
    decision_log: list[tuple[dict[str, Any], dict[str, Any] | None]] = []
    for rec in tlog.messages:
        msg = rec.msg
        if not link.receive(msg, rec.wall_s):
            continue
        name = msg.get_type()
        counts[name] += 1
        t = link.vehicle_time_s
        if t is not None:
            t_first = t if t_first is None else t_first
            t_last = t
        scored = init_t is not None and t is not None and t >= init_t + SETTLE_S
        if name == "LOCAL_POSITION_NED" and msg.get_srcComponent() == 1:
            tm = msg.time_boot_ms / 1000.0
            if estimator.initialised and tm >= estimator.time_s:
                est = estimator.predict_to(tm)
                err = math.hypot(est.x[0] - msg.x, est.x[1] - msg.y)
                if scored:
                    pos_err.append(err)
                    vel_err.append(math.hypot(est.x[2] - msg.vx, est.x[3] - msg.vy))
                    bias = est.velocity_error_ne_m_s if est.velocity_error_ne_m_s is not None \
                        else np.zeros(2)
                    rep_vel_err.append(math.hypot(est.x[2] + bias[0] - msg.vx,
                                                  est.x[3] + bias[1] - msg.vy))
                series["t"].append(tm)
                series["px4_ne"].append((msg.x, msg.y))
                series["est_ne"].append((est.x[0], est.x[1]))
                series["err"].append(err)
        elif name == "ATTITUDE" and scored and estimator.time_s is not None:
            tm = msg.time_boot_ms / 1000.0
            if tm >= estimator.time_s:
                yaw = estimator.predict_to(tm).yaw_rad
                yaw_err.append(abs((yaw - msg.yaw + math.pi) % (2 * math.pi) - math.pi))
        if runtime is not None:
            runtime.feed(msg)
        else:
            feed_pipeline(estimator, msg, t)
        if init_t is None and estimator.initialised:
            init_t = estimator.time_s
        if name == "LOCAL_POSITION_NED" and estimator.initialised and t is not None:
            h = estimator.health(t)
            health.append((t, h.healthy, h.reason))
        if runtime is None or done or t is None:
            continue
        # decisions: at the logged times, else every period once flying offboard
        if logged:
            while next_i < len(times) and t >= times[next_i] - 1e-9 and not done:
                done = runtime.decide(times[next_i])
                decision_log.append((runtime.records[-1], logged[next_i]))
                next_i += 1
        elif link.flight_mode == PX4_OFFBOARD and estimator.initialised \
                and runtime._scan is not None:
            if next_t is None or t >= next_t - 1e-9:
                next_t = t + runtime.period_s if next_t is None or t - next_t > runtime.period_s \
                    else next_t + runtime.period_s
                done = runtime.decide(t)
                if not done:
                    decision_log.append((runtime.records[-1], None))
    if t_first is None:
        raise ValueError(f"{tlog.path}: no autopilot telemetry (no HEARTBEAT from component 1 "
                         "of an autopilot, or no message with time_boot_ms)")
    stats = asdict(estimator.stats)
    results = estimator.results
    gated_t = [t for _, t, r in results if r.status == "gated"]
    reset_t = [t for _, t, r in results if r.status == "reset"]
    unhealthy = sum(not ok for _, ok, _ in health)
    errors = {
        "position_rmse_m": _rms(pos_err), "position_max_m": max(pos_err, default=math.nan),
        "position_p95_m": float(np.percentile(pos_err, 95)) if pos_err else math.nan,
        "velocity_rmse_m_s": _rms(vel_err), "reported_velocity_rmse_m_s": _rms(rep_vel_err),
        "yaw_rmse_rad": _rms(yaw_err), "scored_positions": float(len(pos_err)),
        "unhealthy_fraction": unhealthy / len(health) if health else math.nan,
    }
    return ReplayReport(
        tlog=str(tlog.path), messages=dict(sorted(counts.items())),
        vehicle_time_s=(float(t_first), float(t_last)), estimator=stats,
        gated_times_s=gated_t, reset_times_s=reset_t, unhealthy_spans=_unhealthy_spans(health),
        errors=errors, nis=_nis_stats(results), decisions=_compare(decision_log, runtime),
        series={k: np.asarray(v) for k, v in series.items()}
        | {"gated": np.asarray(gated_t), "reset": np.asarray(reset_t)},
        records=runtime.records if runtime is not None else [],
    )


def _compare(pairs: list[tuple[dict[str, Any], dict[str, Any] | None]],
             runtime: _ReplayRuntime | None) -> dict[str, Any]:
    out: dict[str, Any] = {"count": len(pairs), "compared": 0, "same_action": 0,
                           "same_safety_action": 0, "differing": [],
                           "interventions": dict(runtime.shield.counts) if runtime else {},
                           "logged_interventions": {}, "actions": []}
    logged_iv: Counter = Counter()
    for mine, theirs in pairs:
        out["actions"].append([mine["t_s"], mine["action"], mine["safety_action"]])
        if theirs is None:
            continue
        out["compared"] += 1
        logged_iv.update(theirs.get("interventions", []))
        same_a = mine["action"] == theirs.get("action")
        same_s = mine["safety_action"] == theirs.get("safety_action")
        out["same_action"] += same_a
        out["same_safety_action"] += same_s
        if not (same_a and same_s) and len(out["differing"]) < 50:
            out["differing"].append({
                "t_s": mine["t_s"], "action": mine["action"], "logged_action": theirs.get("action"),
                "safety_action": mine["safety_action"],
                "logged_safety_action": theirs.get("safety_action"),
                "reasons": mine["reasons"], "logged_reasons": theirs.get("reasons", []),
            })
    out["logged_interventions"] = dict(logged_iv)
    return out


def plot_replay(report: ReplayReport, path: str | Path) -> None:
    """PNG: the estimate over the autopilot's track, and the position error over time with
    gate rejections, re-initialisations and unhealthy spans marked. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = report.series
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1, 1.6]})
    if s["t"].size:
        ax0.plot(s["px4_ne"][:, 1], s["px4_ne"][:, 0], "k-", lw=2.5, alpha=0.35,
                 label="autopilot LOCAL_POSITION_NED")
        ax0.plot(s["est_ne"][:, 1], s["est_ne"][:, 0], "C0-", lw=1, label="estimate (predicted)")
        ax1.plot(s["t"], s["err"] * 100.0, "C0-", lw=0.8, label="position error (cm)")
    ax0.set_xlabel("east (m)")
    ax0.set_ylabel("north (m)")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.legend(loc="best", fontsize=8)
    ax0.set_title("track")
    for span in report.unhealthy_spans:
        ax1.axvspan(span["start_s"], span["end_s"], color="C3", alpha=0.15, lw=0)
    for name, color, marker in (("gated", "C1", "|"), ("reset", "C3", "v")):
        if s[name].size:
            ax1.plot(s[name], np.zeros(s[name].size), marker, color=color, ms=12,
                     label=f"{name} ({s[name].size})")
    ax1.set_xlabel("vehicle time (s)")
    ax1.set_ylabel("cm")
    e = report.errors
    ax1.set_title(f"estimate vs autopilot: RMSE {e['position_rmse_m'] * 100:.1f} cm; "
                  f"{report.estimator['gated']} gated, {report.estimator['resets']} re-inits, "
                  f"unhealthy shaded")
    ax1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    tmp.replace(path)
