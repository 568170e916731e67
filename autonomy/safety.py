"""Safety layer between the policy and the setpoint stream.

``SafetyShield.filter`` takes the policy's setpoint (body forward velocity m/s, yaw rate
rad/s, positive = clockwise seen from above) and the situation, and returns what may be
flown. It may only slow down or stop, never add motion, with one exception that moves
only away from what the scan shows (the hold backoff below):

* **link loss** — no telemetry for ``link_loss_timeout_s`` wall seconds: action
  ``link_loss_action`` ("hold" default, or "land"), zero setpoint;
* **estimator unhealthy** — action "hold": the vehicle brakes (zero setpoint), and the
  range shield stays in force on the raw scan, which needs no estimate: when a fresh scan
  shows an obstacle closer than ``hold_clearance_m`` in any direction, the hold backs away
  from it (body frame, no yaw; intervention ``hold_backoff``) at ``hold_backoff_gain_per_s``
  times the intrusion (clearance minus the nearest range), at most ``hold_backoff_m_s``,
  provided the way out (``±forward_half_angle_deg`` around it) is clear for
  ``hold_clearance_m``. An autopilot's zero-velocity hold drifts with its own velocity
  error (PX4 SITL: up to 0.3 m/s for seconds, docs/estimator.md), so "brake and wait" alone
  can drift into a wall while the estimate re-initialises; the range feedback closes that
  loop without the estimate (a drift b settles at b / gain inside the clearance; gain x
  decision period 1.25 < 2 keeps that loop stable);
* **braking shield** (:mod:`autonomy.braking`) — the forward speed is cut to the largest
  one from which the predicted motion (the setpoint held for the decision period plus
  ``shield_delay_s``, then braking, from the estimated velocity and the observed controller
  state, with the estimated drift) keeps ``min_distance_m`` from every reading of the scan,
  in every direction: ``obstacle_slow`` (cut, not to 0) / ``obstacle_stop`` (to 0);
  ``no_range_data`` / ``stale_range_data`` when a sector without data, or a scan older than
  ``range_timeout_s`` (every sector then counts as without data), is what limits it. The
  yaw rate is kept (turning in place moves nothing, so a stop never deadlocks). When even
  braking now comes too close, the vehicle backs away from what is inside
  ``hold_clearance_m`` as the hold does (``obstacle_backoff``), at the speed the braking
  prediction admits along that way out (none: it stays);
* **people** — tracked moving obstacles (``SafetyInput.movers``, from
  :mod:`autonomy.perception`) are predicted at constant velocity along every candidate
  path (:func:`autonomy.braking.mover_clearance_m`): a cut they cause is ``person_slow`` /
  ``person_stop``; where even stopping lets one reach the vehicle (a person walking at a
  vehicle that stands still), the vehicle evades (``person_evade``: the second exception
  that adds motion, away from the person and clear of the scan);
* **geofence** — forward speed -> 0 when flying ``geofence_lookahead_s`` ahead would leave
  the room rectangle ``[north_min_m + margin, north_max_m - margin] x [east_min_m + margin,
  east_max_m - margin]`` (local NED, metres) and the move does not bring the vehicle back
  inside.

Every intervention is returned by name, logged (``logging`` at WARNING on its first
occurrence in a row) and counted in ``counts``.
"""

from __future__ import annotations

import functools
import logging
import math
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from autonomy.braking import (
    GUIDE_ANGLE_DEG,
    BrakingConfig,
    Movers,
    ResponseState,
    ScanArcs,
    admissible_speeds,
    clearance_with_drift,
    propagate_response,
)
from autonomy.observation import UINT16_UNKNOWN

log = logging.getLogger("uavnav.safety")

INTERVENTIONS = ("link_loss", "estimator_unhealthy", "hold_backoff", "obstacle_slide", "obstacle_slow",
                 "obstacle_stop", "obstacle_backoff", "no_range_data", "stale_range_data",
                 "person_slow", "person_stop", "person_evade", "geofence")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety layer; distances in metres, times in seconds.

    north_min_m .. east_max_m: geofence rectangle in the local NED frame (None = no fence).
    geofence_margin_m: keep this far inside the fence. geofence_lookahead_s: look ahead this
    long at the commanded forward speed. link_loss_timeout_s: wall seconds without telemetry.
    link_loss_action: "hold" or "land". range_timeout_s: vehicle seconds a range reading
    stays valid (older: every sector counts as without data).
    min_distance_m .. go_no_data: the braking shield (:class:`autonomy.braking.BrakingConfig`
    has their meaning: min_distance_m = vehicle radius + surface clearance, centre to
    obstacle at rest; clearance_per_speed_s = more centre distance per m/s of predicted
    speed; sigma_gain = more centre distance per metre of the estimate's position sigma;
    sigma_velocity_s = more centre distance per m/s of the estimate's velocity sigma (an
    unknown velocity error moves the vehicle that far before the next scan can tell);
    shield_delay_s = scan latency + transport; decision_period_s = how long a setpoint is
    held, set by the runtime from the bundle; response_* / jerk / accel = the vehicle's
    velocity response, defaults fitted to PX4 SIH). compensate_velocity_error_m_s: the setpoint
    sent is the decided one plus the estimated error of the autopilot's reported velocity, up
    to this much (0: off), so that the vehicle moves as decided instead of drifting with the
    error its controller holds (:func:`compensated_setpoint`). forward_half_angle_deg: width of the
    way out a backoff needs. hold_clearance_m, hold_backoff_gain_per_s, hold_backoff_m_s: during an
    estimator hold, back away from obstacles the raw scan shows closer than the clearance,
    at gain x intrusion, at most hold_backoff_m_s (0: brake only).
    """

    # the braking model's defaults are BrakingConfig's (fitted once, in one place)
    min_distance_m: float = BrakingConfig.min_distance_m
    clearance_per_speed_s: float = BrakingConfig.clearance_per_speed_s
    sigma_gain: float = 1.0
    sigma_velocity_s: float = 0.5
    shield_delay_s: float = BrakingConfig.delay_s
    decision_period_s: float = BrakingConfig.decision_period_s
    response_tau_s: float = BrakingConfig.response_tau_s
    response_ki_1_s2: float = BrakingConfig.response_ki_1_s2
    response_drag_1_s: float = BrakingConfig.response_drag_1_s
    jerk_max_m_s3: float = BrakingConfig.jerk_max_m_s3
    accel_max_m_s2: float = BrakingConfig.accel_max_m_s2
    response_margin: float = BrakingConfig.response_margin
    go_no_data: bool = BrakingConfig.go_no_data
    guide_angle_deg: float = GUIDE_ANGLE_DEG
    compensate_velocity_error_m_s: float = 0.3
    forward_half_angle_deg: float = 30.0
    range_timeout_s: float = 0.5
    north_min_m: float | None = None
    north_max_m: float | None = None
    east_min_m: float | None = None
    east_max_m: float | None = None
    geofence_margin_m: float = 0.3
    geofence_lookahead_s: float = 1.0
    link_loss_timeout_s: float = 0.5
    link_loss_action: str = "hold"
    hold_clearance_m: float = 0.7
    hold_backoff_gain_per_s: float = 2.5
    hold_backoff_m_s: float = 0.5

    def __post_init__(self) -> None:
        try:
            self.braking  # noqa: B018 - validates the braking-model fields
        except ValueError as exc:
            raise ValueError(str(exc).replace("BrakingConfig.", "SafetyConfig.")
                             .replace("shield delay", "shield_delay_s")) from None
        for name in ("forward_half_angle_deg", "range_timeout_s",
                     "geofence_lookahead_s", "link_loss_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"SafetyConfig.{name} must be a positive number, got {v!r}")
        if not 0 < self.forward_half_angle_deg <= 180:
            raise ValueError("SafetyConfig.forward_half_angle_deg must be in (0, 180]")
        if not (math.isfinite(self.geofence_margin_m) and self.geofence_margin_m >= 0):
            raise ValueError("SafetyConfig.geofence_margin_m must be >= 0")
        for name, hi in (("hold_clearance_m", 2.0), ("hold_backoff_gain_per_s", 4.0),
                         ("hold_backoff_m_s", 2.0), ("sigma_gain", 5.0),
                         ("sigma_velocity_s", 5.0)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 <= v <= hi):
                raise ValueError(f"SafetyConfig.{name} must be a number in [0, {hi:g}], got {v!r}")
        if self.link_loss_action not in ("hold", "land"):
            raise ValueError(
                f"SafetyConfig.link_loss_action must be 'hold' or 'land', got {self.link_loss_action!r}")
        bounds = (self.north_min_m, self.north_max_m, self.east_min_m, self.east_max_m)
        if any(b is not None for b in bounds):
            if any(b is None for b in bounds):
                raise ValueError("SafetyConfig geofence needs all of north/east min/max, or none")
            if not (self.north_min_m + 2 * self.geofence_margin_m < self.north_max_m
                    and self.east_min_m + 2 * self.geofence_margin_m < self.east_max_m):
                raise ValueError(
                    f"SafetyConfig geofence {bounds} is empty once the margin "
                    f"{self.geofence_margin_m} m is taken off; check min < max")

    @functools.cached_property
    def braking(self) -> BrakingConfig:
        """The braking shield's model (:class:`autonomy.braking.BrakingConfig`), built and
        validated once per config."""
        return BrakingConfig(
            min_distance_m=self.min_distance_m, clearance_per_speed_s=self.clearance_per_speed_s,
            delay_s=self.shield_delay_s,
            decision_period_s=self.decision_period_s, response_tau_s=self.response_tau_s,
            response_ki_1_s2=self.response_ki_1_s2, response_drag_1_s=self.response_drag_1_s,
            jerk_max_m_s3=self.jerk_max_m_s3, accel_max_m_s2=self.accel_max_m_s2,
            response_margin=self.response_margin, go_no_data=bool(self.go_no_data),
            guide_angle_rad=math.radians(self.guide_angle_deg))

    @property
    def has_geofence(self) -> bool:
        return self.north_min_m is not None

    @classmethod
    def for_room(cls, size_n_m: float, size_e_m: float, **kw: Any) -> SafetyConfig:
        """Geofence at the room rectangle [0, size_n_m] x [0, size_e_m]."""
        return cls(north_min_m=0.0, north_max_m=float(size_n_m), east_min_m=0.0,
                   east_max_m=float(size_e_m), **kw)


@dataclass(frozen=True)
class RangeScan:
    """One OBSTACLE_DISTANCE reading in body FRD: ``distances_cm`` (S,) uint16 semantics,
    element i centred at ``angle_offset_deg + i * increment_deg`` (clockwise from forward),
    ``t_s`` its vehicle time."""

    distances_cm: np.ndarray
    increment_deg: float
    angle_offset_deg: float
    max_distance_cm: float
    t_s: float

    @classmethod
    def from_obstacle_distance(cls, msg: Any, t_s: float) -> RangeScan:
        inc = float(getattr(msg, "increment_f", 0.0) or msg.increment)
        return cls(np.asarray(msg.distances, dtype=np.uint16), inc,
                   float(getattr(msg, "angle_offset", 0.0)), float(msg.max_distance), float(t_s))

    def bearings_deg(self) -> np.ndarray:
        """Centre bearing of each element (deg, clockwise from body forward, [0, 360))."""
        return np.mod(self.angle_offset_deg + self.increment_deg * np.arange(
            np.asarray(self.distances_cm).size), 360.0)

    def sector_min_m(self, half_angle_deg: float, centre_deg: float = 0.0) -> float:
        """Nearest known reading (m) within ±half_angle of ``centre_deg`` (clockwise from
        forward); inf if all free, NaN if no known reading lies there."""
        d = np.asarray(self.distances_cm)
        diff = np.abs(np.mod(self.bearings_deg() - centre_deg + 180.0, 360.0) - 180.0)
        sel = d[diff <= half_angle_deg + 1e-9]
        known = sel[sel < UINT16_UNKNOWN]
        if known.size == 0:
            return math.nan
        hits = known[known <= self.max_distance_cm]
        return float(hits.min()) / 100.0 if hits.size else math.inf


@dataclass(frozen=True)
class SafetyInput:
    """The situation at one decision: wall seconds since telemetry, estimator verdict,
    estimate (north, east m; yaw rad), newest range scan (or None), vehicle time t_s.

    For the braking shield: the estimated velocity (north, east m/s) and the estimated
    error of the velocity the autopilot reports (it holds that estimate, so the vehicle
    drifts by minus it); or, from a simulator, the exact body-frame ``response`` state; or a
    precomputed ``braking`` verdict (forward m/s, limited_by, clearance m, right m/s, slide
    rad) from a batched :func:`autonomy.braking.admissible_speeds`. ``sigma_position_m``:
    the estimator's 1-sigma position uncertainty (m), and ``sigma_velocity_m_s`` its
    velocity uncertainty (m/s): both widen the shield's margin.
    ``yaw_rate_rad_s``: the estimated yaw rate (+ clockwise): the prediction turns the
    body-frame setpoint from it towards the asked rate through the yaw response."""

    t_s: float
    telemetry_age_s: float
    estimator_healthy: bool
    pos_ne_m: tuple[float, float] | None = None
    yaw_rad: float | None = None
    scan: RangeScan | None = None
    estimator_reason: str = "ok"
    vel_ne_m_s: tuple[float, float] | None = None
    velocity_error_ne_m_s: tuple[float, float] | None = None
    response: ResponseState | None = None
    braking: tuple[float, str, float, float, float] | None = None
    sigma_position_m: float | None = None
    yaw_rate_rad_s: float | None = None
    sigma_velocity_m_s: float | None = None
    movers: MoverTracks | None = None


@dataclass(frozen=True)
class MoverTracks:
    """Tracked moving obstacles in the local NE frame: centres (M, 2) m, velocities (M, 2)
    m/s, keep-off radius (M,) m (the person's radius plus its position uncertainty) and
    velocity sigma (M,) m/s (the radius grows by it per second ahead)."""

    pos_ne_m: np.ndarray
    vel_ne_m_s: np.ndarray
    radius_m: np.ndarray
    sigma_vel_m_s: np.ndarray

    @classmethod
    def from_tracks(cls, tracks: list, predict: Any, t_s: float, sigma_gain: float
                    ) -> MoverTracks:
        """From tracks (:class:`autonomy.perception.Track`) predicted to ``t_s`` with
        ``predict(track, dt_s) -> (pos (2,), cov (2, 2))``: keep-off radius = the track's
        radius + ``sigma_gain`` x its largest position sigma then, velocity sigma = its
        largest velocity sigma."""
        pos, rad, sig = [], [], []
        for tr in tracks:
            at, cov = predict(tr, max(0.0, float(t_s) - tr.t_s))
            pos.append(at)
            rad.append(tr.radius_m + sigma_gain * _largest_sigma(cov))
            sig.append(_largest_sigma(np.asarray(tr.cov)[2:, 2:]))
        return cls(np.array(pos, dtype=np.float64).reshape(-1, 2),
                   np.array([tr.vel_ne_m_s for tr in tracks], dtype=np.float64).reshape(-1, 2),
                   np.array(rad, dtype=np.float64), np.array(sig, dtype=np.float64))

    def body(self, pos_ne_m: tuple[float, float], yaw_rad: float) -> Movers:
        """As :class:`autonomy.braking.Movers` of one vehicle at ``pos_ne_m``, ``yaw_rad``."""
        return Movers.from_ne(np.asarray(self.pos_ne_m, dtype=np.float64).reshape(1, -1, 2),
                              np.asarray(self.vel_ne_m_s, dtype=np.float64).reshape(1, -1, 2),
                              np.asarray(self.radius_m, dtype=np.float64).reshape(1, -1),
                              np.asarray(self.sigma_vel_m_s, dtype=np.float64).reshape(1, -1),
                              np.asarray(pos_ne_m, dtype=np.float64).reshape(1, 2),
                              np.array([float(yaw_rad)]))


def _largest_sigma(cov: np.ndarray) -> float:
    """Square root of the largest eigenvalue of a 2 x 2 covariance (m or m/s)."""
    return math.sqrt(max(0.0, float(np.linalg.eigvalsh(np.asarray(cov)).max())))


@dataclass(frozen=True)
class SafetyDecision:
    """What may be flown: ``action`` "fly" (send the setpoint), "hold" or "land".
    Body-frame velocity (forward, right m/s) and yaw rate (rad/s); ``right_m_s`` is only
    non-zero when a hold backs away from an obstacle."""

    action: str
    forward_m_s: float
    yaw_rate_rad_s: float
    interventions: tuple[str, ...] = ()
    reasons: tuple[str, ...] = ()
    right_m_s: float = 0.0


def compensated_setpoint(forward_m_s: float, right_m_s: float, yaw_rad: float | None,
                         velocity_error_ne_m_s: tuple[float, float] | None,
                         limit_m_s: float) -> tuple[float, float]:
    """The body (forward, right) setpoint to send so that the vehicle flies (forward, right):
    an autopilot holding its *estimated* velocity at the setpoint moves at setpoint minus its
    velocity error ``b``, so send setpoint + b (b from the estimator, NE, rotated into the
    body frame by ``yaw_rad``; at most ``limit_m_s``). Unchanged without an estimate."""
    if limit_m_s <= 0 or yaw_rad is None or velocity_error_ne_m_s is None:
        return forward_m_s, right_m_s
    bn, be = (float(v) for v in velocity_error_ne_m_s)
    norm = math.hypot(bn, be)
    if not math.isfinite(norm) or norm == 0.0:
        return forward_m_s, right_m_s
    scale = min(1.0, limit_m_s / norm)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (forward_m_s + scale * (c * bn + s * be), right_m_s + scale * (-s * bn + c * be))


@dataclass
class SafetyShield:
    """Stateful only in its counters and log de-duplication; see the module docstring."""

    config: SafetyConfig = field(default_factory=SafetyConfig)
    counts: Counter = field(default_factory=Counter)
    log_interventions: bool = True  # False: only counted (a training run's shields)
    _active: frozenset = field(default_factory=frozenset)
    # observer of the autopilot's velocity controller: (t, v, thrust, integral, setpoint)
    # in the local NE frame at the last decision
    _last: tuple | None = None
    _observed: ResponseState | None = None

    def filter(self, forward_m_s: float, yaw_rate_rad_s: float, s: SafetyInput,
               right_m_s: float = 0.0) -> SafetyDecision:
        """What may be flown of the body FRD setpoint (forward, right m/s; yaw rate rad/s,
        + clockwise) in situation ``s`` (module docstring)."""
        cfg = self.config
        found: list[tuple[str, str]] = []
        action = "fly"
        fwd, rate = float(forward_m_s), float(yaw_rate_rad_s)
        asked_right = float(right_m_s)
        if s.telemetry_age_s > cfg.link_loss_timeout_s:
            found.append(("link_loss", f"no telemetry for {s.telemetry_age_s:.2f} s"))
            action = cfg.link_loss_action
        elif not s.estimator_healthy:
            found.append(("estimator_unhealthy", s.estimator_reason))
            action = "hold"
        right = asked_right
        if action != "fly":
            fwd, right, rate = 0.0, 0.0, 0.0
            if action == "hold" and s.telemetry_age_s <= cfg.link_loss_timeout_s:
                backoff = self._backoff(s)
                if backoff is not None:
                    fwd, right, why = backoff
                    found.append(("hold_backoff", why))
        else:
            asked = math.hypot(fwd, right)
            v_fwd, limited, clear, v_right, slide = s.braking if s.braking is not None \
                else self._braking(fwd, right, rate, s)
            speed = math.hypot(v_fwd, v_right)
            what_dir = f"{math.degrees(math.atan2(right, fwd)):.0f} deg" if asked > 0 else ""
            if limited == "person_evade":
                found.append(("person_evade", f"a person would reach the vehicle standing "
                              f"still: evading at {speed:.2f} m/s towards "
                              f"{math.degrees(math.atan2(v_right, v_fwd)):.0f} deg"))
                fwd, right = v_fwd, v_right
            elif slide != 0.0:
                found.append(("obstacle_slide", f"{asked:.2f} m/s at {what_dir} blocked: "
                              f"sliding {math.degrees(slide):+.0f} deg, {speed:.2f} m/s"))
                fwd, right = v_fwd, v_right
            elif speed < asked - 1e-9:
                stale = s.scan is None or s.t_s - s.scan.t_s > cfg.range_timeout_s
                what = (f"{asked:.2f} -> {speed:.2f} m/s: braking from there keeps "
                        f"{clear:.2f} m" if math.isfinite(clear)
                        else f"{asked:.2f} -> {speed:.2f} m/s")
                if limited == "no_data":
                    age = "none yet" if s.scan is None else f"{s.t_s - s.scan.t_s:.2f} s old"
                    found.append(("stale_range_data", f"range data {age}: {what}") if stale
                                 else ("no_range_data", f"a sector without data: {what}"))
                elif limited == "person":
                    found.append(("person_stop" if speed <= 0.0 else "person_slow",
                                  f"a person's predicted path within reach: {what}"))
                else:
                    found.append(("obstacle_stop" if speed <= 0.0 else "obstacle_slow",
                                  f"obstacle within reach: {what} "
                                  f"(min {self._min_distance_m(s):.2f} m at rest)"))
                fwd, right = v_fwd, v_right
            if fwd == 0.0 and right == 0.0 and clear < self._min_distance_m(s):
                backoff = self._backoff(s)
                if backoff is not None:
                    # the way out goes through the braking prediction too: backing away
                    # from one jamb of a door must not fly into the other; when no speed
                    # along it is admissible (a drift carries the vehicle on), it is flown
                    # where its path keeps at least the distance stopping keeps. Inside the
                    # margin that is the geometric distance: the speed margin would count
                    # the backoff's own speed against it and leave the vehicle to its drift
                    b_fwd, _, _, b_right, _ = self._braking(backoff[0], backoff[1], 0.0, s)
                    if math.hypot(b_fwd, b_right) <= 0.0 and \
                            self._path_clearance_m(backoff[0], backoff[1], s, geometric=True) \
                            >= self._path_clearance_m(0.0, 0.0, s, geometric=True):
                        b_fwd, b_right = backoff[0], backoff[1]
                    if math.hypot(b_fwd, b_right) > 0.0:
                        fwd, right = b_fwd, b_right
                        rate = 0.0
                        found.append(("obstacle_backoff", backoff[2]))
            if cfg.has_geofence and s.pos_ne_m is not None and s.yaw_rad is not None \
                    and (fwd != 0.0 or right != 0.0):
                why = self._geofence(fwd, right, s.pos_ne_m, s.yaw_rad)
                if why:
                    found.append(("geofence", why))
                    fwd, right = 0.0, 0.0
        names = tuple(n for n, _ in found)
        for name, reason in found:
            self.counts[name] += 1
            if name not in self._active and self.log_interventions:
                log.warning("safety intervention %s at t=%.2f s: %s", name, s.t_s, reason)
        self._active = frozenset(names)
        self._remember(s, fwd, right)
        return SafetyDecision(action, fwd, rate, names, tuple(r for _, r in found), right)

    # ---------------------------------------------------------------- braking shield
    def compensated(self, d: SafetyDecision, s: SafetyInput) -> tuple[float, float]:
        """(forward, right) to send for decision ``d`` (see :func:`compensated_setpoint`);
        only when flying on a healthy estimate (a hold does not trust it, a link loss or a
        landing sends nothing new)."""
        if d.action != "fly":
            return d.forward_m_s, d.right_m_s
        return compensated_setpoint(d.forward_m_s, d.right_m_s, s.yaw_rad,
                                    s.velocity_error_ne_m_s,
                                    self.config.compensate_velocity_error_m_s)

    def _response(self, s: SafetyInput) -> ResponseState:
        """The body-frame response state: given, or observed from the estimate and the
        setpoints this shield let through (the controller's thrust and integral follow the
        model between decisions; the velocity is the estimate's)."""
        if s.response is not None:
            return s.response
        cfg = self.config.braking
        yaw = float(s.yaw_rad) if s.yaw_rad is not None else 0.0
        b = s.velocity_error_ne_m_s
        residual = 0.0 if b is None else max(
            0.0, 1.0 - self.config.compensate_velocity_error_m_s / max(math.hypot(*b), 1e-12))
        drift = np.zeros(2) if b is None else -residual * np.asarray(b, dtype=np.float64)
        last = self._last
        v = np.asarray(s.vel_ne_m_s, dtype=np.float64) if s.vel_ne_m_s is not None \
            else (last[4] if last is not None else np.zeros(2))
        if last is not None and 0.0 < s.t_s - last[0] <= 2.0:
            _, thr, integ = propagate_response(last[1], last[2], last[3], last[4] + drift,
                                               s.t_s - last[0], cfg)
        else:
            steady = ResponseState.steady(v[None], v[None] - drift, cfg, drift[None])
            thr, integ = steady.thrust_m_s2[0], steady.integral_m_s2[0]
        c, sn = math.cos(yaw), math.sin(yaw)
        to_body = np.array([[c, sn], [-sn, c]])
        rate = None if s.yaw_rate_rad_s is None or not math.isfinite(s.yaw_rate_rad_s) \
            else np.array([float(s.yaw_rate_rad_s)])
        flown = None if last is None else (to_body @ last[4])[None]
        return ResponseState((to_body @ v)[None], (to_body @ thr)[None], (to_body @ integ)[None],
                             (to_body @ drift)[None], rate, flown)

    def _margin_m(self, s: SafetyInput) -> float:
        """The estimate's share of the margin (m): sigma_gain x its position sigma plus
        sigma_velocity_s x its velocity sigma (unknown or non-finite: nothing)."""
        out = 0.0
        for sigma, gain in ((s.sigma_position_m, self.config.sigma_gain),
                            (s.sigma_velocity_m_s, self.config.sigma_velocity_s)):
            if sigma is not None and math.isfinite(sigma) and sigma > 0:
                out += gain * float(sigma)
        return out

    def _min_distance_m(self, s: SafetyInput) -> float:
        return self.config.min_distance_m + self._margin_m(s)

    def _arcs(self, s: SafetyInput) -> ScanArcs:
        """The scan's obstacle arcs, seen from where the vehicle is at the decision (it flew
        the estimated velocity and turned at the estimated yaw rate since the scan);
        ``self._observed`` must hold the response state."""
        cfg = self.config
        scan = s.scan
        stale = scan is None or s.t_s - scan.t_s > cfg.range_timeout_s
        if scan is None:
            return ScanArcs.from_scans(np.full(72, UINT16_UNKNOWN), 5.0, 0.0, 1000.0,
                                       cfg.braking, stale=True)
        arcs = ScanArcs.from_scans(scan.distances_cm, scan.increment_deg,
                                   scan.angle_offset_deg, scan.max_distance_cm,
                                   cfg.braking, stale=stale)
        age = 0.0 if stale else s.t_s - scan.t_s
        if s.response is None and 0.0 < age and self._observed is not None:
            travelled = self._observed.vel_m_s[0] * age
            turned = 0.0 if s.yaw_rate_rad_s is None or not math.isfinite(s.yaw_rate_rad_s) \
                else float(s.yaw_rate_rad_s) * age
            arcs = arcs.moved(np.array([travelled[0]]), np.array([travelled[1]]),
                              np.array([turned]))
        return arcs

    def _path_clearance_m(self, fwd: float, right: float, s: SafetyInput,
                          geometric: bool = False) -> float:
        """Clearance (m, beyond the speed margin; ``geometric``: the centre distance itself)
        of exactly the setpoint (forward, right) held, no yaw, then braking, on the
        decision's scan (after :meth:`_braking`, whose response state it reuses)."""
        if self._observed is None:
            self._observed = self._response(s)
        cfg = self.config.braking
        if geometric:
            cfg = replace(cfg, clearance_per_speed_s=0.0)
        _, _, clear = clearance_with_drift(np.array([[math.hypot(fwd, right)]]), np.zeros(1),
                                           self._observed, self._arcs(s), cfg,
                                           np.array([[math.atan2(right, fwd)]]))
        return float(clear[0, 0])

    def _braking(self, fwd: float, right: float, rate: float, s: SafetyInput
                 ) -> tuple[float, str, float, float, float]:
        cfg = self.config
        self._observed = self._response(s)
        arcs = self._arcs(s)
        movers = None
        if s.movers is not None and s.pos_ne_m is not None and s.yaw_rad is not None:
            movers = s.movers.body(s.pos_ne_m, s.yaw_rad)
        v = admissible_speeds(np.array([math.hypot(fwd, right)]), np.array([rate]), arcs,
                              self._observed, cfg.braking,
                              direction_rad=np.array([math.atan2(right, fwd)]),
                              margin_m=np.array([self._margin_m(s)]), movers=movers)
        return (float(v.forward_m_s[0]), v.limited_by[0], float(v.clearance_m[0]),
                float(v.right_m_s[0]), float(v.slide_rad[0]))

    def _remember(self, s: SafetyInput, fwd: float, right: float) -> None:
        """Keep the observer's state and the setpoint let through (local NE frame)."""
        if s.response is not None or s.yaw_rad is None:
            self._last = None
            return
        state = self._observed
        yaw = float(s.yaw_rad)
        c, sn = math.cos(yaw), math.sin(yaw)
        to_ne = np.array([[c, -sn], [sn, c]])
        sp = to_ne @ np.array([fwd, right])
        if state is None:
            v = np.asarray(s.vel_ne_m_s, dtype=np.float64) if s.vel_ne_m_s is not None else sp
            steady = ResponseState.steady(v[None], v[None], self.config.braking)
            thr, integ = steady.thrust_m_s2[0], steady.integral_m_s2[0]
        else:
            v, thr, integ = (to_ne @ state.vel_m_s[0], to_ne @ state.thrust_m_s2[0],
                             to_ne @ state.integral_m_s2[0])
        self._last = (float(s.t_s), v, thr, integ, sp)
        self._observed = None

    def _backoff(self, s: SafetyInput) -> tuple[float, float, str] | None:
        """(forward, right, reason) away from obstacles nearer than hold_clearance_m on a
        fresh raw scan, or None (brake only): towards the net push of the readings inside
        hold_clearance_m (each weighted by its intrusion), when the way out (the nearest
        reading within forward_half_angle_deg of it) has more room than the nearest reading;
        at hold_backoff_gain_per_s x the smaller of the nearest intrusion and the net push,
        at most hold_backoff_m_s. Like PX4's collision prevention, which pushes a vehicle
        inside its keep distance away along each bin (CollisionPrevention.hpp,
        _constrainAccelerationSetpoint: the scale goes negative below min_dist_to_keep), the
        opposite jambs of a door push against each other and centre the vehicle."""
        cfg = self.config
        scan = s.scan
        if cfg.hold_backoff_m_s <= 0 or scan is None or s.t_s - scan.t_s > cfg.range_timeout_s:
            return None
        d_cm = np.asarray(scan.distances_cm, dtype=np.float64)
        near = (d_cm < UINT16_UNKNOWN) & (d_cm <= scan.max_distance_cm) \
            & (d_cm / 100.0 < cfg.hold_clearance_m)
        if not near.any():
            return None
        bearing = np.radians(scan.bearings_deg()[near])
        weight = cfg.hold_clearance_m - d_cm[near] / 100.0
        push = -np.array([weight @ np.cos(bearing), weight @ np.sin(bearing)])
        if float(np.hypot(*push)) < 1e-6:
            return None  # boxed in evenly: stay put
        away_deg = math.degrees(math.atan2(push[1], push[0]))
        ahead = scan.sector_min_m(cfg.forward_half_angle_deg, away_deg)
        nearest = float(d_cm[near].min()) / 100.0
        if math.isnan(ahead) or ahead <= nearest:
            return None  # the way out has no more room than where the vehicle is
        unit = push / float(np.hypot(*push))
        # the push is the net intrusion: obstacles on opposite sides (the jambs of a door)
        # cancel, so the vehicle is centred gently between them, not thrown at one
        speed = min(cfg.hold_backoff_m_s, cfg.hold_backoff_gain_per_s
                    * min(cfg.hold_clearance_m - nearest, float(np.hypot(*push))))
        fwd, right = (float(v) for v in speed * unit)
        return fwd, right, (f"obstacle {nearest:.2f} m < {cfg.hold_clearance_m} m on the raw "
                            f"scan: backing away towards {away_deg:.0f} deg at {speed:.2f} m/s")

    def _geofence(self, fwd: float, right: float, pos: tuple[float, float], yaw: float
                  ) -> str | None:
        cfg = self.config
        m = cfg.geofence_margin_m
        lo = np.array([cfg.north_min_m + m, cfg.east_min_m + m])
        hi = np.array([cfg.north_max_m - m, cfg.east_max_m - m])
        p = np.asarray(pos, dtype=np.float64)
        c, sn = math.cos(yaw), math.sin(yaw)
        nxt = p + cfg.geofence_lookahead_s * np.array([c * fwd - sn * right, sn * fwd + c * right])

        def outside(q: np.ndarray) -> float:
            return float(np.maximum(np.maximum(lo - q, q - hi), 0.0).max())

        now, then = outside(p), outside(nxt)
        if then > 0.0 and then >= now:
            return (f"moving to ({nxt[0]:.2f}, {nxt[1]:.2f}) m leaves the geofence "
                    f"[{lo[0]:.2f}, {hi[0]:.2f}] x [{lo[1]:.2f}, {hi[1]:.2f}] m")
        return None
