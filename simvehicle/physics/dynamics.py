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
) -> int:
    """Sub-steps needed for ``dt_s``: each at most ``max_substep_s`` long and, when
    ``max_travel_m`` is given, short enough that no vehicle moves farther than it
    (by ``horizontal_speed_bound``)."""
    n = max(1, math.ceil(dt_s / params.max_substep_s - 1e-9))
    if max_travel_m is not None and state.num_vehicles:
        vmax = float(np.max(horizontal_speed_bound(state, dt_s, params, wind_ne_m_s)))
        n = max(n, math.ceil(vmax * dt_s / max_travel_m - 1e-9))
    if n > MAX_SUBSTEPS:
        raise ValueError(
            f"dt_s={dt_s} would need {n} sub-steps (limit {MAX_SUBSTEPS}); step in shorter "
            "intervals"
        )
    return n


class SubstepIntegrator:
    """One step's precomputed inputs; ``advance`` integrates one sub-step in place.

    Built once per step (setpoint clipping, gains for the sub-step length), then applied
    ``n`` times to working arrays owned by the caller.
    """

    def __init__(
        self,
        setpoints: np.ndarray,
        params: DynamicsParams,
        h_s: float,
        wind_ne_m_s: np.ndarray | None,
    ) -> None:
        p = params
        fwd, right = setpoints[:, 0], setpoints[:, 1]
        speed = np.hypot(fwd, right)
        scale = np.minimum(1.0, p.vel_max_xy_m_s / np.maximum(speed, _TINY))
        self.fwd = fwd * scale
        self.right = right * scale
        self.vz_sp = np.clip(setpoints[:, 2], -p.vel_max_up_m_s, p.vel_max_down_m_s)
        self.rate_sp = np.clip(setpoints[:, 3], -p.yaw_rate_max_rad_s, p.yaw_rate_max_rad_s)
        if wind_ne_m_s is None:
            self.drag_wind = None
        else:
            w = np.asarray(wind_ne_m_s, dtype=np.float64)
            if w.shape != (setpoints.shape[0], 2):
                raise ValueError(
                    f"wind_ne_m_s must have shape ({setpoints.shape[0]}, 2) [north, east], "
                    f"got {w.shape}"
                )
            self.drag_wind = w * p.drag_xy_1_s[:, None]
        self.h = h_s
        self.half_h = 0.5 * h_s
        self.kp = 1.0 / p.tau_xy_s
        self.ki_h = p.ki_xy_1_s2 * h_s
        self.arw = 2.0 * p.tau_xy_s
        # v(h) = v e^(-d h) + f (1 - e^(-d h)) / d for a constant force f per unit mass.
        d = p.drag_xy_1_s
        self.drag_decay_m1 = np.expm1(-d * h_s)
        self.drag_phi = np.where(d > 0.0, -self.drag_decay_m1 / np.where(d > 0.0, d, 1.0), h_s)
        self.inv_h = 1.0 / h_s
        self.acc_max_xy = p.acc_max_xy_m_s2
        self.jerk_step = p.jerk_max_xy_m_s3 * h_s
        self.k_z = -np.expm1(-h_s / p.tau_z_s) / h_s
        self.k_yaw = -np.expm1(-h_s / p.tau_yaw_s) / h_s
        self.acc_max_z = p.acc_max_z_m_s2
        self.yaw_acc_max = p.yaw_acc_max_rad_s2

    def advance(self, s: VehicleState) -> None:
        """Integrate one sub-step, updating the arrays of ``s`` in place (yaw unwrapped)."""
        pos, vel, acc = s.pos_ned_m, s.vel_ned_m_s, s.acc_ned_m_s2
        thr, vint, yaw, rate = s.thrust_acc_ne_m_s2, s.vel_int_ne_m_s2, s.yaw_rad, s.yaw_rate_rad_s
        c, sn = np.cos(yaw), np.sin(yaw)
        en = c * self.fwd - sn * self.right - vel[:, 0]
        ee = sn * self.fwd + c * self.right - vel[:, 1]
        # PI command, tilt limit, anti-windup integral.
        spn = en * self.kp + vint[:, 0]
        spe = ee * self.kp + vint[:, 1]
        scale = np.minimum(1.0, self.acc_max_xy / np.maximum(np.hypot(spn, spe), _TINY))
        scale -= 1.0  # a_lim - a_sp = (scale - 1) a_sp
        vint[:, 0] += (en + self.arw * scale * spn) * self.ki_h
        vint[:, 1] += (ee + self.arw * scale * spe) * self.ki_h
        scale += 1.0
        # Thrust acceleration approaches a_lim at the jerk limit (trapezoid over the
        # sub-step), then drag: exact exponential solution for the sub-step.
        spn *= scale
        spe *= scale
        spn -= thr[:, 0]
        spe -= thr[:, 1]
        scale = np.minimum(1.0, self.jerk_step / np.maximum(np.hypot(spn, spe), _TINY))
        spn *= scale
        spe *= scale
        fn = thr[:, 0] + 0.5 * spn
        fe = thr[:, 1] + 0.5 * spe
        thr[:, 0] += spn
        thr[:, 1] += spe
        if self.drag_wind is not None:
            fn += self.drag_wind[:, 0]
            fe += self.drag_wind[:, 1]
        acc[:, 0] = (vel[:, 0] * self.drag_decay_m1 + fn * self.drag_phi) * self.inv_h
        acc[:, 1] = (vel[:, 1] * self.drag_decay_m1 + fe * self.drag_phi) * self.inv_h
        acc[:, 2] = np.clip((self.vz_sp - vel[:, 2]) * self.k_z, -self.acc_max_z, self.acc_max_z)
        pos += vel * self.half_h
        vel += acc * self.h
        pos += vel * self.half_h
        # Yaw rate.
        ar = np.clip((self.rate_sp - rate) * self.k_yaw, -self.yaw_acc_max, self.yaw_acc_max)
        yaw += rate * self.half_h
        rate += ar * self.h
        yaw += rate * self.half_h
        # Ground: NED z is down, the floor is z = 0.
        below = pos[:, 2] > 0.0
        if below.any():
            pos[below, 2] = 0.0
            vel[below, 2] = np.minimum(vel[below, 2], 0.0)
            acc[below, 2] = np.minimum(acc[below, 2], 0.0)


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
    integ = SubstepIntegrator(sp, params, dt / nsub, wind_ne_m_s)
    out = state.copy()
    for _ in range(nsub):
        integ.advance(out)
    out.yaw_rad = wrap_angle(out.yaw_rad)
    return out
