"""Pure, batched response of a PX4-controlled multicopter to velocity / yaw-rate setpoints.

Model (per vehicle, NED; parameters in ``DynamicsConfig``, derivation in
``docs/simulation.md``). Horizontal, vectors [north, east]::

    v_sp  = R(yaw) [vx_fwd, vy_right]            body FRD -> NED by the current yaw
    e     = v_sp - v
    a_sp  = e / tau_xy + I                       PI velocity controller (P gain 1 / tau_xy)
    a_lim = a_sp clipped to |a_lim| <= acc_max_xy                  tilt limit
    dI/dt = ki_xy (e - 2 tau_xy (a_sp - a_lim))  integral with PX4's tracking anti-windup
    a_th -> a_lim at a rate |da_th/dt| <= jerk_max_xy             attitude response
    dv/dt = a_th - drag_xy (v - w)               linear drag on the air-relative velocity
                                                 (w: gust velocity, 0 in still air)

Vertical: ``dvz/dt = (vz_sp - vz) / tau_z`` clipped to +-acc_max_z; the ground z = 0
stops descent. Yaw: ``dr/dt = (r_sp - r) / tau_yaw`` clipped to +-yaw_acc_max,
``dyaw/dt = r``. Per sub-step ``h <= max_substep_s``: the controller acts on the state at
the start of the sub-step (like PX4's discrete loop), the thrust ramp is integrated with
the trapezoid rule and the drag exactly, the lags with the exact factor
``(1 - exp(-h / tau)) / h``, positions and yaw with the trapezoid rule. No per-vehicle loop.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from .config import DynamicsConfig, DynamicsParams, as_params
from .state import VehicleState, wrap_angle

MAX_SUBSTEPS = 100_000
_TINY = 1e-12


def check_setpoints(setpoints: np.ndarray, num_vehicles: int) -> np.ndarray:
    """Return the setpoints as float64 (N, 4), or raise a ValueError saying what is wrong."""
    sp = np.asarray(setpoints, dtype=np.float64)
    if sp.shape != (num_vehicles, 4):
        raise ValueError(
            f"setpoints must have shape ({num_vehicles}, 4) with columns "
            "(vx_fwd_m_s, vy_right_m_s, vz_down_m_s, yaw_rate_rad_s), "
            f"got {sp.shape}"
        )
    if not np.isfinite(sp).all():
        bad = np.flatnonzero(~np.isfinite(sp).all(axis=1))
        raise ValueError(
            f"setpoints must be finite; vehicles {bad[:10].tolist()} have NaN/inf entries"
        )
    return sp


def check_dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt_s must be a finite number of seconds > 0, got {dt_s!r}")
    return dt


def horizontal_speed_bound(
    state: VehicleState,
    dt_s: float,
    params: DynamicsParams,
    wind_ne_m_s: np.ndarray | None = None,
) -> np.ndarray:
    """Upper bound (N,) on each vehicle's horizontal speed during the next ``dt_s``.

    Rigorous: the thrust acceleration stays within min(max(|a0|, acc_max_xy),
    |a0| + jerk_max_xy t), and drag only slows the vehicle down except for the push
    drag_xy |w| of a gust, so the speed stays below
    |v0| + min(A dt, |a0| dt + jerk_max_xy dt^2 / 2) + drag_xy |w| dt.
    """
    v, a = state.vel_ned_m_s, state.thrust_acc_ne_m_s2
    speed0 = np.hypot(v[:, 0], v[:, 1])
    acc0 = np.hypot(a[:, 0], a[:, 1])
    gain = np.minimum(
        np.maximum(acc0, params.acc_max_xy_m_s2) * dt_s,
        acc0 * dt_s + 0.5 * params.jerk_max_xy_m_s3 * dt_s * dt_s,
    )
    if wind_ne_m_s is not None:
        wind_speed = np.hypot(wind_ne_m_s[:, 0], wind_ne_m_s[:, 1])
        gain = gain + params.drag_xy_1_s * wind_speed * dt_s
    return speed0 + gain


def substep_count(
    state: VehicleState,
    dt_s: float,
    params: DynamicsParams,
    max_travel_m: float | None = None,
    wind_ne_m_s: np.ndarray | None = None,
    *,
    speed_bound_m_s: np.ndarray | None = None,
) -> int:
    """Sub-steps needed for ``dt_s``: each at most ``max_substep_s`` long and, when
    ``max_travel_m`` is given, short enough that no vehicle moves farther than it
    (by ``horizontal_speed_bound``; pass ``speed_bound_m_s`` if already computed)."""
    n = max(1, math.ceil(dt_s / params.max_substep_s - 1e-9))
    if max_travel_m is not None and state.num_vehicles:
        if speed_bound_m_s is None:
            speed_bound_m_s = horizontal_speed_bound(state, dt_s, params, wind_ne_m_s)
        vmax = float(np.max(speed_bound_m_s))
        n = max(n, math.ceil(vmax * dt_s / max_travel_m - 1e-9))
    if n > MAX_SUBSTEPS:
        raise ValueError(
            f"dt_s={dt_s} would need {n} sub-steps (limit {MAX_SUBSTEPS}); step in shorter "
            "intervals"
        )
    return n


class _Workspace:
    """Working arrays of one batch size, reused from step to step (one set per thread).

    Layout: components along the first axis, vehicles along the last, every row
    contiguous. ``x`` (4, N) = [north, east, down, yaw], ``v`` (4, N) their rates
    [vn, ve, vz, yaw rate], ``a`` (4, N) the rates' derivatives over the last sub-step;
    ``thr`` and ``vint`` (2, N) the velocity controller's thrust acceleration and integral
    [north, east]. Stacked components let one numpy call do the arithmetic of several, and
    reused buffers avoid fresh temporaries (which the allocator maps and page-faults anew
    on every call once they exceed ~128 KiB).
    """

    def __init__(self, n: int) -> None:
        self.x = np.empty((4, n))
        self.v = np.empty((4, n))
        self.a = np.empty((4, n))
        self.thr = np.empty((2, n))
        self.vint = np.empty((2, n))
        self.trig = np.empty((3, n))
        self.err = np.empty((2, n))
        self.cmd = np.empty((2, n))
        self.f = np.empty((2, n))
        self.t2 = np.empty((2, n))
        self.t4 = np.empty((4, n))
        self.s1 = np.empty(n)
        self.s2 = np.empty(n)
        self.below = np.empty(n, dtype=bool)
        self.history = np.empty((0, 3, n))

    def history_buffer(self, rows: int) -> np.ndarray:
        """A (rows, 3, N) scratch array for positions after successive sub-steps."""
        if self.history.shape[0] < rows:
            self.history = np.empty((rows,) + self.history.shape[1:])
        return self.history[:rows]


_local = threading.local()
_MAX_WORKSPACES = 8


def _workspace(n: int) -> _Workspace:
    cache = getattr(_local, "workspaces", None)
    if cache is None:
        cache = _local.workspaces = {}
    ws = cache.get(n)
    if ws is None:
        if len(cache) >= _MAX_WORKSPACES:
            cache.clear()
        ws = cache[n] = _Workspace(n)
    return ws


def _operand(value: np.ndarray | float, n: int, rows: int = 1) -> np.ndarray:
    """A per-step constant in the cheapest form for numpy calls on (rows, N) arrays.

    One value for the batch becomes a 0-d array; per-vehicle values (N,) are copied to a
    contiguous (rows, N) array (or kept (N,) for rows = 1), so no call has to broadcast.
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 1:
        return arr.reshape(())
    shape = (n,) if rows == 1 else (rows, n)
    return np.ascontiguousarray(np.broadcast_to(arr, shape))


def _rows(n: int, *values: np.ndarray | float) -> np.ndarray:
    """Per-vehicle values, one per row, as a (rows, N) array (or (rows, 1) if all shared)."""
    arrs = [np.asarray(v, dtype=np.float64).reshape(-1) for v in values]
    m = n if any(a.size > 1 for a in arrs) else 1
    out = np.empty((len(arrs), m))
    for row, a in zip(out, arrs, strict=True):
        row[:] = a
    return out


_ZERO = np.array(0.0)
_ONE = np.array(1.0)
_HALF = np.array(0.5)
_TINY_ARR = np.array(_TINY)


@dataclass(frozen=True, slots=True)
class _Gains:
    """Per-sub-step constants of one parameter set, sub-step length and batch size."""

    h: np.ndarray
    half_h: np.ndarray
    inv_h: np.ndarray
    kp: np.ndarray
    ki_h: np.ndarray
    arw: np.ndarray
    drag_decay_m1: np.ndarray
    drag_phi: np.ndarray
    acc_max_xy: np.ndarray
    jerk_step: np.ndarray
    lag_gain: np.ndarray
    lag_hi: np.ndarray
    lag_lo: np.ndarray
    floats: _FloatGains | None  # the same for a batch of one, as Python floats


@dataclass(frozen=True, slots=True)
class _FloatGains:
    """``_Gains`` of a batch of one as floats, with the setpoint limits and drag that
    ``ScalarSubstepIntegrator`` needs (built once per parameter set and sub-step)."""

    h: float
    half_h: float
    inv_h: float
    kp: float
    ki_h: float
    arw: float
    drag_decay_m1: float
    drag_phi: float
    acc_max_xy: float
    jerk_step: float
    gain_z: float
    gain_r: float
    hi_z: float
    hi_r: float
    drag_xy: float
    vel_max_xy: float
    vel_max_up: float
    vel_max_down: float
    yaw_rate_max: float


def _first(value: np.ndarray | float) -> float:
    return float(np.asarray(value).reshape(-1)[0])


def _float_gains(p: DynamicsParams, h_s: float, lag_gain: np.ndarray,
                 lag_hi: np.ndarray, **shared: np.ndarray) -> _FloatGains:
    return _FloatGains(
        h=h_s, half_h=0.5 * h_s, inv_h=1.0 / h_s,
        **{k: _first(v) for k, v in shared.items()},
        gain_z=float(lag_gain[0, 0]), gain_r=float(lag_gain[1, 0]),
        hi_z=float(lag_hi[0, 0]), hi_r=float(lag_hi[1, 0]),
        drag_xy=_first(p.drag_xy_1_s), vel_max_xy=_first(p.vel_max_xy_m_s),
        vel_max_up=_first(p.vel_max_up_m_s), vel_max_down=_first(p.vel_max_down_m_s),
        yaw_rate_max=_first(p.yaw_rate_max_rad_s),
    )


_GAINS_CACHE: dict[tuple[int, float, int], tuple[DynamicsParams, _Gains]] = {}
# one entry per vehicle batch: an evaluation over a pool of 100 buildings steps 100 batches
# (a smaller cache was cleared every few batches and rebuilt the constants each step)
_GAINS_CACHE_SIZE = 512


def _gains(p: DynamicsParams, h_s: float, n: int) -> _Gains:
    """The per-sub-step constants of ``p`` for sub-step ``h_s`` and batch size ``n``.

    Cached per parameter object (a batch steps with the same one every time), so treat
    ``DynamicsParams`` arrays as immutable.
    """
    key = (id(p), h_s, n)
    hit = _GAINS_CACHE.get(key)
    if hit is not None and hit[0] is p:
        return hit[1]
    d = p.drag_xy_1_s
    # v(h) = v e^(-d h) + f (1 - e^(-d h)) / d for a constant force f per unit mass.
    decay_m1 = np.expm1(-d * h_s)
    lag_hi = _rows(n, p.acc_max_z_m_s2, p.yaw_acc_max_rad_s2)
    lag_gain = _rows(n, -np.expm1(-h_s / p.tau_z_s) / h_s, -np.expm1(-h_s / p.tau_yaw_s) / h_s)
    shared = dict(
        kp=_operand(1.0 / p.tau_xy_s, n, 2),
        ki_h=_operand(p.ki_xy_1_s2 * h_s, n, 2),
        arw=_operand(2.0 * p.tau_xy_s, n),
        drag_decay_m1=_operand(decay_m1, n, 2),
        drag_phi=_operand(np.where(d > 0.0, -decay_m1 / np.where(d > 0.0, d, 1.0), h_s), n, 2),
        acc_max_xy=_operand(p.acc_max_xy_m_s2, n),
        jerk_step=_operand(p.jerk_max_xy_m_s3 * h_s, n),
    )
    gains = _Gains(
        h=np.array(h_s),
        half_h=np.array(0.5 * h_s),
        inv_h=np.array(1.0 / h_s),
        **shared,
        lag_gain=lag_gain,
        lag_hi=lag_hi,
        lag_lo=-lag_hi,
        floats=_float_gains(p, h_s, lag_gain, lag_hi, **shared) if n == 1 else None,
    )
    if len(_GAINS_CACHE) >= _GAINS_CACHE_SIZE:  # drop the oldest entry
        del _GAINS_CACHE[next(iter(_GAINS_CACHE))]
    _GAINS_CACHE[key] = (p, gains)
    return gains


class SubstepIntegrator:
    """One step's precomputed inputs and the working state of the batch.

    Built once per step (setpoint clipping, gains for the sub-step length ``h_s``); then
    ``load`` a state, ``advance`` it ``n`` times in place and ``store`` the result as a new
    ``VehicleState``. Between ``load`` and ``store`` the working arrays belong to this
    integrator (they are shared by all integrators of the same batch size in one thread).
    Every sub-step does, element by element, the same floating-point operations in the same
    order as the model in the module docstring.
    """

    def __init__(
        self,
        setpoints: np.ndarray,
        params: DynamicsParams,
        h_s: float,
        wind_ne_m_s: np.ndarray | None,
    ) -> None:
        p = params
        n = setpoints.shape[0]
        fwd, right = setpoints[:, 0], setpoints[:, 1]
        speed = np.hypot(fwd, right)
        scale = np.minimum(1.0, p.vel_max_xy_m_s / np.maximum(speed, _TINY))
        # v_sp = [cos fwd - sin right, sin fwd + cos right]
        #      = [cos, sin] * [fwd, fwd] + [sin, cos] * [-right, right].
        self.fwd2 = np.empty((2, n))
        self.fwd2[:] = fwd * scale
        self.right_pm = np.empty((2, n))
        self.right_pm[1] = right * scale
        np.negative(self.right_pm[1], out=self.right_pm[0])
        # Vertical velocity and yaw rate: the same clipped first-order lag, stacked.
        self.lag_sp = np.empty((2, n))
        self.lag_sp[0] = np.clip(setpoints[:, 2], -p.vel_max_up_m_s, p.vel_max_down_m_s)
        self.lag_sp[1] = np.clip(setpoints[:, 3], -p.yaw_rate_max_rad_s, p.yaw_rate_max_rad_s)
        if wind_ne_m_s is None:
            self.drag_wind = None
        else:
            w = np.asarray(wind_ne_m_s, dtype=np.float64)
            if w.shape != (n, 2):
                raise ValueError(
                    f"wind_ne_m_s must have shape ({n}, 2) [north, east], got {w.shape}"
                )
            self.drag_wind = np.ascontiguousarray(w.T * p.drag_xy_1_s)
        self.gains = _gains(p, h_s, n)
        self.ws = _workspace(n)
        self.check_ground = True

    def load(self, s: VehicleState, duration_s: float | None = None) -> None:
        """Copy a state into the working arrays (``s`` itself is not touched).

        With ``duration_s`` (how long the state will be integrated), the ground check is
        left out when no vehicle can reach z = 0 in that time: the vertical velocity stays
        between its start and its setpoint (a lag without overshoot).
        """
        w = self.ws
        w.x[:3] = s.pos_ned_m.T
        w.x[3] = s.yaw_rad
        w.v[:3] = s.vel_ned_m_s.T
        w.v[3] = s.yaw_rate_rad_s
        w.thr[:] = s.thrust_acc_ne_m_s2.T
        w.vint[:] = s.vel_int_ne_m_s2.T
        if duration_s is None:
            self.check_ground = True
        else:
            down = np.maximum(np.maximum(s.vel_ned_m_s[:, 2], self.lag_sp[0]), 0.0)
            self.check_ground = bool(np.any(s.pos_ned_m[:, 2] + down * duration_s >= -1e-9))

    @property
    def positions(self) -> np.ndarray:
        """Current NED positions of the working state, (3, N) view."""
        return self.ws.x[:3]

    def store(self) -> VehicleState:
        """The working state as a new ``VehicleState`` (yaw wrapped to [-pi, pi))."""
        w = self.ws
        return VehicleState(
            pos_ned_m=w.x[:3].T.copy(),
            vel_ned_m_s=w.v[:3].T.copy(),
            acc_ned_m_s2=w.a[:3].T.copy(),
            yaw_rad=wrap_angle(w.x[3]),
            yaw_rate_rad_s=w.v[3].copy(),
            thrust_acc_ne_m_s2=w.thr.T.copy(),
            vel_int_ne_m_s2=w.vint.T.copy(),
        )

    def advance(self) -> None:
        """Integrate the working state over one sub-step, in place (yaw unwrapped)."""
        w, g = self.ws, self.gains
        x, v, a, thr, vint = w.x, w.v, w.a, w.thr, w.vint
        err, cmd, f, t2, t4, s1, s2 = w.err, w.cmd, w.f, w.t2, w.t4, w.s1, w.s2
        mul, add, sub = np.multiply, np.add, np.subtract
        vh = v[:2]
        trig = w.trig  # [cos, sin, cos] yaw: trig[:2] = [cos, sin], trig[1:] = [sin, cos]
        np.cos(x[3], trig[0])
        np.sin(x[3], trig[1])
        np.copyto(trig[2], trig[0])
        # Velocity error e = R(yaw) [fwd, right] - v.
        mul(trig[:2], self.fwd2, err)
        mul(trig[1:], self.right_pm, t2)
        add(err, t2, err)
        sub(err, vh, err)
        # PI command, tilt limit, anti-windup integral; s1 = |a_lim| / |a_sp| - 1.
        mul(err, g.kp, cmd)
        add(cmd, vint, cmd)
        np.hypot(cmd[0], cmd[1], s1)
        np.maximum(s1, _TINY_ARR, out=s1)
        np.divide(g.acc_max_xy, s1, s1)
        np.minimum(s1, _ONE, out=s1)
        sub(s1, _ONE, s1)
        mul(g.arw, s1, s2)
        mul(cmd, s2, t2)
        add(err, t2, t2)
        mul(t2, g.ki_h, t2)
        add(vint, t2, vint)
        add(s1, _ONE, s1)
        mul(cmd, s1, cmd)
        # Thrust acceleration approaches a_lim at the jerk limit (trapezoid over the
        # sub-step), then drag: exact exponential solution for the sub-step.
        sub(cmd, thr, cmd)
        np.hypot(cmd[0], cmd[1], s1)
        np.maximum(s1, _TINY_ARR, out=s1)
        np.divide(g.jerk_step, s1, s1)
        np.minimum(s1, _ONE, out=s1)
        mul(cmd, s1, cmd)
        mul(cmd, _HALF, f)
        add(thr, f, f)
        add(thr, cmd, thr)
        if self.drag_wind is not None:
            add(f, self.drag_wind, f)
        ah = a[:2]
        mul(vh, g.drag_decay_m1, ah)
        mul(f, g.drag_phi, t2)
        add(ah, t2, ah)
        mul(ah, g.inv_h, ah)
        # Vertical velocity and yaw rate: clipped first-order lags.
        lag = a[2:]
        sub(self.lag_sp, v[2:], lag)
        mul(lag, g.lag_gain, lag)
        np.maximum(lag, g.lag_lo, out=lag)
        np.minimum(lag, g.lag_hi, out=lag)
        # Trapezoid rule for position and yaw.
        mul(v, g.half_h, t4)
        add(x, t4, x)
        mul(a, g.h, t4)
        add(v, t4, v)
        mul(v, g.half_h, t4)
        add(x, t4, x)
        # Ground: NED z is down, the floor is z = 0.
        if self.check_ground:
            below = np.greater(x[2], _ZERO, w.below)
            if below.any():
                x[2, below] = 0.0
                v[2, below] = np.minimum(v[2, below], 0.0)
                a[2, below] = np.minimum(a[2, below], 0.0)



class ScalarSubstepIntegrator:
    """``SubstepIntegrator`` for a batch of one vehicle, in Python floats.

    The simulator steps one vehicle (``uavnav sim``, every in-the-loop env), where each of
    the batched integrator's ~45 numpy calls per sub-step costs about a microsecond on a
    one-element array; here each is a float operation. The same operations in the same
    order: + - * / min max are IEEE-exact either way; cos, sin and hypot come from the C
    library in both (``math`` and numpy's float64 loops), so results agree to the last bit
    or within an ulp of them (``tests/simvehicle/test_physics.py`` compares the two).
    Same interface: ``load``, ``advance``, ``positions`` (a (3, 1) array kept current after
    every sub-step), ``ws.history_buffer``, ``store``.
    """

    def __init__(
        self,
        setpoints: np.ndarray,
        params: DynamicsParams,
        h_s: float,
        wind_ne_m_s: np.ndarray | None,
    ) -> None:
        if setpoints.shape[0] != 1:
            raise ValueError(f"ScalarSubstepIntegrator steps one vehicle, got {setpoints.shape[0]}")
        fwd, right, vz_sp, rate_sp = (float(v) for v in setpoints[0])
        g = _gains(params, h_s, 1).floats
        assert g is not None
        self._g = g
        scale = min(1.0, g.vel_max_xy / max(math.hypot(fwd, right), _TINY))
        self._fwd = fwd * scale
        self._right = right * scale
        self._lag_sp_z = min(max(vz_sp, -g.vel_max_up), g.vel_max_down)
        self._lag_sp_r = min(max(rate_sp, -g.yaw_rate_max), g.yaw_rate_max)
        if wind_ne_m_s is None:
            self._wind = None
        else:
            w = np.asarray(wind_ne_m_s, dtype=np.float64)
            if w.shape != (1, 2):
                raise ValueError(f"wind_ne_m_s must have shape (1, 2) [north, east], got {w.shape}")
            self._wind = (float(w[0, 0]) * g.drag_xy, float(w[0, 1]) * g.drag_xy)
        self.ws = _workspace(1)
        self._pos = np.empty((3, 1))
        self.check_ground = True

    def load(self, s: VehicleState, duration_s: float | None = None) -> None:
        """Take a one-vehicle state (``s`` itself is not touched); see ``SubstepIntegrator``."""
        pos, vel = s.pos_ned_m[0], s.vel_ned_m_s[0]
        self._x = [float(pos[0]), float(pos[1]), float(pos[2]), float(s.yaw_rad[0])]
        self._v = [float(vel[0]), float(vel[1]), float(vel[2]), float(s.yaw_rate_rad_s[0])]
        self._a = [0.0, 0.0, 0.0, 0.0]
        thr, vint = s.thrust_acc_ne_m_s2[0], s.vel_int_ne_m_s2[0]
        self._thr = [float(thr[0]), float(thr[1])]
        self._vint = [float(vint[0]), float(vint[1])]
        self._pos[:, 0] = self._x[:3]
        if duration_s is None:
            self.check_ground = True
        else:
            down = max(max(self._v[2], self._lag_sp_z), 0.0)
            self.check_ground = self._x[2] + down * duration_s >= -1e-9

    @property
    def positions(self) -> np.ndarray:
        """Current NED position, (3, 1), updated in place by every ``advance``."""
        return self._pos

    def store(self) -> VehicleState:
        """The state as a new one-vehicle ``VehicleState`` (yaw wrapped to [-pi, pi))."""
        x, v, a = self._x, self._v, self._a
        return VehicleState(
            pos_ned_m=np.array([x[:3]]),
            vel_ned_m_s=np.array([v[:3]]),
            acc_ned_m_s2=np.array([a[:3]]),
            yaw_rad=wrap_angle(np.array([x[3]])),
            yaw_rate_rad_s=np.array([v[3]]),
            thrust_acc_ne_m_s2=np.array([self._thr]),
            vel_int_ne_m_s2=np.array([self._vint]),
        )

    def advance(self) -> None:
        """One sub-step: ``SubstepIntegrator.advance``'s operations on floats."""
        x, v, a, thr, vint = self._x, self._v, self._a, self._thr, self._vint
        c, s = math.cos(x[3]), math.sin(x[3])
        err_n = c * self._fwd + s * -self._right - v[0]
        err_e = s * self._fwd + c * self._right - v[1]
        g = self._g
        kp = g.kp
        cmd_n = err_n * kp + vint[0]
        cmd_e = err_e * kp + vint[1]
        s1 = min(g.acc_max_xy / max(math.hypot(cmd_n, cmd_e), _TINY), 1.0) - 1.0
        s2 = g.arw * s1
        vint[0] = vint[0] + (err_n + cmd_n * s2) * g.ki_h
        vint[1] = vint[1] + (err_e + cmd_e * s2) * g.ki_h
        s1 = s1 + 1.0
        cmd_n = cmd_n * s1 - thr[0]
        cmd_e = cmd_e * s1 - thr[1]
        s1 = min(g.jerk_step / max(math.hypot(cmd_n, cmd_e), _TINY), 1.0)
        cmd_n = cmd_n * s1
        cmd_e = cmd_e * s1
        f_n = thr[0] + cmd_n * 0.5
        f_e = thr[1] + cmd_e * 0.5
        thr[0] = thr[0] + cmd_n
        thr[1] = thr[1] + cmd_e
        if self._wind is not None:
            f_n = f_n + self._wind[0]
            f_e = f_e + self._wind[1]
        decay, phi, inv_h = g.drag_decay_m1, g.drag_phi, g.inv_h
        a[0] = (v[0] * decay + f_n * phi) * inv_h
        a[1] = (v[1] * decay + f_e * phi) * inv_h
        a[2] = min(max((self._lag_sp_z - v[2]) * g.gain_z, -g.hi_z), g.hi_z)
        a[3] = min(max((self._lag_sp_r - v[3]) * g.gain_r, -g.hi_r), g.hi_r)
        half_h, h = g.half_h, g.h
        for k in range(4):
            xk = x[k] + v[k] * half_h
            vk = v[k] + a[k] * h
            x[k] = xk + vk * half_h
            v[k] = vk
        if self.check_ground and x[2] > 0.0:
            x[2] = 0.0
            v[2] = min(v[2], 0.0)
            a[2] = min(a[2], 0.0)
        pos = self._pos
        pos[0, 0] = x[0]
        pos[1, 0] = x[1]
        pos[2, 0] = x[2]


def make_integrator(
    setpoints: np.ndarray,
    params: DynamicsParams,
    h_s: float,
    wind_ne_m_s: np.ndarray | None,
) -> SubstepIntegrator | ScalarSubstepIntegrator:
    """The integrator for this batch: the float one for one vehicle, else the batched one."""
    if setpoints.shape[0] == 1 and USE_SCALAR_PATH:
        return ScalarSubstepIntegrator(setpoints, params, h_s, wind_ne_m_s)
    return SubstepIntegrator(setpoints, params, h_s, wind_ne_m_s)


USE_SCALAR_PATH = True
"""Step batches of one vehicle with ``ScalarSubstepIntegrator`` (False: the batched one;
the tests compare the two)."""


def step_dynamics(
    state: VehicleState,
    setpoints: np.ndarray,
    dt_s: float,
    config: DynamicsConfig | DynamicsParams,
    wind_ne_m_s: np.ndarray | None = None,
) -> VehicleState:
    """Advance every vehicle by ``dt_s`` seconds under constant setpoints; no collisions.

    ``setpoints`` (N, 4) in ``SETPOINT_FIELDS`` order (body FRD velocity, yaw rate);
    ``wind_ne_m_s`` (N, 2) an optional air (gust) velocity [north, east], held over the
    step; drag acts on the velocity relative to it. Returns a new state; ``state`` is not
    modified.
    """
    n = state.num_vehicles
    params = as_params(config, n)
    sp = check_setpoints(setpoints, n)
    dt = check_dt(dt_s)
    nsub = substep_count(state, dt, params)
    integ = make_integrator(sp, params, dt / nsub, wind_ne_m_s)
    integ.load(state, dt)
    for _ in range(nsub):
        integ.advance()
    return integ.store()
