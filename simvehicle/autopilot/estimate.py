"""The autopilot's state estimate as PX4's EKF2 reports it: position right, velocity biased.

A real PX4 reports an estimate, not the truth. In a PX4 SITL recording (SIH quadrotor,
default parameters; see docs/mavlink.md) LOCAL_POSITION_NED's position is smooth and
close to the truth, while its velocity disagrees with the derivative of its own position
by a slowly wandering error: per horizontal axis std ~0.18 m/s, autocorrelation 0.97 at
0.5 s, 0.89 at 1 s, 0.66 at 2 s, 0.43 at 3 s, ~0 at 5 s (correlation time, the integral
of the autocorrelation, ~2.7 s); vertically smaller and faster. On top sits a little
white jitter (~1.3 mm, ~1.2 cm/s).

The model here:

* reported position = true position + white jitter (``pos_jitter_std_m`` per axis);
* reported velocity = true velocity + b + white jitter (``vel_jitter_std_m_s``), where
  b = (b_north, b_east, b_down) is a Gauss-Markov process per axis with stationary std
  ``vel_std_m_s`` / ``vert_vel_std_m_s`` and correlation time ``vel_tau_s`` /
  ``vert_vel_tau_s`` (the integral of its autocorrelation, so the position drift it
  causes over windows much longer than tau, variance 2 std^2 tau T, does not depend on
  the order). ``order`` 1 is the first-order process (autocorrelation exp(-t/tau));
  ``order`` 2 (default) two first-order stages of tau/2 in cascade (autocorrelation
  (1 + 2t/tau) exp(-2t/tau)), smooth like PX4's at short lags. Both are stepped on the
  physics step grid, the first stage exactly, the second as the exact response to it,
  with the drive scaled so that the stationary std is exactly the configured one;
* b is held at 0 while the vehicle is on the ground (PX4 fuses zero velocity there) and
  starts from 0 at takeoff, so the reported velocity never jumps;
* closed loop: PX4's velocity controller drives its *estimated* velocity to the setpoint,
  so the vehicle's true velocity settles at setpoint - b. The flight model therefore hands
  the physics the velocity command minus b (see :mod:`simvehicle.autopilot.flight`).

Every stream that carries the estimate uses the same numbers (LOCAL_POSITION_NED,
ODOMETRY, GLOBAL_POSITION_INT, VFR_HUD). Collisions, the lidar and GPS_RAW_INT stay on
the true pose.

Random numbers come from the generators handed in, drawn in blocks: the bias from one
(its sequence depends only on the physics steps taken), the jitter from another (one draw
per reported instant), so a seed fixes both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

PRESETS = ("px4", "off")
"""Names accepted by :meth:`EstimateErrorConfig.preset` (``uavnav sim --estimate-error``)."""


@dataclass(frozen=True)
class EstimateErrorConfig:
    """Error of the reported estimate (defaults: PX4-like, measured from PX4 SITL).

    vel_std_m_s / vel_tau_s: stationary std and correlation time (integral of the
      autocorrelation) of the horizontal velocity error (per axis, north and east).
    vert_vel_std_m_s / vert_vel_tau_s: the same for the vertical (down) axis.
    order: 1 (first-order Gauss-Markov) or 2 (two stages of tau/2: smoother).
    pos_jitter_std_m / vel_jitter_std_m_s: white noise on each reported position /
      velocity component.
    All zero (``preset("off")``): the telemetry is the true state, exactly consistent.
    """

    vel_std_m_s: float = 0.18
    vel_tau_s: float = 2.5
    vert_vel_std_m_s: float = 0.08
    vert_vel_tau_s: float = 1.2
    pos_jitter_std_m: float = 0.0013
    vel_jitter_std_m_s: float = 0.012
    order: int = 2

    def __post_init__(self) -> None:
        if self.order not in (1, 2) or isinstance(self.order, bool):
            raise ValueError(f"EstimateErrorConfig.order must be 1 or 2, got {self.order!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(
                    f"EstimateErrorConfig.{f.name} must be a number, got {type(value).__name__}"
                )
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(
                    f"EstimateErrorConfig.{f.name} must be finite and >= 0, got {value!r}"
                )
        for tau in ("vel_tau_s", "vert_vel_tau_s"):
            if getattr(self, tau) <= 0.0:
                raise ValueError(f"EstimateErrorConfig.{tau} must be > 0 s")

    @classmethod
    def preset(cls, name: str) -> EstimateErrorConfig:
        """``"px4"`` (the defaults) or ``"off"`` (no error at all)."""
        if name == "px4":
            return cls()
        if name == "off":
            return cls(vel_std_m_s=0.0, vert_vel_std_m_s=0.0, pos_jitter_std_m=0.0,
                       vel_jitter_std_m_s=0.0)
        raise ValueError(f"unknown estimate error preset {name!r}; use one of {PRESETS}")

    def autocorrelation(self, lag_s: float, vertical: bool = False) -> float:
        """The model's autocorrelation of b at ``lag_s`` (continuous time)."""
        tau = self.vert_vel_tau_s if vertical else self.vel_tau_s
        x = abs(lag_s) / tau
        if self.order == 1:
            return math.exp(-x)
        return (1.0 + 2.0 * x) * math.exp(-2.0 * x)

    @property
    def has_bias(self) -> bool:
        return self.vel_std_m_s > 0.0 or self.vert_vel_std_m_s > 0.0

    @property
    def has_jitter(self) -> bool:
        return self.pos_jitter_std_m > 0.0 or self.vel_jitter_std_m_s > 0.0


class NormalPool:
    """Standard normal numbers from ``rng``, drawn ``block`` at a time (cheap per call)."""

    def __init__(self, rng: np.random.Generator, block: int = 1536) -> None:
        self._rng = rng
        self._block = block
        self._values: list[float] = []
        self._next = 0

    def take(self, n: int) -> list[float]:
        if self._next + n > len(self._values):
            self._values = self._rng.standard_normal(self._block).tolist()
            self._next = 0
        out = self._values[self._next:self._next + n]
        self._next += n
        return out


class VelocityBias:
    """The velocity error b (north, east, down) in m/s; stepped with the physics."""

    def __init__(self, config: EstimateErrorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.value = (0.0, 0.0, 0.0)
        self._stage = [0.0, 0.0, 0.0]  # order 2: the first stage of each axis
        self._pool = NormalPool(rng)
        self._coeffs: tuple[float, list[tuple[float, float, float]]] | None = None

    def _axis_coeffs(self, dt_s: float) -> list[tuple[float, float, float]]:
        """Per axis (decay, coupling, drive) of one step of ``dt_s``."""
        cached = self._coeffs
        if cached is not None and cached[0] == dt_s:
            return cached[1]
        c = self.config
        out = []
        for std, tau in ((c.vel_std_m_s, c.vel_tau_s), (c.vel_std_m_s, c.vel_tau_s),
                         (c.vert_vel_std_m_s, c.vert_vel_tau_s)):
            if c.order == 1:
                phi = math.exp(-dt_s / tau)
                out.append((phi, 0.0, std * math.sqrt(1.0 - phi * phi)))
                continue
            a = 2.0 / tau  # two stages of tau / 2
            phi = math.exp(-a * dt_s)
            coupling = a * dt_s * phi  # the second stage's response to the first
            # Stationary covariance of (stage, b) for a unit drive; scale to hit std.
            p11 = 1.0 / (1.0 - phi * phi)
            p12 = phi * coupling * p11 / (1.0 - phi * phi)
            p22 = (coupling * coupling * p11 + 2.0 * coupling * phi * p12) / (1.0 - phi * phi)
            out.append((phi, coupling, std / math.sqrt(p22)))
        self._coeffs = (dt_s, out)
        return out

    def step(self, dt_s: float, in_air: bool) -> None:
        """Advance by ``dt_s``; on the ground the error is 0 (and starts from 0 at takeoff)."""
        if not in_air or not self.config.has_bias:
            self.reset()
            return
        w = self._pool.take(3)
        coeffs = self._axis_coeffs(dt_s)
        b = list(self.value)
        stage = self._stage
        for i, (phi, coupling, drive) in enumerate(coeffs):
            if coupling == 0.0:
                b[i] = phi * b[i] + drive * w[i]
            else:
                b[i] = phi * b[i] + coupling * stage[i]
                stage[i] = phi * stage[i] + drive * w[i]
        self.value = (b[0], b[1], b[2])

    def reset(self) -> None:
        self.value = (0.0, 0.0, 0.0)
        self._stage = [0.0, 0.0, 0.0]


class Jitter:
    """White jitter of one reported instant: (dpos NED m, dvel NED m/s)."""

    ZERO = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def __init__(self, config: EstimateErrorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._pool = NormalPool(rng)

    def draw(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        c = self.config
        if not c.has_jitter:
            return self.ZERO
        w = self._pool.take(6)
        sp, sv = c.pos_jitter_std_m, c.vel_jitter_std_m_s
        return ((sp * w[0], sp * w[1], sp * w[2]), (sv * w[3], sv * w[4], sv * w[5]))


def velocity_error_stats(
    t_s: np.ndarray, pos: np.ndarray, vel: np.ndarray, *, rate_hz: float = 30.0,
    smooth_s: float = 0.3, lags_s: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 5.0),
) -> dict:
    """How far a reported velocity disagrees with the reported position's derivative.

    ``t_s`` (N,) sample times, ``pos`` / ``vel`` (N, 3) NED, e.g. LOCAL_POSITION_NED of
    one flight in the air. The series is resampled on a ``rate_hz`` grid; position and
    velocity are smoothed with a ``smooth_s`` moving average; d = (central difference of
    the smoothed position over ``smooth_s``) - smoothed velocity, per axis. Returns
    ``d_std``, ``d_mean`` (3,), ``autocorr`` {lag s: (3,)} of d, and the white jitter
    ``pos_jitter_std`` / ``vel_jitter_std`` (3,): the std of position / velocity around
    their moving average. This is how docs/mavlink.md measured PX4 SITL's figures.
    """
    t = np.asarray(t_s, dtype=float)
    grid = np.arange(t[0], t[-1], 1.0 / rate_hz)
    p = np.stack([np.interp(grid, t, np.asarray(pos, dtype=float)[:, i]) for i in range(3)], 1)
    v = np.stack([np.interp(grid, t, np.asarray(vel, dtype=float)[:, i]) for i in range(3)], 1)
    n = max(int(round(smooth_s * rate_hz)), 1)
    kernel = np.ones(n) / n

    def smooth(x: np.ndarray) -> np.ndarray:
        return np.stack([np.convolve(x[:, i], kernel, mode="same") for i in range(3)], 1)

    ps, vs = smooth(p), smooth(v)
    h = max(n // 2, 1)
    deriv = (ps[2 * h:] - ps[:-2 * h]) / (grid[2 * h:] - grid[:-2 * h])[:, None]
    d = (deriv - vs[h:-h])[n:-n]  # drop the edges the moving average cannot see
    dc = d - d.mean(axis=0)
    var = (dc * dc).mean(axis=0)
    norm = np.where(var > 0.0, var, np.nan)  # a constant axis has no autocorrelation
    autocorr = {}
    for lag in lags_s:
        k = int(round(lag * rate_hz))
        autocorr[lag] = (dc[:-k] * dc[k:]).mean(axis=0) / norm if 0 < k < len(dc) else None
    return {
        "d_std": np.sqrt(var),
        "d_mean": d.mean(axis=0),
        "autocorr": autocorr,
        "pos_jitter_std": (p - ps)[n:-n].std(axis=0),
        "vel_jitter_std": (v - vs)[n:-n].std(axis=0),
        "samples": len(d),
    }
