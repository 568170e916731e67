"""The tracks' motion model: constant velocity driven by white acceleration noise.

State ``x = [n, e, v_n, v_e]`` in the local NED horizontal plane (m, m/s). Over ``dt``
seconds, with acceleration spectral density ``q`` ((m/s^2)^2 per Hz, i.e. m^2/s^3) on each
axis (the continuous white-noise acceleration model of Bar-Shalom, Li and Kirubarajan,
*Estimation with Applications to Tracking and Navigation*):

    F(dt) = [[I, dt I], [0, I]],   Q(dt) = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].

A person walking at a steady pace changes velocity by about ``sqrt(q t)`` m/s over ``t``
seconds under this model (0.7 m/s per second for q = 0.5).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def cv_transition(dt_s: float) -> np.ndarray:
    """Constant-velocity transition F (4, 4) over ``dt_s`` for ``[n, e, v_n, v_e]``."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def cv_process_noise(dt_s: float, accel_psd_m2_s3: float) -> np.ndarray:
    """Process noise Q (4, 4) over ``dt_s`` of white acceleration of spectral density
    ``accel_psd_m2_s3`` on each axis."""
    q = np.zeros((4, 4))
    q[0, 0] = q[1, 1] = dt_s ** 3 / 3.0
    q[0, 2] = q[2, 0] = q[1, 3] = q[3, 1] = dt_s ** 2 / 2.0
    q[2, 2] = q[3, 3] = dt_s
    return q * accel_psd_m2_s3


def speed_sigma(vel_ne_m_s: np.ndarray, vel_cov: np.ndarray) -> float:
    """Sigma (m/s) of the speed along ``vel_ne_m_s`` (2,) given its (2, 2) covariance; at a
    standstill, the sigma along the most uncertain direction."""
    speed = math.hypot(vel_ne_m_s[0], vel_ne_m_s[1])
    if speed < 1e-9:
        return float(math.sqrt(max(np.linalg.eigvalsh(vel_cov)[-1], 0.0)))
    u = np.asarray(vel_ne_m_s) / speed
    return float(math.sqrt(max(u @ vel_cov @ u, 0.0)))


def predict_track(track: Any, dt_s: Any, accel_psd_m2_s3: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Position and its covariance of a track ``dt_s`` seconds after the track's time.

    ``track``: anything with ``pos_ne_m`` (2,), ``vel_ne_m_s`` (2,) and ``cov`` (4, 4) over
    ``[n, e, v_n, v_e]`` (a :class:`autonomy.perception.Track`). ``dt_s``: a number, or a
    1-D array of K horizons, finite and >= 0. Returns ``(pos_ne_m (2,), cov (2, 2))``, or
    ``(K, 2)`` and ``(K, 2, 2)`` for an array: the position block of ``F P F^T + Q``.
    """
    dt = np.asarray(dt_s, dtype=np.float64)
    if dt.ndim > 1 or not np.all(np.isfinite(dt)) or np.any(dt < 0):
        raise ValueError(f"dt_s must be a finite number or 1-D array of numbers >= 0 (s), "
                         f"got {dt_s!r}")
    if not (math.isfinite(accel_psd_m2_s3) and accel_psd_m2_s3 >= 0):
        raise ValueError(f"accel_psd_m2_s3 must be finite and >= 0, got {accel_psd_m2_s3!r}")
    d = np.atleast_1d(dt)
    p = np.asarray(track.cov, dtype=np.float64)
    if p.shape != (4, 4):
        raise ValueError(f"track.cov must have shape (4, 4), got {p.shape}")
    pos = np.asarray(track.pos_ne_m)[None, :] + d[:, None] * np.asarray(track.vel_ne_m_s)[None]
    pv = p[:2, 2:]
    cov = (p[None, :2, :2] + d[:, None, None] * (pv + pv.T)[None]
           + (d ** 2)[:, None, None] * p[None, 2:, 2:]
           + (accel_psd_m2_s3 * d ** 3 / 3.0)[:, None, None] * np.eye(2)[None])
    if dt.ndim == 0:
        return pos[0], cov[0]
    return pos, cov
