"""Braking-distance collision prevention: the largest forward speed from which the vehicle
can still stop clear of everything the range scan shows, in every direction.

PX4's Collision Prevention (src/lib/collision_prevention/CollisionPrevention.cpp, read for
this design) limits the commanded velocity per 10 deg bin: with ``d`` the bin's distance,
``stop = max(0, d - CP_DIST - v * (CP_DELAY + data age))``, the speed is at most
``min(MPC_XY_P * stop, computeMaxSpeedFromDistance(MPC_JERK_MAX, MPC_ACC_HOR, stop))``;
bins without data (or not updated within the range timeout) block the setpoint directions
they cover unless CP_GO_NO_DATA.

Here the vehicle's response is known — the velocity controller fitted to a PX4 SITL
recording (docs/simulation.md): ``a_sp = (v_sp - v) / tau + I``, ``dI/dt = ki (v_sp - v)``
(with tracking anti-windup), the thrust acceleration following ``a_sp`` at most ``jerk``
per second, linear drag — the setpoint is a body-frame forward speed with a yaw rate held
for a whole decision period, and the scan covers 360 deg. So instead of a per-direction
formula the shield *predicts* the motion:

1. from the estimated velocity and controller state, each candidate setpoint (forward speed
   ``s``, the asked yaw rate) is flown for the decision period plus ``delay_s`` (scan
   latency, transport), then the vehicle brakes (setpoint zero) for ``horizon_s``; an
   estimated drift (an autopilot that holds its *estimated* velocity moves at setpoint
   minus its velocity error) is added to every setpoint;
2. every point of that path must keep ``min_distance_m`` (vehicle radius plus margin,
   centre to obstacle) from every reading: a reading ``r`` in a sector of width ``w`` is an
   obstacle arc at ``r`` over that width (the nearest an obstacle in that sector can be);
   a sector without data (unknown, or the whole scan stale) is an arc at
   ``min_distance_m + no_data_travel_m``, so the vehicle may not move into it farther than
   that, unless ``go_no_data``;
3. the speed flown is the largest candidate ``s_k = asked * k / speed_steps`` whose path is
   clear; if none is (even braking now comes too close), it is 0 and the yaw rate stays
   (turning in place moves nothing, so a stop never deadlocks).

Everything is batched over N vehicles (the fast evaluation shields hundreds at once).
Frames: body FRD at the decision time (x forward, y right, m); bearings clockwise from
forward (rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UINT16_UNKNOWN = 65535


GUIDE_ANGLE_DEG = 30.0  # CP_GUIDE_ANG's default


@dataclass(frozen=True)
class BrakingConfig:
    """The shield's vehicle and sensor model; metres, seconds.

    min_distance_m: closest allowed approach of the vehicle centre to an obstacle the scan
        shows, at rest (PX4's CP_DIST; default: vehicle radius 0.3 m + surface clearance
        0.05 m). Where the predicted path is faster, the centre must keep
        ``clearance_per_speed_s`` x that speed more; callers add the estimate's uncertainty
        per vehicle (``margin_m`` of :func:`admissible_speeds`).
    clearance_per_speed_s: extra centre distance per m/s of predicted speed at each point of
        the path (a fast vehicle's tracking error and the scan's motion blur grow with speed;
        0.1 s: 0.2 m more at 2 m/s). A 0.9 m door (2 r + 0.3) passes centred below
        (0.45 - min_distance_m) / clearance_per_speed_s = 1 m/s.
    delay_s: scan latency and setpoint transport, added to the decision period (CP_DELAY).
    decision_period_s: how long a setpoint is held (the runtime sets the bundle's).
    response_tau_s, response_ki_1_s2, response_drag_1_s, jerk_max_m_s3, accel_max_m_s2: the
        velocity response (module docstring); defaults are the fit to PX4 SIH (tau_xy
        0.638 s, ki 0.431, drag 1.0 /s, jerk 3.37 m/s^3, tilt limit g tan 45 deg;
        simvehicle/physics/config.py). ``response_margin`` scales the predicted travel
        (the response of another airframe or autopilot differs; 1 = the fit exactly).
    horizon_s: the braking phase predicted; step_s: the prediction step.
    speed_steps: candidate speeds between 0 and the asked one (step asked / speed_steps).
    go_no_data: let the vehicle move into sectors without data (CP_GO_NO_DATA).
    no_data_travel_m: how far it may move into them otherwise.
    guide_angle_rad: a cut setpoint may slide up to this far to either side (CP_GUIDE_ANG,
        PX4's default 30 deg); 0: never.
    yaw_tau_s, yaw_acc_max_rad_s2: the yaw rate follows the asked one through a first-order
        lag with limited yaw acceleration (the fit to PX4 SIH: 0.486 s, 0.379 rad/s^2), from
        the vehicle's present yaw rate when the state has one; a body-frame velocity
        setpoint turns with the body as it yaws (PX4 rotates each streamed body setpoint by
        the yaw it has then).
    mover_horizon_s: tracked moving obstacles (people, :class:`Movers`) are predicted at
        constant velocity this far ahead; a path must keep ``min_distance_m`` from each
        along it (the next decisions can still react beyond it: 2 s is a decision, the
        delay and the next decision's brake with room left).
    mover_margin_m: more distance kept from a mover than from a wall (m): a person turns,
        speeds up and steps aside where a constant-velocity prediction does not.
    evade_speed_m_s, evade_directions: when even stopping lets a mover reach the vehicle
        (a person walking at it), the vehicle evades: the direction (of ``evade_directions``
        round the body, at this speed or half of it) whose path keeps farthest from the
        movers while it keeps clear of the scan.
    drift_tau_s: the estimated drift (minus the autopilot's velocity error) decays with this
        correlation time along the prediction, the error's own (docs/estimator.md). Paths
        are checked with and without it, so a drift away from an obstacle is never relied on.
    """

    min_distance_m: float = 0.35
    clearance_per_speed_s: float = 0.1
    delay_s: float = 0.1
    decision_period_s: float = 0.5
    response_tau_s: float = 0.638
    response_ki_1_s2: float = 0.431
    response_drag_1_s: float = 1.0
    jerk_max_m_s3: float = 3.37
    accel_max_m_s2: float = 9.81
    response_margin: float = 1.1
    horizon_s: float = 3.0
    step_s: float = 0.05
    speed_steps: int = 4
    go_no_data: bool = False
    no_data_travel_m: float = 0.1
    guide_angle_rad: float = math.radians(GUIDE_ANGLE_DEG)
    drift_tau_s: float = 2.5
    yaw_tau_s: float = 0.486
    yaw_acc_max_rad_s2: float = 0.379
    mover_horizon_s: float = 2.0
    mover_margin_m: float = 0.3
    evade_speed_m_s: float = 1.5
    evade_directions: int = 16

    def __post_init__(self) -> None:
        for name in ("min_distance_m", "decision_period_s", "response_tau_s", "accel_max_m_s2",
                     "jerk_max_m_s3", "response_margin", "horizon_s", "step_s", "drift_tau_s", "yaw_tau_s",
                     "yaw_acc_max_rad_s2", "mover_horizon_s", "evade_speed_m_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"BrakingConfig.{name} must be a positive number, got {v!r}")
        for name in ("delay_s", "no_data_travel_m", "response_ki_1_s2", "response_drag_1_s",
                     "guide_angle_rad", "clearance_per_speed_s", "mover_margin_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"BrakingConfig.{name} must be a number >= 0, got {v!r}")
        for name in ("speed_steps", "evade_directions"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"BrakingConfig.{name} must be an integer >= 1, got {v!r}")
        if self.response_margin < 1.0:
            raise ValueError("BrakingConfig.response_margin must be >= 1 (it only adds travel)")

    @property
    def hold_s(self) -> float:
        return self.decision_period_s + self.delay_s


@dataclass(frozen=True)
class ScanArcs:
    """Obstacle arcs of N scans, padded to S sectors: bearing (N, S) rad, range (N, S) m
    (inf = nothing there), no_data (N, S), half width (N, S) rad."""

    bearing_rad: np.ndarray
    range_m: np.ndarray
    no_data: np.ndarray
    half_width_rad: np.ndarray

    @classmethod
    def from_scans(cls, distances_cm: np.ndarray, increment_deg: np.ndarray | float,
                   angle_offset_deg: np.ndarray | float, max_distance_cm: np.ndarray | float,
                   config: BrakingConfig, stale: np.ndarray | bool = False) -> ScanArcs:
        """Arcs of N OBSTACLE_DISTANCE readings (N, 72) — only the sectors that cover 360 deg
        once; ``stale`` (N,): nothing in that scan is trusted, every sector is without data."""
        d = np.atleast_2d(np.asarray(distances_cm, dtype=np.float64))
        n, s = d.shape
        inc = np.broadcast_to(np.asarray(increment_deg, dtype=np.float64), (n,))
        if not (np.isfinite(inc).all() and (inc > 0).all()):
            raise ValueError(f"scan increments {inc.tolist()} deg must be positive")
        off = np.broadcast_to(np.asarray(angle_offset_deg, dtype=np.float64), (n,))
        dmax = np.broadcast_to(np.asarray(max_distance_cm, dtype=np.float64), (n,))
        idx = np.arange(s)
        covers = idx[None, :] < np.ceil(360.0 / inc - 1e-9)[:, None]
        bearing = np.radians(np.mod(off[:, None] + inc[:, None] * idx[None, :], 360.0))
        unknown = (d >= UINT16_UNKNOWN) | np.broadcast_to(
            np.asarray(stale, dtype=bool).reshape(-1, 1), (n, s))
        hit = ~unknown & (d <= dmax[:, None])
        rng = np.full((n, s), np.inf)
        rng[hit] = d[hit] / 100.0
        nd = unknown & covers & (not config.go_no_data)
        rng[nd] = config.min_distance_m + config.no_data_travel_m
        rng[~covers] = np.inf
        return cls(bearing, rng, nd, np.broadcast_to(np.radians(inc)[:, None] / 2.0, (n, s)).copy())

    def take(self, rows: np.ndarray) -> ScanArcs:
        return ScanArcs(self.bearing_rad[rows], self.range_m[rows], self.no_data[rows],
                        self.half_width_rad[rows])

    def moved(self, forward_m: np.ndarray, right_m: np.ndarray, turned_rad: np.ndarray) -> ScanArcs:
        """The same obstacles seen from where each vehicle is now: it moved (forward, right)
        in its body frame at scan time and turned by ``turned_rad`` since (clockwise +).
        Arc widths keep their length; arcs the vehicle has come within 1 cm of stay there."""
        fx = np.asarray(forward_m, dtype=np.float64).reshape(-1, 1)
        fy = np.asarray(right_m, dtype=np.float64).reshape(-1, 1)
        dpsi = np.asarray(turned_rad, dtype=np.float64).reshape(-1, 1)
        finite = np.isfinite(self.range_m)
        r = np.where(finite, self.range_m, 0.0)
        x = r * np.cos(self.bearing_rad) - fx
        y = r * np.sin(self.bearing_rad) - fy
        r2 = np.maximum(np.hypot(x, y), 0.01)
        bearing = np.mod(np.arctan2(y, x) - dpsi, 2 * math.pi)
        half = np.minimum(self.half_width_rad * np.where(finite, r, 1.0) / r2, math.pi / 2)
        obstacle = finite & ~self.no_data  # "no data" stays relative to the vehicle
        return ScanArcs(np.where(obstacle, bearing, self.bearing_rad),
                        np.where(obstacle, r2, self.range_m), self.no_data,
                        np.where(obstacle, half, self.half_width_rad))


@dataclass(frozen=True)
class ResponseState:
    """Body-frame (N, 2) [forward, right] state of N vehicles at the decision time:
    velocity (m/s), thrust acceleration and controller integral (m/s^2), and the drift
    (m/s) added to every setpoint (minus the autopilot's velocity error; zeros if unknown);
    ``yaw_rate_rad_s`` (N,) the present yaw rate (+ clockwise; None: the asked rate is
    taken as reached at once); ``setpoint_m_s`` (N, 2) the body setpoint being flown, which
    stays in force for ``delay_s`` until the new one takes effect (None: the new one from
    the start; PX4 SITL shows a new setpoint 0.02-0.07 s after the decision)."""

    vel_m_s: np.ndarray
    thrust_m_s2: np.ndarray
    integral_m_s2: np.ndarray
    drift_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray | None = None
    setpoint_m_s: np.ndarray | None = None

    @classmethod
    def steady(cls, vel_m_s: np.ndarray, setpoint_m_s: np.ndarray, config: BrakingConfig,
               drift_m_s: np.ndarray | None = None) -> ResponseState:
        """The controller state a vehicle flying ``vel_m_s`` under ``setpoint_m_s`` (both
        (N, 2)) has once its thrust settled: thrust = drag * v, integral = thrust - e / tau."""
        v = np.atleast_2d(np.asarray(vel_m_s, dtype=np.float64))
        sp = np.atleast_2d(np.asarray(setpoint_m_s, dtype=np.float64))
        thrust = config.response_drag_1_s * v
        drift = np.zeros_like(v) if drift_m_s is None else np.atleast_2d(drift_m_s)
        return cls(v, thrust, thrust - (sp + drift - v) / config.response_tau_s, drift,
                   setpoint_m_s=sp)

    def take(self, rows: np.ndarray) -> ResponseState:
        return ResponseState(self.vel_m_s[rows], self.thrust_m_s2[rows],
                             self.integral_m_s2[rows], self.drift_m_s[rows],
                             None if self.yaw_rate_rad_s is None else self.yaw_rate_rad_s[rows],
                             None if self.setpoint_m_s is None else self.setpoint_m_s[rows])


@dataclass(frozen=True)
class Movers:
    """Tracked moving obstacles (people) of N vehicles, padded to M, in each vehicle's
    decision-time body frame [forward, right]: position (N, M, 2) m, velocity (N, M, 2) m/s,
    ``radius_m`` (N, M) how far the vehicle's *surface distance* is counted from the track's
    centre (the person's radius plus its position uncertainty; 0 = padding), and
    ``sigma_vel_m_s`` (N, M) the velocity uncertainty: the radius grows by it per second of
    prediction (:func:`mover_clearance_m`)."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    radius_m: np.ndarray
    sigma_vel_m_s: np.ndarray

    @classmethod
    def from_ne(cls, pos_ne_m: np.ndarray, vel_ne_m_s: np.ndarray, radius_m: np.ndarray,
                sigma_vel_m_s: np.ndarray, vehicle_ne_m: np.ndarray, yaw_rad: np.ndarray
                ) -> Movers:
        """From the local NE frame: tracks (N, M, 2) / (N, M), vehicles at (N, 2) with yaw
        (N,) rad (clockwise from north)."""
        p = np.asarray(pos_ne_m, dtype=np.float64) - np.asarray(
            vehicle_ne_m, dtype=np.float64)[:, None, :]
        v = np.asarray(vel_ne_m_s, dtype=np.float64)
        c = np.cos(np.asarray(yaw_rad, dtype=np.float64))[:, None]
        s = np.sin(np.asarray(yaw_rad, dtype=np.float64))[:, None]

        def body(a: np.ndarray) -> np.ndarray:
            return np.stack([c * a[..., 0] + s * a[..., 1], -s * a[..., 0] + c * a[..., 1]],
                            axis=-1)

        return cls(body(p), body(v), np.asarray(radius_m, dtype=np.float64),
                   np.asarray(sigma_vel_m_s, dtype=np.float64))

    @property
    def count(self) -> int:
        return int(self.radius_m.shape[1])

    def take(self, rows: np.ndarray) -> Movers:
        return Movers(self.pos_m[rows], self.vel_m_s[rows], self.radius_m[rows],
                      self.sigma_vel_m_s[rows])

    def within_m(self, horizon_s: float) -> np.ndarray:
        """Nearest surface of each vehicle's movers now, less what they walk in
        ``horizon_s`` (N,) m: inf without movers."""
        d = np.hypot(self.pos_m[..., 0], self.pos_m[..., 1]) - self.radius_m \
            - (np.hypot(self.vel_m_s[..., 0], self.vel_m_s[..., 1]) + self.sigma_vel_m_s) \
            * horizon_s
        return np.where(self.radius_m > 0.0, d, np.inf).min(axis=1, initial=np.inf)


def mover_clearance_m(paths: np.ndarray, movers: Movers, config: BrakingConfig,
                      extra_m: np.ndarray | None = None) -> np.ndarray:
    """Smallest distance (N, C) from each path (N, C, K, 2), its point k at time
    ``k * step_s``, to its movers' surfaces over the first ``mover_horizon_s``: each mover at
    constant velocity, its radius grown by ``mover_margin_m`` and by ``sigma_vel_m_s`` per
    second; less ``extra_m``
    (N, C, K) at each point when given. inf without movers."""
    n, c, k = paths.shape[:3]
    if movers.count == 0:
        return np.full((n, c), np.inf)
    kk = min(k, int(math.floor(config.mover_horizon_s / config.step_s + 1e-9)) + 1)
    t = np.arange(kk) * config.step_s
    at = movers.pos_m[:, None, :, :] + movers.vel_m_s[:, None, :, :] * t[None, :, None, None]
    rel = paths[:, :, :kk, None, :] - at[:, None]  # (N, C, K', M, 2)
    grow = movers.radius_m[:, None, :] + config.mover_margin_m \
        + movers.sigma_vel_m_s[:, None, :] * t[None, :, None]
    d = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2) - grow[:, None]
    if extra_m is not None:
        d = d - extra_m[:, :, :kk, None]
    d = np.where((movers.radius_m > 0.0)[:, None, None, :], d, np.inf)
    return d.min(axis=(2, 3))


def _norm2(a: np.ndarray) -> np.ndarray:
    """|a| over the last axis of (..., 2), kept as (..., 1): the sum of the two squares, as
    ``np.linalg.norm`` computes it (the same bits) without its per-call overhead."""
    x, y = a[..., :1], a[..., 1:]
    return np.sqrt(x * x + y * y)


def step_response(v: np.ndarray, thr: np.ndarray, integ: np.ndarray, sp: np.ndarray, dt: float,
                  config: BrakingConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step ``dt`` of the velocity response (arrays (..., 2), any frame): setpoint
    ``sp``; returns the new (velocity, thrust acceleration, integral)."""
    cfg = config
    e = sp - v
    a_sp = e / cfg.response_tau_s + integ
    norm = _norm2(a_sp)
    if norm.max(initial=0.0) <= cfg.accel_max_m_s2:
        # within the tilt limit (nearly always): a_lim = a_sp, no anti-windup term (the
        # same numbers the general form gives, x * 1.0 and y - 0.0 being exact)
        a_lim = a_sp
        integ = integ + cfg.response_ki_1_s2 * e * dt
    else:
        a_lim = a_sp * np.minimum(1.0, cfg.accel_max_m_s2 / np.maximum(norm, 1e-12))
        integ = integ + cfg.response_ki_1_s2 * (e - 2.0 * cfg.response_tau_s * (a_sp - a_lim)) * dt
    da = a_lim - thr
    dn = _norm2(da)
    thr = thr + da * np.minimum(1.0, cfg.jerk_max_m_s3 * dt / np.maximum(dn, 1e-12))
    v = v + (thr - cfg.response_drag_1_s * v) * dt
    return v, thr, integ


def propagate_response(v: np.ndarray, thr: np.ndarray, integ: np.ndarray, sp: np.ndarray,
                       duration_s: float, config: BrakingConfig
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The response state after ``duration_s`` under a constant setpoint (the shield's
    observer of the autopilot's controller between decisions)."""
    steps = max(1, int(math.ceil(duration_s / config.step_s - 1e-9)))
    dt = duration_s / steps
    for _ in range(steps):
        v, thr, integ = step_response(v, thr, integ, sp, dt, config)
    return v, thr, integ


def predict_paths(speeds_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray, state: ResponseState,
                  config: BrakingConfig, offsets_rad: np.ndarray | None = None,
                  with_speed: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Positions (N, C, K, 2) in each vehicle's decision-time body frame along candidate c:
    ``speeds_m_s[n, c]`` in the body direction ``offsets_rad[n, c]`` (0 = forward, + = to
    the right, the direction turning with the body at ``yaw_rate_rad_s[n]``) for the hold,
    then braking. ``with_speed``: also the speed (N, C, K) m/s at each point."""
    cfg = config
    speeds = np.atleast_2d(np.asarray(speeds_m_s, dtype=np.float64))
    n, c = speeds.shape
    offs = np.zeros((n, c)) if offsets_rad is None else np.broadcast_to(
        np.asarray(offsets_rad, dtype=np.float64), (n, c))
    rate = np.broadcast_to(np.asarray(yaw_rate_rad_s, dtype=np.float64).reshape(-1), (n,))
    dt = cfg.step_s
    hold = int(math.ceil(cfg.hold_s / dt - 1e-9))
    steps = hold + int(math.ceil(cfg.horizon_s / dt - 1e-9))

    # the setpoint being flown stays until the new one takes effect (delay_s)
    prior = None if state.setpoint_m_s is None else np.asarray(state.setpoint_m_s,
                                                               dtype=np.float64)
    late = 0 if prior is None else int(round(cfg.delay_s / dt))
    # the yaw response and the drift do not depend on the candidate: their sequences
    # first, then every setpoint of the prediction at once; the time loop only steps the
    # velocity response
    r0 = rate if state.yaw_rate_rad_s is None else np.broadcast_to(
        np.asarray(state.yaw_rate_rad_s, dtype=np.float64).reshape(-1), (n,))
    mids = _yaw_midpoints(rate, r0, steps, cfg)  # (N, steps) rad, turned mid-step
    decay = math.exp(-dt / cfg.drift_tau_s)
    drift = np.asarray(state.drift_m_s, dtype=np.float64)
    drifts = np.zeros((n, steps, 2))
    if np.any(drift != 0.0):
        for k in range(steps):
            drift = drift * decay
            drifts[:, k] = drift
    # the hold's setpoints (hold, N, C, 2) at once; braking flies the drift alone
    sp = np.empty((hold, n, c, 2))
    drift_t = np.moveaxis(drifts, 1, 0)[:, :, None, :]  # (steps, N, 1, 2)
    if late:
        m = mids[:, :late].T[:, :, None, None]
        c_, s_ = np.cos(m), np.sin(m)
        px, py = prior[None, :, None, :1], prior[None, :, None, 1:]
        sp[:late] = np.concatenate([c_ * px - s_ * py, s_ * px + c_ * py], axis=-1) \
            + drift_t[:late]
    heading = mids[:, late:hold].T[:, :, None] + offs[None, :, :]
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    sp[late:hold] = speeds[None, :, :, None] * direction + drift_t[late:hold]

    def rows(x: np.ndarray) -> np.ndarray:
        return np.repeat(np.asarray(x, dtype=np.float64)[:, None, :], c, axis=1)

    v, thr, integ = rows(state.vel_m_s), rows(state.thrust_m_s2), rows(state.integral_m_s2)
    out = np.empty((n, c, steps + 1, 2))
    out[:, :, 0] = 0.0
    speed = np.empty((n, c, steps + 1)) if with_speed else None
    if speed is not None:
        speed[:, :, 0] = _norm2(v)[..., 0]
    p = np.zeros((n, c, 2))
    gain = dt * cfg.response_margin
    for k in range(steps):
        v, thr, integ = step_response(v, thr, integ, sp[k] if k < hold else drift_t[k], dt, cfg)
        p = p + v * gain
        out[:, :, k + 1] = p
        if speed is not None:
            speed[:, :, k + 1] = _norm2(v)[..., 0]
    return (out, speed) if speed is not None else out


def _yaw_midpoints(rate: np.ndarray, rate_now: np.ndarray, steps: int, cfg: BrakingConfig
                   ) -> np.ndarray:
    """Yaw (N, steps) rad turned by the middle of each prediction step, the yaw rate going
    from ``rate_now`` towards ``rate`` (N,) through the fitted lag with limited yaw
    acceleration. A few vehicles step in Python floats (the same IEEE arithmetic, without
    numpy's per-call cost), many as arrays."""
    dt = cfg.step_s
    acc = cfg.yaw_acc_max_rad_s2 * dt
    gain = dt / cfg.yaw_tau_s
    n = rate.shape[0]
    mids = np.empty((n, steps))
    if n <= 16:
        for i in range(n):
            r_now, psi, target = float(rate_now[i]), 0.0, float(rate[i])
            row = mids[i]
            for k in range(steps):
                r_next = r_now + min(max((target - r_now) * gain, -acc), acc)
                row[k] = psi + 0.25 * (r_now + r_next) * dt
                psi = psi + 0.5 * (r_now + r_next) * dt
                r_now = r_next
        return mids
    r_now = np.array(rate_now, dtype=np.float64)
    psi = np.zeros(n)
    for k in range(steps):
        r_next = r_now + np.clip((rate - r_now) * gain, -acc, acc)
        mids[:, k] = psi + 0.25 * (r_now + r_next) * dt
        psi = psi + 0.5 * (r_now + r_next) * dt
        r_now = r_next
    return mids


def clearance_m(paths: np.ndarray, arcs: ScanArcs, within_m: float = math.inf,
                extra_m: np.ndarray | None = None) -> np.ndarray:
    """Smallest distance (N, C) from each path's points (N, C, K, 2) to its scan's arcs,
    less ``extra_m`` (N, C, K) at each point when given (a speed-dependent margin).

    For a point inside an arc's circle the nearest point of the region behind the arc lies
    on the arc: | |p| - r | when the point's bearing is within the arc, else the distance to
    the nearer end. With ``within_m``, only distances below it are exact (an arc farther than
    the path's reach plus ``within_m`` is left out; the result is then >= within_m).

    Computed as squared distances from projections: with ``u`` a unit vector, ``|p - r u|^2
    = |p|^2 + r^2 - 2 r (p . u)``; the bearing is within the arc when ``p . u_centre >= |p|
    cos(half width)``, and the nearer end is the one with the larger projection. One batched
    matrix product gives every point's projections on every arc's centre and ends."""
    n, c, k = paths.shape[:3]
    out = np.full((n, c), np.inf)
    px, py = paths[..., 0], paths[..., 1]
    rho2 = px * px + py * py  # (N, C, K)
    reach = np.sqrt(rho2.max(axis=(1, 2)))  # (N,)
    relevant = np.isfinite(arcs.range_m) & (arcs.range_m <= reach[:, None] + within_m)
    counts = relevant.sum(axis=1)
    m = int(counts.max(initial=0))
    if m == 0:
        return out
    # the relevant arcs of each row first; padding arcs lie far beyond every point
    order = np.argsort(~relevant, axis=1, kind="stable")[:, :m]
    take = np.take_along_axis
    b = take(arcs.bearing_rad, order, axis=1)  # (N, M)
    hw = take(arcs.half_width_rad, order, axis=1)
    r = np.where(take(relevant, order, axis=1), take(arcs.range_m, order, axis=1), 1e30)
    ang = np.concatenate([b, b - hw, b + hw], axis=1)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (N, 2, 3M)
    proj = np.matmul(paths.reshape(n, c * k, 2), dirs)  # (N, CK, 3M)
    rho = np.sqrt(rho2).reshape(n, c * k, 1)
    inside = proj[..., :m] >= rho * np.cos(hw)[:, None, :]
    nearest = np.where(inside, rho, np.maximum(proj[..., m:2 * m], proj[..., 2 * m:]))
    q = (r * r)[:, None, :] - (2.0 * r)[:, None, :] * nearest
    d = np.sqrt(np.maximum(rho2.reshape(n, c * k) + q.min(axis=2), 0.0)).reshape(n, c, k)
    d[counts == 0] = np.inf
    if extra_m is not None:
        d = d - extra_m
    return d.min(axis=2)


@dataclass(frozen=True)
class BrakingVerdicts:
    """Per vehicle: the admissible body velocity (forward, right m/s), the clearance of its
    path beyond the speed margin (m), and what limited it: "" (nothing), "obstacle" or
    "no_data" (the nearer arc to the asked path); ``slide_rad`` how far the setpoint was
    turned to slide along an obstacle (0: along the asked direction)."""

    forward_m_s: np.ndarray
    clearance_m: np.ndarray
    limited_by: list[str]
    right_m_s: np.ndarray | None = None
    slide_rad: np.ndarray | None = None  # how far the setpoint was turned (0: not)


def _speed_margin(speed: np.ndarray, config: BrakingConfig) -> np.ndarray:
    """The centre distance (N, C, K) m each path point needs beyond min_distance_m: the
    speed there x clearance_per_speed_s (none at the start: the vehicle is where it is)."""
    extra = config.clearance_per_speed_s * speed
    extra[..., 0] = 0.0
    return extra


def clearance_with_drift(speeds: np.ndarray, rate: np.ndarray, state: ResponseState, arcs: ScanArcs,
                    config: BrakingConfig, offsets: np.ndarray | None = None,
                    within_m: float | None = None, movers: Movers | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(paths with the drift, their speed margins, clearance (N, C)): the smallest of the
    paths' clearances with and without the estimated drift (a drift is counted only where it
    hurts) and, when the asked yaw rate differs from the present one, with the fitted yaw
    response and with the asked rate reached at once; each less the speed margin of its
    points. With ``movers``, the clearance is also that from the predicted movers
    (:func:`mover_clearance_m`) where it is smaller."""
    within = config.min_distance_m if within_m is None else within_m
    n = state.vel_m_s.shape[0]
    rate_n = np.broadcast_to(np.asarray(rate, dtype=np.float64).reshape(-1), (n,))
    variants = [state]
    if np.any(state.drift_m_s != 0.0):
        variants.append(ResponseState(state.vel_m_s, state.thrust_m_s2, state.integral_m_s2,
                                      np.zeros_like(state.drift_m_s), state.yaw_rate_rad_s,
                                      state.setpoint_m_s))
    if state.yaw_rate_rad_s is not None and np.any(
            np.abs(rate_n - state.yaw_rate_rad_s) > 0.05):
        # the yaw response brackets: as fitted (lag, limited acceleration) and the asked
        # rate at once (a real PX4 turns faster than the SIH fit); the worse path counts.
        # "At once" is a present rate equal to the asked one (the lag then has nothing to do)
        # (per vehicle: one whose rate is already within 0.05 rad/s of the asked one keeps
        # its own, so a vehicle's verdict does not depend on the others in the batch)
        present = np.asarray(state.yaw_rate_rad_s, dtype=np.float64).reshape(-1)
        variants.append(ResponseState(state.vel_m_s, state.thrust_m_s2, state.integral_m_s2,
                                      state.drift_m_s,
                                      np.where(np.abs(rate_n - present) > 0.05, rate_n, present),
                                      state.setpoint_m_s))
    # every variant in one prediction (vehicles stacked): the prediction's time loop is the
    # shield's cost, not the width of its arrays
    k = len(variants)
    stacked = ResponseState(*(None if any(getattr(v, f) is None for v in variants) else
                              np.concatenate([np.asarray(getattr(v, f)) for v in variants])
                              for f in ("vel_m_s", "thrust_m_s2", "integral_m_s2", "drift_m_s",
                                        "yaw_rate_rad_s", "setpoint_m_s")))
    sp = np.atleast_2d(np.asarray(speeds, dtype=np.float64))
    offs = None if offsets is None else np.broadcast_to(np.asarray(offsets, dtype=np.float64),
                                                        sp.shape)
    all_paths, all_speed = predict_paths(
        np.concatenate([sp] * k), np.concatenate([rate_n] * k), stacked, config,
        None if offs is None else np.concatenate([offs] * k), with_speed=True)
    clear = None
    paths = extra = None
    for j in range(k):
        p2, s2 = all_paths[j * n:(j + 1) * n], all_speed[j * n:(j + 1) * n]
        e2 = _speed_margin(s2, config)
        c2 = clearance_m(p2, arcs, within + float(e2.max(initial=0.0)), e2)
        if movers is not None and movers.count:
            c2 = np.minimum(c2, mover_clearance_m(p2, movers, config, e2))
        if j == 0:
            paths, extra, clear = p2, e2, c2
        else:
            clear = np.minimum(clear, c2)
    return paths, extra, clear


def admissible_speeds(asked_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray, arcs: ScanArcs,
                      state: ResponseState, config: BrakingConfig,
                      direction_rad: np.ndarray | None = None,
                      margin_m: np.ndarray | None = None,
                      movers: Movers | None = None) -> BrakingVerdicts:
    """Largest candidate speed in [0, asked] per vehicle, along the asked body direction
    ``direction_rad`` (0 = forward, + = to the right; default forward), whose predicted path
    stays ``min_distance_m + margin_m`` (plus the speed margin at each point) clear of its
    arcs; 0 when none does (module docstring). ``margin_m`` (N,): each vehicle's extra centre
    distance (the estimate's uncertainty; default 0). With ``guide_angle_rad`` > 0, a
    vehicle whose speed is cut may instead slide: the setpoint turned up to that angle to
    either side (the yaw rate unchanged), when that makes more progress along the asked
    direction (speed x cos angle), as PX4's CP_GUIDE_ANG.

    ``movers``: tracked people, predicted along each path (``mover_horizon_s``); a cut they
    cause is ``limited_by`` "person". Where even stopping lets one reach the vehicle, it
    evades (``evade_speed_m_s``): ``limited_by`` "person_evade", the body velocity the
    evasion flies."""
    cfg = config
    asked = np.maximum(0.0, np.asarray(asked_m_s, dtype=np.float64).reshape(-1))
    n = asked.size
    rate = np.broadcast_to(np.asarray(yaw_rate_rad_s, dtype=np.float64).reshape(-1), (n,))
    dirn = np.zeros(n) if direction_rad is None else np.broadcast_to(
        np.asarray(direction_rad, dtype=np.float64).reshape(-1), (n,))
    margin = np.zeros(n) if margin_m is None else np.broadcast_to(
        np.maximum(0.0, np.asarray(margin_m, dtype=np.float64).reshape(-1)), (n,))
    k = np.arange(cfg.speed_steps, -1, -1, dtype=np.float64)
    fractions = k / cfg.speed_steps  # asked first
    out_speed = np.where(np.abs(np.cos(dirn)) < 1e-12, 0.0, asked * np.cos(dirn))
    out_right = np.where(np.abs(np.sin(dirn)) < 1e-12, 0.0, asked * np.sin(dirn))
    out_slide = np.zeros(n)
    out_clear = np.full(n, np.inf)
    limited = [""] * n
    min_d = cfg.min_distance_m + margin
    # only vehicles with something within reach need a prediction
    v_now = np.linalg.norm(state.vel_m_s, axis=1)
    reach = (1.0 + asked) * (cfg.hold_s + cfg.horizon_s) * cfg.response_margin \
        + v_now * cfg.horizon_s + min_d + cfg.clearance_per_speed_s * (asked + v_now)
    close = (arcs.range_m < reach[:, None]).any(axis=1)
    if movers is not None and movers.count:
        close |= movers.within_m(cfg.mover_horizon_s) < reach
    else:
        movers = None
    near = np.flatnonzero(close)
    if near.size == 0:
        return BrakingVerdicts(out_speed, out_clear, limited, out_right, out_slide)
    sub, st, r = arcs.take(near), state.take(near), rate[near]
    mv = None if movers is None else movers.take(near)
    within = float(min_d[near].max())
    # already closer than min_distance_m to something: a path may not come closer than now
    start = clearance_m(np.zeros((near.size, 1, 1, 2)), sub, within)[:, 0]
    need = np.minimum(min_d[near], start - 0.01)[:, None]
    # the asked setpoint first, alone: most vehicles fly it as asked, and only the others
    # need the slower and the sliding candidates (the verdicts are those of predicting
    # every candidate of every vehicle at once: each vehicle's prediction is its own)
    paths, extra, asked_clear = clearance_with_drift(asked[near, None], r, st, sub, cfg,
                                                     dirn[near, None], within, mv)
    mv_asked = np.full(near.size, np.inf) if mv is None else \
        mover_clearance_m(paths, mv, cfg, extra)[:, 0]
    nd_arcs = ScanArcs(sub.bearing_rad, np.where(sub.no_data, sub.range_m, np.inf), sub.no_data,
                       sub.half_width_rad)
    nd_clear = clearance_m(paths, nd_arcs, within + float(extra.max(initial=0.0)), extra)[:, 0]
    ok_asked = asked_clear[:, 0] >= need[:, 0]
    last = fractions.size - 1  # the zero speed
    first_ok = np.where(ok_asked, 0, last)
    best = np.where(ok_asked, asked[near], 0.0)
    best_clear = asked_clear[:, 0].copy()  # a hover's candidates all fly its own path
    offset = np.zeros(near.size)
    redo = np.flatnonzero(~ok_asked & (asked[near] > 0.0))
    slides = cfg.guide_angle_rad > 0
    if redo.size:
        rows_n = near[redo]
        speeds = asked[rows_n, None] * fractions[None, 1:]
        offs = np.repeat(dirn[rows_n, None], last, axis=1)
        if slides:
            # the slide candidates in the same prediction (one time loop for all of them)
            angles = np.array([0.5, -0.5, 1.0, -1.0]) * cfg.guide_angle_rad
            c_ang = np.repeat(angles, fractions.size)
            c_frac = np.tile(fractions, angles.size)
            speeds = np.concatenate([speeds, asked[rows_n, None] * c_frac[None, :]], axis=1)
            offs = np.concatenate([offs, dirn[rows_n, None] + c_ang[None, :]], axis=1)
        _, _, clear_all = clearance_with_drift(speeds, r[redo], st.take(redo), sub.take(redo),
                                               cfg, offs, within,
                                               None if mv is None else mv.take(redo))
        clear = np.concatenate([asked_clear[redo], clear_all[:, :last]], axis=1)
        ok = clear >= need[redo]
        k = np.where(ok.any(axis=1), ok.argmax(axis=1), last)
        rows = np.arange(redo.size)
        first_ok[redo] = k
        best[redo] = asked[rows_n] * fractions[k]
        best_clear[redo] = clear[rows, k]
        if slides:
            # cut (k > 0 here): slide where that makes more progress along the asked way
            sp2 = asked[rows_n, None] * c_frac[None, :]
            clear2 = clear_all[:, last:]
            gain = np.where(clear2 >= need[redo], sp2 * np.cos(c_ang)[None, :], -1.0)
            pick = gain.argmax(axis=1)
            better = gain[rows, pick] > best[redo] + 0.05 * asked[rows_n]
            for j in np.flatnonzero(better):
                jj = redo[j]
                best[jj], offset[jj] = sp2[j, pick[j]], c_ang[pick[j]]
                best_clear[jj] = clear2[j, pick[j]]
    evade = None
    if mv is not None:
        stuck = np.flatnonzero((best <= 0.0) & (best_clear < need[:, 0]))
        if stuck.size:
            evade = _evasions(stuck, r, st, sub, mv, need[:, 0], within, cfg)
    for j, i in enumerate(near):
        if evade is not None and j in evade:
            f, rt, clear_j = evade[j]
            out_speed[i], out_right[i], out_clear[i] = f, rt, clear_j
            limited[i] = "person_evade"
            continue
        heading = dirn[i] + offset[j]
        f, r = best[j] * math.cos(heading), best[j] * math.sin(heading)
        out_speed[i] = 0.0 if abs(f) < 1e-12 else f  # no -0.0 / 1e-17 residues of cos/sin
        out_right[i] = 0.0 if abs(r) < 1e-12 else r
        out_slide[i] = offset[j]
        out_clear[i] = best_clear[j]
        if first_ok[j] > 0 or not ok_asked[j]:
            limited[i] = "no_data" if nd_clear[j] < need[j, 0] else \
                "person" if mv_asked[j] < need[j, 0] else "obstacle"
    return BrakingVerdicts(out_speed, out_clear, limited, out_right, out_slide)


def _evasions(rows: np.ndarray, rate: np.ndarray, state: ResponseState, arcs: ScanArcs,
              movers: Movers, need_m: np.ndarray, within_m: float, cfg: BrakingConfig
              ) -> dict[int, tuple[float, float, float]]:
    """For the ``rows`` whose stop is not clear: {row: (forward, right m/s, clearance m)} of
    the evasion where one keeps farther from the movers than stopping does and keeps clear
    of the scan (the rows without such an evasion are left out). Candidates: stopping, and
    ``evade_directions`` body directions at ``evade_speed_m_s`` and at half of it, each held
    for the decision period at the asked yaw rate and then braked, with the drift."""
    d = cfg.evade_directions
    angles = 2.0 * math.pi * np.arange(d) / d
    speeds = np.concatenate([[0.0], np.full(d, cfg.evade_speed_m_s),
                             np.full(d, 0.5 * cfg.evade_speed_m_s)])
    offs = np.concatenate([[0.0], angles, angles])
    k = rows.size
    paths, extra, static = clearance_with_drift(
        np.broadcast_to(speeds, (k, speeds.size)), rate[rows], state.take(rows),
        arcs.take(rows), cfg, np.broadcast_to(offs, (k, offs.size)), within_m)
    people = mover_clearance_m(paths, movers.take(rows), cfg, extra)  # (K, C)
    out: dict[int, tuple[float, float, float]] = {}
    for j, row in enumerate(rows):
        if people[j, 0] >= need_m[row]:
            continue  # stopping keeps clear of the movers: the scan stopped it
        ok = static[j] >= need_m[row]
        score = np.where(ok, people[j], -np.inf)
        c = int(score.argmax())
        if c == 0 or score[c] <= people[j, 0] + 0.05:
            continue
        f, rt = speeds[c] * math.cos(offs[c]), speeds[c] * math.sin(offs[c])
        out[int(row)] = (0.0 if abs(f) < 1e-12 else f, 0.0 if abs(rt) < 1e-12 else rt,
                         float(min(static[j, c], people[j, c])))
    return out
