"""Vehicle state estimator: a filterpy unscented Kalman filter fed by decoded telemetry.

State (local NED frame, horizontal plane), ``x = [n, e, v_n, v_e, yaw, yaw_rate]``:
north/east position (m), north/east velocity (m/s), yaw (rad, clockwise from north, kept in
[-pi, pi)) and yaw rate (rad/s, positive = clockwise seen from above).

Process model (``EstimatorConfig.coordinated_turn``): the vehicle flies nose-first under
body-frame velocity + yaw-rate setpoints, so its NE velocity vector turns with the yaw rate
(coordinated turn, integrated exactly over dt), the yaw rate is constant, and white-noise
accelerations (``accel_psd_m2_s3`` per horizontal axis, ``yaw_accel_psd_rad2_s3`` on yaw)
cover speed and turn-rate changes. With ``coordinated_turn=False`` velocity is constant.

The position source's velocity error (``reported_velocity_error_std_m_s`` > 0, the default):
an autopilot's LOCAL_POSITION_NED / ODOMETRY are its own EKF's output, and PX4's reported
velocity disagrees with the derivative of its reported position by a slowly varying error
(recorded PX4 SITL flight: about 0.18 m/s per axis, correlation time about 2.5 s). The filter
carries that error as two more internal states ``b = [b_n, b_e]``, first-order Gauss-Markov
(``b' = exp(-dt/tau) b`` plus noise keeping its variance at std^2): the reported velocity is
``v + b``, the reported position is the position. ``StateEstimate`` still gives the six
navigation states; ``velocity_error_ne_m_s`` gives ``b``. Std 0 gives the six-state filter.

Measurements arrive asynchronously, each with its own time (seconds on the vehicle clock,
e.g. ``time_boot_ms / 1000``); nothing here reads a clock or a socket:

* ``update_local_position`` — LOCAL_POSITION_NED: n, e, v_n, v_e;
* ``update_attitude`` — ATTITUDE: yaw, yaw rate;
* ``update_odometry`` — ODOMETRY: position, velocity in the local NED frame or in the body
  FRD frame (``child_frame_id``), optional yaw (from ``q``) and yaw rate, optional variances.

Each update is gated on its normalised innovation squared (NIS) against the chi-square
quantile ``gate_probability`` for its dimension; a rejected measurement leaves the estimate
as it was (beyond the prediction to its time) and is counted. After
``max_consecutive_rejections`` rejections in a row of one kind the filter re-initialises those
states from the measurement (the source really jumped, e.g. an EKF reset). Messages older than
the filter time by at most ``reorder_window_s`` are fused in time order by replaying the short
history; older ones are dropped and counted. A time step backwards of more than
``clock_reset_s`` means the vehicle rebooted: the filter starts over.

``predict_to(t_s)`` extrapolates to a decision time without touching the filter (latency
compensation). ``health(t_s)`` gives a verdict with a reason; ``goal(...)`` gives heading and
distance to a goal with first-order (Jacobian) standard deviations.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg import lapack
from scipy.stats import chi2

from autonomy.observation import distance_to_goal_m, heading_to_goal_rad

STATE_DIM = 6
IDX_N, IDX_E, IDX_VN, IDX_VE, IDX_YAW, IDX_YAW_RATE = range(STATE_DIM)
STATE_NAMES = ("north_m", "east_m", "v_north_m_s", "v_east_m_s", "yaw_rad", "yaw_rate_rad_s")
# Internal states 6, 7 (when ``EstimatorConfig.reported_velocity_error_std_m_s > 0``): the
# north/east error of the velocity the position source reports (m/s), a Gauss-Markov process.
IDX_BN, IDX_BE = 6, 7

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20

_TWO_PI = 2.0 * math.pi


def _wrap(angle: float) -> float:
    """Wrap one angle to [-pi, pi)."""
    return (angle + math.pi) % _TWO_PI - math.pi


def _wrap_array(angle: np.ndarray) -> np.ndarray:
    return (angle + math.pi) % _TWO_PI - math.pi


def yaw_from_quaternion(w: float, x: float, y: float, z: float) -> float:
    """Yaw (rad, clockwise from north, [-pi, pi)) of a body-FRD -> NED quaternion (w, x, y, z).

    NaN when ``w`` is NaN (MAVLink's "orientation unknown").
    """
    if not math.isfinite(w):
        return math.nan
    return _wrap(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model, gating and health limits. Standard deviations, not variances.

    accel_psd_m2_s3: power spectral density of the white acceleration per horizontal axis.
    yaw_accel_psd_rad2_s3: same for the yaw acceleration. 1.0: a multicopter switches its
        yaw rate by 1 rad/s within a few tenths of a second; at 0.01 (enough for the paper's
        2/12 rad/s table) a PX4 SITL flight of the holonomic bundle had 473 of 3,225
        ATTITUDE updates rejected by the gate and 40 % of its decisions in an estimator
        hold; 0.3 and above: none (the two shared flights: none at either value).
    *_std_*: default measurement noise (used unless a message carries its own variance).
        position_std_m 0.01: PX4's EKF2 position jitters ~2 mm (the shared PX4 SITL
        recording); at 0.1 the filter leant on the reported velocity, whose slowly
        wandering error it then tracked twice as badly (docs/runtime.md).
    gate_probability: chi-square probability of the NIS gate (0.999 keeps 99.9 % of good data).
    max_consecutive_rejections: rejections in a row of one kind that trigger a re-init.
    unhealthy_rejection_streak: rejections in a row that make ``health`` unhealthy.
    reorder_window_s: how late a message may be and still be fused in order.
    clock_reset_s: a time step backwards beyond this is a reboot: the filter restarts.
    max_position_age_s, max_attitude_age_s: staleness limits (last accepted update).
    max_position_sigma_m, max_yaw_sigma_rad: covariance bounds for ``health``.
    reacquire_yaw_sigma_rad: a yaw measurement arriving while the yaw sigma exceeds this
        (after a long attitude gap) re-initialises yaw instead of being fused: sigma points
        spread over a large part of the circle no longer average meaningfully.
    reset_settle_s: ``health`` stays unhealthy this long after a re-init.
    sigma_alpha/beta/kappa: Merwe scaled sigma points.
    reported_velocity_error_std_m_s, reported_velocity_error_tau_s: stationary std (m/s, per
        horizontal axis) and correlation time (s) of the error of the velocity the position
        source reports, relative to the derivative of its position (see the module
        docstring). The defaults are measured on a PX4 SITL flight (docs/estimator.md);
        std 0 drops the two states (for a source whose velocity is a white-noise
        measurement of the same motion as its position, e.g. the Monte-Carlo tests).
    attitude_fusion_interval_s: ATTITUDE messages closer than this (vehicle seconds) to the
        last one taken in (fused or gated) are counted as ``decimated`` and skipped; 0 fuses
        every one. PX4's API link sends ATTITUDE at 100 Hz, its EKF2 output: consecutive
        samples are nearly the same estimate, not independent measurements, and each costs a
        UKF update (bench/estimator.py: 0.7-1.1 ms). 0.04 s (25 Hz) is still 12x the
        policy's 2 Hz decision rate.
    """

    accel_psd_m2_s3: float = 0.1
    yaw_accel_psd_rad2_s3: float = 1.0
    position_std_m: float = 0.01
    velocity_std_m_s: float = 0.1
    yaw_std_rad: float = 0.03
    yaw_rate_std_rad_s: float = 0.02
    gate_probability: float = 0.999
    max_consecutive_rejections: int = 10
    unhealthy_rejection_streak: int = 3
    reorder_window_s: float = 0.3
    clock_reset_s: float = 5.0
    max_position_age_s: float = 0.5
    max_attitude_age_s: float = 0.5
    max_position_sigma_m: float = 1.0
    max_yaw_sigma_rad: float = 0.35
    reacquire_yaw_sigma_rad: float = 0.5
    reset_settle_s: float = 1.0
    coordinated_turn: bool = True
    sigma_alpha: float = 1.0
    sigma_beta: float = 2.0
    sigma_kappa: float = 0.0
    attitude_fusion_interval_s: float = 0.04
    reported_velocity_error_std_m_s: float = 0.18
    reported_velocity_error_tau_s: float = 2.5

    @property
    def state_dim(self) -> int:
        """Filter dimension: 6 navigation states, + 2 velocity-error states when modelled."""
        return STATE_DIM + 2 if self.reported_velocity_error_std_m_s > 0.0 else STATE_DIM

    def __post_init__(self) -> None:
        positive = (
            "accel_psd_m2_s3", "yaw_accel_psd_rad2_s3", "position_std_m", "velocity_std_m_s",
            "yaw_std_rad", "yaw_rate_std_rad_s", "clock_reset_s", "max_position_age_s",
            "max_attitude_age_s", "max_position_sigma_m", "max_yaw_sigma_rad",
            "reacquire_yaw_sigma_rad", "sigma_alpha", "reported_velocity_error_tau_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"EstimatorConfig.{name} must be a positive number, got {value!r}")
        for name in ("reorder_window_s", "reset_settle_s", "attitude_fusion_interval_s",
                     "reported_velocity_error_std_m_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"EstimatorConfig.{name} must be >= 0, got {value!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(
                f"EstimatorConfig.gate_probability must be in (0, 1), got {self.gate_probability}"
            )
        for name in ("max_consecutive_rejections", "unhealthy_rejection_streak"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"EstimatorConfig.{name} must be an integer >= 1, got {value!r}")
        if self.reorder_window_s >= self.clock_reset_s:
            raise ValueError("EstimatorConfig.reorder_window_s must be smaller than clock_reset_s")


@dataclass(frozen=True)
class StateEstimate:
    """Mean ``x`` (6,) and covariance ``P`` (6, 6) at ``t_s``; layout in ``STATE_NAMES``.

    velocity_error_ne_m_s: the estimated error (2,) of the source's reported north/east
    velocity (reported = x[2:4] + this), None when the filter does not model it.
    """

    t_s: float
    x: np.ndarray
    P: np.ndarray
    velocity_error_ne_m_s: np.ndarray | None = None

    @classmethod
    def from_filter(cls, t_s: float, x: np.ndarray, P: np.ndarray) -> StateEstimate:
        """Split a filter state (6 or 8 states) into the navigation estimate."""
        bias = x[IDX_BN : IDX_BE + 1].copy() if x.shape[0] > STATE_DIM else None
        return cls(float(t_s), x[:STATE_DIM].copy(), P[:STATE_DIM, :STATE_DIM].copy(), bias)

    @property
    def pos_ne_m(self) -> np.ndarray:
        return self.x[IDX_N : IDX_E + 1].copy()

    @property
    def vel_ne_m_s(self) -> np.ndarray:
        return self.x[IDX_VN : IDX_VE + 1].copy()

    @property
    def yaw_rad(self) -> float:
        return float(self.x[IDX_YAW])

    @property
    def yaw_rate_rad_s(self) -> float:
        return float(self.x[IDX_YAW_RATE])

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviation of each state, (6,)."""
        return np.sqrt(np.clip(np.diag(self.P), 0.0, None))

    @property
    def sigma_velocity_m_s(self) -> float:
        """Largest 1-sigma horizontal velocity error (sqrt of the top eigenvalue)."""
        return float(math.sqrt(max(0.0, float(np.linalg.eigvalsh(self.P[2:4, 2:4])[-1]))))

    @property
    def sigma_position_m(self) -> float:
        """Largest 1-sigma horizontal position error (sqrt of the top eigenvalue)."""
        return float(math.sqrt(max(0.0, float(np.linalg.eigvalsh(self.P[:2, :2])[-1]))))


@dataclass(frozen=True)
class GoalEstimate:
    """Heading (rad, [-pi, pi), + = goal to the right) and distance (m) to a goal, 1-sigma."""

    t_s: float
    heading_rad: float
    distance_m: float
    sigma_heading_rad: float
    sigma_distance_m: float


@dataclass(frozen=True)
class EstimatorHealth:
    """Verdict for the safety layer: ``healthy`` False comes with a human-readable reason."""

    healthy: bool
    reason: str
    position_age_s: float = math.inf
    attitude_age_s: float = math.inf
    sigma_position_m: float = math.inf
    sigma_yaw_rad: float = math.inf


@dataclass(frozen=True)
class UpdateResult:
    """What happened to one message.

    status: "fused", "gated" (rejected by the NIS gate), "late_fused" (out of order, fused
    by replay), "late_dropped", "reset" (re-initialised from it), "initialised", "waiting"
    (kept until the filter can start), "invalid" (no finite value in it), "decimated"
    (ATTITUDE within ``attitude_fusion_interval_s`` of the last one taken in; skipped).
    nis: normalised innovation squared (NaN when not computed); gate: its threshold.
    """

    status: str
    nis: float = math.nan
    dim_z: int = 0
    gate: float = math.nan

    @property
    def accepted(self) -> bool:
        return self.status in ("fused", "late_fused", "reset", "initialised")


@dataclass(frozen=True)
class EstimatorStats:
    """Message counters since construction (clock resets do not clear them)."""

    fused: int = 0
    gated: int = 0
    late_fused: int = 0
    late_dropped: int = 0
    invalid: int = 0
    resets: int = 0
    clock_resets: int = 0
    decimated: int = 0


@dataclass
class _Measurement:
    """One decoded message reduced to its finite components.

    ``idx[k]`` is the state index that component k observes; when ``body_velocity`` the
    components with idx 2 and 3 are body forward/right velocity instead of north/east.
    """

    kind: str
    t_s: float
    z: np.ndarray
    variances: np.ndarray
    idx: tuple[int, ...]
    body_velocity: bool = False
    reset_counter: int | None = None
    velocity_error: bool = False
    angle_pos: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        self.angle_pos = tuple(k for k, i in enumerate(self.idx) if i == IDX_YAW)
        for k in self.angle_pos:
            self.z[k] = _wrap(float(self.z[k]))

    @property
    def dim(self) -> int:
        return len(self.idx)

    def hx(self, x: np.ndarray) -> np.ndarray:
        """The measurement predicted from one state (dim,) or a stack of sigma points
        (K, dim) -> (dim_z,) or (K, dim_z)."""
        x = np.asarray(x, dtype=np.float64)
        h = x[..., list(self.idx)]  # a copy (fancy indexing)
        if not (self.body_velocity or self.velocity_error):
            return h
        vn, ve = x[..., IDX_VN], x[..., IDX_VE]
        if self.velocity_error:  # the source reports v + b
            vn, ve = vn + x[..., IDX_BN], ve + x[..., IDX_BE]
        if self.body_velocity:
            c, s = np.cos(x[..., IDX_YAW]), np.sin(x[..., IDX_YAW])
            vn, ve = c * vn + s * ve, -s * vn + c * ve  # forward, right
        for k, i in enumerate(self.idx):
            if i == IDX_VN:
                h[..., k] = vn
            elif i == IDX_VE:
                h[..., k] = ve
        return h

    def residual(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a - b with angles wrapped; a may be a (K, dim) stack of sigma points."""
        d = np.subtract(a, b)
        for k in self.angle_pos:
            d[..., k] = _wrap_array(d[..., k])
        return d

    def mean(self, sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
        m = weights @ sigmas
        for k in self.angle_pos:
            m[k] = math.atan2(weights @ np.sin(sigmas[:, k]), weights @ np.cos(sigmas[:, k]))
        return m

    def state_values(self, yaw_rad: float) -> dict[int, tuple[float, float]]:
        """{state index: (value, variance)} this message provides (body velocity -> NE)."""
        out = {i: (float(self.z[k]), float(self.variances[k])) for k, i in enumerate(self.idx)}
        if self.body_velocity and IDX_VN in out and IDX_VE in out:
            (f, var_f), (r, var_r) = out[IDX_VN], out[IDX_VE]
            c, s = math.cos(yaw_rad), math.sin(yaw_rad)
            var = max(var_f, var_r)
            out[IDX_VN] = (c * f - s * r, var)
            out[IDX_VE] = (s * f + c * r, var)
        return out

    def streak_key(self) -> str:
        if IDX_N in self.idx:
            return "position"
        if IDX_YAW in self.idx:
            return "attitude"
        return "velocity" if IDX_VN in self.idx else "yaw_rate"


def _state_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b with the yaw difference wrapped; a may be a (K, 6) stack of sigma points."""
    d = np.subtract(a, b)
    d[..., IDX_YAW] = _wrap_array(d[..., IDX_YAW])
    return d


def _state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    y = np.add(x, dx)
    y[IDX_YAW] = _wrap(float(y[IDX_YAW]))
    return y


def _vector_ut(
    sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, noise_cov: np.ndarray | None,
    mean_fn: Any = None, residual_fn: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's unscented transform, with the residual applied to all sigmas at once."""
    x = Wm @ sigmas if mean_fn is None else mean_fn(sigmas, Wm)
    y = sigmas - x[None, :] if residual_fn in (None, np.subtract) else residual_fn(sigmas, x)
    P = (y * Wc[:, None]).T @ y
    if noise_cov is not None:
        P = P + noise_cov
    return x, P


class _FastSigmaPoints(MerweScaledSigmaPoints):
    """filterpy's scaled sigma points and weights (van der Merwe), built in one step.

    The same points as ``MerweScaledSigmaPoints.sigma_points`` with its default square
    root (the upper Cholesky factor U, U^T U = (lambda + n) P, row k of U added to and
    subtracted from x), without its per-point Python loop.
    """

    def sigma_points(self, x: Any, P: Any) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        n = self.n
        lambda_ = self.alpha**2 * (n + self.kappa) - n
        U = _upper_cholesky((lambda_ + n) * np.asarray(P, dtype=np.float64))
        return np.concatenate((x[None, :], x + U, x - U))


def _upper_cholesky(a: np.ndarray) -> np.ndarray:
    """U with U^T U = a (what scipy.linalg.cholesky returns), by LAPACK's dpotrf directly:
    on 8 x 8 matrices the wrappers of numpy and scipy cost four times the factorisation."""
    u, info = lapack.dpotrf(a, lower=0, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError(
            f"covariance is not positive definite (LAPACK dpotrf info {info})")
    return u


def _spd_inverse(s: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive-definite matrix (the innovation covariance) via
    its Cholesky factor (dpotrf + dpotrs); numpy's general inverse where that fails."""
    c, info = lapack.dpotrf(s, lower=0, clean=0)
    if info == 0:
        inv, info = lapack.dpotrs(c, np.eye(len(s)), lower=0)
        if info == 0:
            return inv
    return np.linalg.inv(s)


class _BatchUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the per-sigma-point Python loops of fx, hx and Pxz vectorised.

    ``fx_batch(sigmas (K, dim), dt)`` and the ``hx`` given to :meth:`update` take a whole
    stack of sigma points; everything else is filterpy 2.0's algebra.
    """

    fx_batch: Any = None

    def compute_process_sigmas(self, dt: float, fx: Any = None, **fx_args: Any) -> None:
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = self.fx_batch(sigmas, dt)

    def cross_variance(
        self, x: np.ndarray, z: np.ndarray, sigmas_f: np.ndarray, sigmas_h: np.ndarray
    ) -> np.ndarray:
        dx = self.residual_x(sigmas_f, x)
        dz = self.residual_z(sigmas_h, z)
        return (dx * self.Wc[:, None]).T @ dz

    def update(self, z: Any, R: Any = None, UT: Any = None, hx: Any = None,
               **hx_args: Any) -> None:
        """filterpy's ``UnscentedKalmanFilter.update`` (same steps, same attributes set:
        sigmas_h, S, SI, K, y, x, P, z, x_post, P_post), with ``hx`` applied to the stack
        of prior sigma points at once. R must be given as a (dim_z, dim_z) matrix."""
        if z is None:
            super().update(z, R, UT, hx, **hx_args)
            return
        hx = self.hx if hx is None else hx
        UT = _vector_ut if UT is None else UT
        R = self.R if R is None else R
        self.sigmas_h = np.atleast_2d(hx(self.sigmas_f, **hx_args))
        zp, self.S = UT(self.sigmas_h, self.Wm, self.Wc, R, self.z_mean, self.residual_z)
        self.SI = _spd_inverse(self.S)
        Pxz = self.cross_variance(self.x, zp, self.sigmas_f, self.sigmas_h)
        self.K = Pxz @ self.SI
        self.y = self.residual_z(z, zp)
        self.x = self.state_add(self.x, self.K @ self.y)
        self.P = self.P - self.K @ (self.S @ self.K.T)
        self.z = np.array(z, dtype=np.float64)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        self._log_likelihood = None
        self._likelihood = None
        self._mahalanobis = None


def _state_mean(sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    m = weights @ sigmas
    m[IDX_YAW] = math.atan2(
        weights @ np.sin(sigmas[:, IDX_YAW]), weights @ np.cos(sigmas[:, IDX_YAW])
    )
    return m


class VehicleEstimator:
    """Asynchronous UKF over ``[n, e, v_n, v_e, yaw, yaw_rate]``; see the module docstring.

    Not thread-safe: feed it from one task. All times are seconds on the vehicle clock.
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config if config is not None else EstimatorConfig()
        if not isinstance(self.config, EstimatorConfig):
            raise ValueError(f"config must be an EstimatorConfig, got {type(self.config).__name__}")
        cfg = self.config
        # Sigma points may carry yaw outside [-pi, pi): every residual and mean used on
        # them wraps / averages angles on the circle, and fx wraps its output.
        self._dim = cfg.state_dim
        self._points = _FastSigmaPoints(
            self._dim, alpha=cfg.sigma_alpha, beta=cfg.sigma_beta, kappa=cfg.sigma_kappa
        )
        self.ukf = _BatchUKF(
            dim_x=self._dim, dim_z=2, dt=0.0, hx=lambda x: x[..., :2], fx=self.fx,
            points=self._points, x_mean_fn=_state_mean, residual_x=_state_residual,
            state_add=_state_add,
        )
        self.ukf.fx_batch = self.fx
        self._gates: dict[int, float] = {}
        self._counts = {name: 0 for name in EstimatorStats.__dataclass_fields__}
        self._started_before = False  # a later initialisation is a restart: it settles
        self._clear()

    # ----------------------------------------------------------------- bookkeeping
    def _clear(self) -> None:
        self._t: float | None = None
        self._pending: dict[str, _Measurement] = {}
        self._history: list[tuple[_Measurement, tuple[np.ndarray, np.ndarray, float]]] = []
        self._streak: dict[str, int] = {}
        self._last_position_t = -math.inf
        self._last_attitude_t = -math.inf
        self._last_attitude_seen_t: float | None = None
        self._last_reset_t = -math.inf
        self._reset_counter: int | None = None
        self.ukf.x = np.zeros(self._dim)
        self.ukf.P = np.eye(self._dim)

    def reset(self) -> None:
        """Forget the estimate (counters are kept); the next messages initialise again, and
        ``health`` reports the new estimate as settling for ``reset_settle_s``, as after a
        re-initialisation (the first start of a filter is healthy at once)."""
        self._clear()

    @property
    def initialised(self) -> bool:
        return self._t is not None

    @property
    def time_s(self) -> float | None:
        """Time of the current estimate (latest message fused), None before initialisation."""
        return self._t

    @property
    def stats(self) -> EstimatorStats:
        return EstimatorStats(**self._counts)

    @property
    def state(self) -> StateEstimate:
        """The estimate at ``time_s`` (copies)."""
        self._require_initialised()
        return StateEstimate.from_filter(float(self._t), self.ukf.x, self.ukf.P)

    @property
    def models_velocity_error(self) -> bool:
        """True when the filter carries the source's velocity error (states 6, 7)."""
        return self._dim > STATE_DIM

    def _require_initialised(self) -> None:
        if self._t is None:
            raise RuntimeError(
                "estimator not initialised: feed a position (LOCAL_POSITION_NED or ODOMETRY) "
                "and a yaw (ATTITUDE or ODOMETRY with q) first; check health() before use"
            )

    def _gate(self, dim: int) -> float:
        if dim not in self._gates:
            self._gates[dim] = float(chi2.ppf(self.config.gate_probability, dim))
        return self._gates[dim]

    # ----------------------------------------------------------------- model
    def fx(self, x: np.ndarray, dt: float) -> np.ndarray:
        """Process model for one filter state (dim,) or a stack of sigma points (K, dim)."""
        x = np.asarray(x, dtype=np.float64)
        out = x.copy()  # yaw rate is constant
        n, e, vn, ve = x[..., IDX_N], x[..., IDX_E], x[..., IDX_VN], x[..., IDX_VE]
        if x.shape[-1] > STATE_DIM:
            out[..., IDX_BN : IDX_BE + 1] *= self._error_decay(dt)
        th = x[..., IDX_YAW_RATE] * dt
        if self.config.coordinated_turn:
            # s = sin(th) / rate = dt sin(th) / th and c = (1 - cos(th)) / rate
            # = dt (1 - cos(th)) / th, by their series where |th| < 1e-4
            cos_th, sin_th = np.cos(th), np.sin(th)
            small = np.abs(th) < 1e-4
            if not small.any():
                s, c = sin_th * (dt / th), (1.0 - cos_th) * (dt / th)
            else:
                safe_th = np.where(small, 1.0, th)
                th2 = th * th
                s = dt * np.where(small, 1.0 - th2 / 6.0, sin_th / safe_th)
                c = dt * np.where(small, th * (0.5 - th2 / 24.0), (1.0 - cos_th) / safe_th)
            out[..., IDX_N] = n + s * vn - c * ve
            out[..., IDX_E] = e + c * vn + s * ve
            out[..., IDX_VN] = cos_th * vn - sin_th * ve
            out[..., IDX_VE] = sin_th * vn + cos_th * ve
        else:
            out[..., IDX_N] = n + vn * dt
            out[..., IDX_E] = e + ve * dt
        out[..., IDX_YAW] = _wrap_array(x[..., IDX_YAW] + th)
        return out

    def process_noise(self, dt: float) -> np.ndarray:
        """Discrete process noise Q (dim, dim) for a step of ``dt`` seconds: white
        acceleration on (position, velocity) and (yaw, yaw rate); the velocity-error states
        get std^2 (1 - exp(-2 dt / tau)), which keeps their variance stationary."""
        dt = max(0.0, float(dt))
        q = np.zeros((self._dim, self._dim))
        if self._dim > STATE_DIM:
            var = self.config.reported_velocity_error_std_m_s**2 * (1.0 - self._error_decay(dt) ** 2)
            q[IDX_BN, IDX_BN] = q[IDX_BE, IDX_BE] = var
        blocks = (
            (IDX_N, IDX_VN, self.config.accel_psd_m2_s3),
            (IDX_E, IDX_VE, self.config.accel_psd_m2_s3),
            (IDX_YAW, IDX_YAW_RATE, self.config.yaw_accel_psd_rad2_s3),
        )
        for p, v, psd in blocks:
            q[p, p] = psd * dt**3 / 3.0
            q[p, v] = q[v, p] = psd * dt**2 / 2.0
            q[v, v] = psd * dt
        return q

    def _error_decay(self, dt: float) -> float:
        return math.exp(-max(0.0, float(dt)) / self.config.reported_velocity_error_tau_s)

    def _propagate(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Unscented prediction of (x, P) by dt, without touching the filter."""
        sigmas = self._points.sigma_points(x, P)
        xp, Pp = _vector_ut(
            self.fx(sigmas, dt), self._points.Wm, self._points.Wc, self.process_noise(dt),
            _state_mean, _state_residual,
        )
        return xp, 0.5 * (Pp + Pp.T)

    def _predict_in_place(self, t_s: float) -> None:
        dt = t_s - float(self._t)
        if dt == 0.0:
            # no time passes (a second message at the same stamp: ATTITUDE with
            # LOCAL_POSITION_NED): the unscented prediction is the identity and Q is 0, so
            # only the sigma points are redrawn from (x, P), as predict() would end
            ukf = self.ukf
            ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
            ukf.x_prior, ukf.P_prior = ukf.x.copy(), ukf.P.copy()
            return
        self.ukf.Q = self.process_noise(dt)
        # filterpy 2.0: predict() redraws sigma points from the predicted (x, P); a predict
        # (or, for dt = 0, the redraw above) before every update keeps sigmas_f consistent.
        self.ukf.predict(dt=dt, UT=_vector_ut)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        self._t = t_s

    # ----------------------------------------------------------------- public updates
    def update_local_position(
        self, t_s: float, north_m: float, east_m: float, v_north_m_s: float, v_east_m_s: float
    ) -> UpdateResult:
        """LOCAL_POSITION_NED (x, y, vx, vy; time_boot_ms / 1000). NaN components are skipped."""
        cfg = self.config
        comps = [
            (IDX_N, north_m, cfg.position_std_m**2),
            (IDX_E, east_m, cfg.position_std_m**2),
            (IDX_VN, v_north_m_s, cfg.velocity_std_m_s**2),
            (IDX_VE, v_east_m_s, cfg.velocity_std_m_s**2),
        ]
        return self._ingest("local_position", t_s, comps, velocity_error=self.models_velocity_error)

    def update_attitude(self, t_s: float, yaw_rad: float, yaw_rate_rad_s: float) -> UpdateResult:
        """ATTITUDE (yaw, yawspeed; time_boot_ms / 1000). Yaw is wrapped to [-pi, pi).
        Rate-capped by ``EstimatorConfig.attitude_fusion_interval_s`` once the filter runs."""
        cfg = self.config
        last = self._last_attitude_seen_t
        if (cfg.attitude_fusion_interval_s > 0.0 and self._t is not None and last is not None
                and isinstance(t_s, int | float)
                and 0.0 <= t_s - last < cfg.attitude_fusion_interval_s):
            self._counts["decimated"] += 1
            return UpdateResult("decimated")
        comps = [
            (IDX_YAW, yaw_rad, cfg.yaw_std_rad**2),
            (IDX_YAW_RATE, yaw_rate_rad_s, cfg.yaw_rate_std_rad_s**2),
        ]
        result = self._ingest("attitude", t_s, comps)
        if result.status != "invalid":
            self._last_attitude_seen_t = float(t_s)
        return result

    def update_odometry(
        self,
        t_s: float,
        north_m: float,
        east_m: float,
        vx_m_s: float,
        vy_m_s: float,
        yaw_rad: float = math.nan,
        yaw_rate_rad_s: float = math.nan,
        *,
        pose_frame: int = MAV_FRAME_LOCAL_NED,
        velocity_frame: int = MAV_FRAME_LOCAL_NED,
        position_variance_m2: float | None = None,
        velocity_variance_m2_s2: float | None = None,
        yaw_variance_rad2: float | None = None,
        reset_counter: int | None = None,
    ) -> UpdateResult:
        """ODOMETRY (time_usec / 1e6; frame_id -> pose_frame, child_frame_id -> velocity_frame).

        ``vx, vy`` are north/east when ``velocity_frame`` is MAV_FRAME_LOCAL_NED (1), body
        forward/right when MAV_FRAME_BODY_FRD (12). ``yaw_rad`` from ``q`` (see
        ``yaw_from_quaternion``; NaN = unknown). Variances: the message's diagonal
        covariance entries (pose [0], [6], [20]; velocity [0], [6]); None/NaN -> config.
        A change of ``reset_counter`` re-initialises the states this message provides.
        """
        if pose_frame != MAV_FRAME_LOCAL_NED:
            raise ValueError(
                f"ODOMETRY pose frame {pose_frame} is not supported: only MAV_FRAME_LOCAL_NED "
                f"({MAV_FRAME_LOCAL_NED}) fuses with the NED state (LOCAL_FRD has an arbitrary heading)"
            )
        if velocity_frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD):
            raise ValueError(
                f"ODOMETRY velocity frame {velocity_frame} is not supported: use "
                f"MAV_FRAME_LOCAL_NED ({MAV_FRAME_LOCAL_NED}) or MAV_FRAME_BODY_FRD ({MAV_FRAME_BODY_FRD})"
            )
        cfg = self.config

        def var(given: float | None, default_std: float) -> float:
            if given is None or not math.isfinite(given) or given <= 0.0:
                return default_std**2
            return float(given)

        vel_var = var(velocity_variance_m2_s2, cfg.velocity_std_m_s)
        comps = [
            (IDX_N, north_m, var(position_variance_m2, cfg.position_std_m)),
            (IDX_E, east_m, var(position_variance_m2, cfg.position_std_m)),
            (IDX_VN, vx_m_s, vel_var),
            (IDX_VE, vy_m_s, vel_var),
            (IDX_YAW, yaw_rad, var(yaw_variance_rad2, cfg.yaw_std_rad)),
            (IDX_YAW_RATE, yaw_rate_rad_s, cfg.yaw_rate_std_rad_s**2),
        ]
        body = velocity_frame == MAV_FRAME_BODY_FRD
        if body and not (math.isfinite(vx_m_s) and math.isfinite(vy_m_s)):
            comps = [c for c in comps if c[0] not in (IDX_VN, IDX_VE)]
        return self._ingest(
            "odometry", t_s, comps, body_velocity=body, reset_counter=reset_counter,
            velocity_error=self.models_velocity_error,
        )

    # ----------------------------------------------------------------- ingestion
    def _ingest(
        self,
        kind: str,
        t_s: float,
        comps: list[tuple[int, float, float]],
        body_velocity: bool = False,
        reset_counter: int | None = None,
        velocity_error: bool = False,
    ) -> UpdateResult:
        try:
            t = float(t_s)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{kind} time t_s must be a number of seconds, got {t_s!r}") from exc
        if not math.isfinite(t):
            raise ValueError(f"{kind} time t_s must be finite, got {t_s!r}")
        good = [(i, float(v), float(r)) for i, v, r in comps if v is not None and math.isfinite(v)]
        if not good:
            self._counts["invalid"] += 1
            return UpdateResult("invalid")
        meas = _Measurement(
            kind=kind, t_s=t, z=np.array([g[1] for g in good]),
            variances=np.array([g[2] for g in good]), idx=tuple(g[0] for g in good),
            body_velocity=body_velocity, reset_counter=reset_counter,
            velocity_error=velocity_error and any(g[0] in (IDX_VN, IDX_VE) for g in good),
        )
        if self._t is not None and t < self._t - self.config.clock_reset_s:
            self._counts["clock_resets"] += 1
            self._clear()
        if self._t is None:
            return self._try_initialise(meas)
        if t >= self._t:
            snapshot = (self.ukf.x.copy(), self.ukf.P.copy(), float(self._t))
            result = self._process(meas, count=True)
            self._history.append((meas, snapshot))
            self._prune_history()
            return result
        return self._ingest_late(meas)

    def _ingest_late(self, meas: _Measurement) -> UpdateResult:
        assert self._t is not None
        times = [m.t_s for m, _ in self._history]
        k = bisect.bisect_right(times, meas.t_s)
        if meas.t_s < self._t - self.config.reorder_window_s or k >= len(self._history):
            self._counts["late_dropped"] += 1
            return UpdateResult("late_dropped")
        x0, P0, t0 = self._history[k][1]
        if t0 > meas.t_s:  # older than the oldest state we can restore
            self._counts["late_dropped"] += 1
            return UpdateResult("late_dropped")
        self.ukf.x, self.ukf.P, self._t = x0.copy(), P0.copy(), t0
        replay = self._history[k:]
        del self._history[k:]
        snapshot = (self.ukf.x.copy(), self.ukf.P.copy(), float(self._t))
        result = self._process(meas, count=True, late=True)
        self._history.append((meas, snapshot))
        for later, _ in replay:
            snapshot = (self.ukf.x.copy(), self.ukf.P.copy(), float(self._t))
            self._process(later, count=False)
            self._history.append((later, snapshot))
        return result

    def _prune_history(self) -> None:
        horizon = float(self._t) - self.config.reorder_window_s
        drop = 0
        while drop < len(self._history) - 1 and self._history[drop + 1][1][2] < horizon:
            drop += 1
        if drop:
            del self._history[:drop]

    def _try_initialise(self, meas: _Measurement) -> UpdateResult:
        for key in [k for k, m in self._pending.items()
                    if abs(m.t_s - meas.t_s) > self.config.clock_reset_s]:
            del self._pending[key]  # from before a reboot or a long gap
        if IDX_N in meas.idx:
            self._pending["position"] = meas
        if IDX_YAW in meas.idx:
            self._pending["yaw"] = meas
        if "position" not in self._pending or "yaw" not in self._pending:
            return UpdateResult("waiting", dim_z=meas.dim)
        pos_m, yaw_m = self._pending["position"], self._pending["yaw"]
        t0 = max(pos_m.t_s, yaw_m.t_s)
        yaw_vals = yaw_m.state_values(0.0)
        yaw, yaw_var = yaw_vals[IDX_YAW]
        rate, rate_var = yaw_vals.get(IDX_YAW_RATE, (0.0, 0.5**2))
        yaw = float(_wrap(yaw + rate * (t0 - yaw_m.t_s)))
        vals = pos_m.state_values(yaw)
        vn, vn_var = vals.get(IDX_VN, (0.0, 1.0))
        ve, ve_var = vals.get(IDX_VE, (0.0, 1.0))
        lag = t0 - pos_m.t_s
        n, n_var = vals[IDX_N]
        e, e_var = vals[IDX_E]
        x0 = np.zeros(self._dim)
        x0[:STATE_DIM] = [n + vn * lag, e + ve * lag, vn, ve, yaw, rate]
        self.ukf.x = x0
        self.ukf.P = np.diag(np.concatenate([[
            n_var + vn_var * lag**2, e_var + ve_var * lag**2, vn_var, ve_var,
            yaw_var + rate_var * (t0 - yaw_m.t_s) ** 2, rate_var,
        ], np.full(self._dim - STATE_DIM, self.config.reported_velocity_error_std_m_s**2)]))
        self._start_velocity_error(pos_m)
        self._t = t0
        self._last_position_t = pos_m.t_s
        self._last_attitude_t = yaw_m.t_s
        self._reset_counter = pos_m.reset_counter
        if self._started_before:  # reset(), a reboot: the new estimate settles first
            self._last_reset_t = t0
        self._started_before = True
        self._pending.clear()
        self._history.clear()
        return UpdateResult("initialised", dim_z=meas.dim)

    def _reinit_from(self, meas: _Measurement) -> None:
        """Overwrite the states ``meas`` provides with its values, decoupled from the rest."""
        yaw = float(meas.z[meas.idx.index(IDX_YAW)]) if IDX_YAW in meas.idx else float(self.ukf.x[IDX_YAW])
        for i, (value, variance) in meas.state_values(yaw).items():
            self.ukf.x[i] = float(_wrap(value)) if i == IDX_YAW else value
            self.ukf.P[i, :] = 0.0
            self.ukf.P[:, i] = 0.0
            self.ukf.P[i, i] = variance
        self._start_velocity_error(meas)
        self._last_reset_t = meas.t_s
        self._mark_accepted(meas)

    def _start_velocity_error(self, meas: _Measurement) -> None:
        """After (re)starting velocity from a reported one: b = 0 with its stationary
        variance, and the velocity correlated with it (true = reported - b)."""
        if not meas.velocity_error:
            return
        var_b = self.config.reported_velocity_error_std_m_s**2
        P = self.ukf.P
        for v, b in ((IDX_VN, IDX_BN), (IDX_VE, IDX_BE)):
            self.ukf.x[b] = 0.0
            P[b, :] = 0.0
            P[:, b] = 0.0
            P[b, b] = var_b
            P[v, v] += var_b
            P[v, b] = P[b, v] = -var_b

    def _mark_accepted(self, meas: _Measurement) -> None:
        if IDX_N in meas.idx:
            self._last_position_t = max(self._last_position_t, meas.t_s)
        if IDX_YAW in meas.idx:
            self._last_attitude_t = max(self._last_attitude_t, meas.t_s)

    def _process(self, meas: _Measurement, count: bool, late: bool = False) -> UpdateResult:
        """Predict to the message time and fuse it (gated). The filter time is <= meas.t_s."""
        self._predict_in_place(meas.t_s)
        key = meas.streak_key()
        gate = self._gate(meas.dim)
        counter_changed = (
            meas.reset_counter is not None
            and self._reset_counter is not None
            and meas.reset_counter != self._reset_counter
        )
        if meas.reset_counter is not None:
            self._reset_counter = meas.reset_counter
        yaw_lost = (
            IDX_YAW in meas.idx
            and math.sqrt(max(0.0, self.ukf.P[IDX_YAW, IDX_YAW]))
            > self.config.reacquire_yaw_sigma_rad
        )
        if counter_changed or yaw_lost:
            self._reinit_from(meas)
            self._streak[key] = 0
            if count:
                self._counts["resets"] += 1
            return UpdateResult("reset", dim_z=meas.dim, gate=gate)

        x_before, P_before = self.ukf.x.copy(), self.ukf.P.copy()
        self.ukf.residual_z = meas.residual if meas.angle_pos else np.subtract
        self.ukf.z_mean = meas.mean if meas.angle_pos else None
        self.ukf.update(meas.z, R=np.diag(meas.variances), UT=_vector_ut, hx=meas.hx)
        y = self.ukf.y
        nis = float(y @ self.ukf.SI @ y)
        if nis > gate:
            self.ukf.x, self.ukf.P = x_before, P_before
            self.ukf.x_post, self.ukf.P_post = x_before.copy(), P_before.copy()
            self._streak[key] = self._streak.get(key, 0) + 1
            if self._streak[key] >= self.config.max_consecutive_rejections:
                self._reinit_from(meas)
                self._streak[key] = 0
                if count:
                    self._counts["resets"] += 1
                return UpdateResult("reset", nis, meas.dim, gate)
            if count:
                self._counts["gated"] += 1
            return UpdateResult("gated", nis, meas.dim, gate)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        self._streak[key] = 0
        self._mark_accepted(meas)
        if count:
            self._counts["late_fused" if late else "fused"] += 1
        return UpdateResult("late_fused" if late else "fused", nis, meas.dim, gate)

    # ----------------------------------------------------------------- outputs
    def predict_to(self, t_s: float) -> StateEstimate:
        """The estimate extrapolated to ``t_s`` (decision time); the filter is not changed.

        ``t_s`` before the filter time by up to ``reorder_window_s`` returns the current
        estimate (stamped with its own time); earlier raises ValueError.
        """
        self._require_initialised()
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"predict_to needs a finite time, got {t_s!r}")
        dt = t - float(self._t)
        if dt < 0.0:
            if dt < -self.config.reorder_window_s:
                raise ValueError(
                    f"predict_to({t:.3f} s) is {-dt:.3f} s before the estimate time "
                    f"{self._t:.3f} s; ask for a time at or after estimator.time_s"
                )
            return self.state
        if dt == 0.0:
            return self.state
        x, P = self._propagate(self.ukf.x, self.ukf.P, dt)
        return StateEstimate.from_filter(t, x, P)

    def goal(self, goal_ne_m: Any, t_s: float | None = None) -> GoalEstimate:
        """Heading and distance from the (predicted) vehicle to ``goal_ne_m`` [n, e] (m).

        Sigmas come from the first-order propagation J P J^T of the position/yaw covariance.
        Within 1 mm of the goal the heading is undefined: its sigma is reported as pi.
        """
        est = self.predict_to(t_s) if t_s is not None else self.state
        goal = np.asarray(goal_ne_m, dtype=np.float64).reshape(-1)
        if goal.shape != (2,) or not np.isfinite(goal).all():
            raise ValueError(f"goal_ne_m must be a finite [north, east] pair, got {goal_ne_m!r}")
        pos = est.x[None, IDX_N : IDX_E + 1]
        heading = float(heading_to_goal_rad(pos, est.x[None, IDX_YAW], goal[None, :])[0])
        distance = float(distance_to_goal_m(pos, goal[None, :])[0])
        dn, de = goal[0] - est.x[IDX_N], goal[1] - est.x[IDX_E]
        if distance < 1e-3:
            return GoalEstimate(est.t_s, heading, distance, math.pi, est.sigma_position_m)
        j = np.zeros((2, STATE_DIM))
        j[0, IDX_N], j[0, IDX_E] = -dn / distance, -de / distance  # d distance / d (n, e)
        d2 = distance * distance
        j[1, IDX_N], j[1, IDX_E], j[1, IDX_YAW] = de / d2, -dn / d2, -1.0  # d heading
        cov = j @ est.P @ j.T
        return GoalEstimate(
            est.t_s, heading, distance,
            math.sqrt(max(0.0, cov[1, 1])), math.sqrt(max(0.0, cov[0, 0])),
        )

    def health(self, t_s: float) -> EstimatorHealth:
        """Verdict at time ``t_s``: initialised, fresh, not being rejected, uncertainty bounded."""
        cfg = self.config
        if self._t is None:
            have = sorted(self._pending) or ["nothing"]
            return EstimatorHealth(
                False, f"not initialised: waiting for a position and a yaw (have {', '.join(have)})"
            )
        t = float(t_s)
        est = self.predict_to(max(t, float(self._t)))
        pos_age = t - self._last_position_t
        att_age = t - self._last_attitude_t
        sig_pos = est.sigma_position_m
        sig_yaw = float(est.sigma[IDX_YAW])
        fields = {
            "position_age_s": pos_age, "attitude_age_s": att_age,
            "sigma_position_m": sig_pos, "sigma_yaw_rad": sig_yaw,
        }

        def bad(reason: str) -> EstimatorHealth:
            return EstimatorHealth(False, reason, **fields)

        if pos_age > cfg.max_position_age_s:
            return bad(f"stale position: last accepted {pos_age:.2f} s ago (limit {cfg.max_position_age_s} s)")
        if att_age > cfg.max_attitude_age_s:
            return bad(f"stale attitude: last accepted yaw {att_age:.2f} s ago (limit {cfg.max_attitude_age_s} s)")
        for key, streak in sorted(self._streak.items()):
            if streak >= cfg.unhealthy_rejection_streak:
                return bad(f"{key} measurements rejected by the gate {streak} times in a row")
        since_reset = t - self._last_reset_t
        if since_reset < cfg.reset_settle_s:
            return bad(f"estimate re-initialised {since_reset:.2f} s ago (settling {cfg.reset_settle_s} s)")
        if sig_pos > cfg.max_position_sigma_m:
            return bad(f"position uncertainty {sig_pos:.2f} m exceeds {cfg.max_position_sigma_m} m")
        if sig_yaw > cfg.max_yaw_sigma_rad:
            return bad(f"yaw uncertainty {sig_yaw:.3f} rad exceeds {cfg.max_yaw_sigma_rad} rad")
        return EstimatorHealth(True, "ok", **fields)
