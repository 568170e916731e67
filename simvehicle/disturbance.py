"""Disturbances for the simulated vehicle: horizontal wind gusts and sensor noise.

Everything is off by default and all randomness comes from the ``numpy.random.Generator``
handed in (the simulator's), drawn in a fixed order, so a seed fixes a whole rollout.

Gusts: an Ornstein-Uhlenbeck velocity [north, east] per vehicle with stationary standard
deviation ``wind_gust_std_m_s`` per axis and correlation time ``wind_gust_tau_s``, updated
exactly for any step length. The dynamics add it to the velocity target, so the vehicle is
pushed off its setpoint with its own response lag. It stands for the part of the wind the
autopilot does not reject; a steady wind is not modelled because PX4's velocity integrator
removes it.

Sensor noise: white Gaussian noise added by ``noisy_measurement`` to a copy of the true
state (what the telemetry reports), never fed back into the dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class DisturbanceConfig:
    """Noise and gust levels; every default is 0 (off) except the gust correlation time.

    pos_noise_std_m: per NED axis. vel_noise_std_m_s: per NED axis. yaw_noise_std_rad and
    yaw_rate_noise_std_rad_s: on the measured yaw (wrapped) and yaw rate.
    wind_gust_std_m_s: stationary std of each horizontal gust component.
    wind_gust_tau_s: gust correlation time (s).
    """

    pos_noise_std_m: float = 0.0
    vel_noise_std_m_s: float = 0.0
    yaw_noise_std_rad: float = 0.0
    yaw_rate_noise_std_rad_s: float = 0.0
    wind_gust_std_m_s: float = 0.0
    wind_gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise TypeError(
                    f"DisturbanceConfig.{f.name} must be a number, got {type(value).__name__}"
                )
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(
                    f"DisturbanceConfig.{f.name} must be finite and >= 0, got {value!r}"
                )
        if self.wind_gust_tau_s <= 0.0:
            raise ValueError(
                f"DisturbanceConfig.wind_gust_tau_s must be > 0, got {self.wind_gust_tau_s!r}"
            )

    @property
    def has_gusts(self) -> bool:
        return self.wind_gust_std_m_s > 0.0

    @property
    def has_sensor_noise(self) -> bool:
        return (
            self.pos_noise_std_m > 0.0
            or self.vel_noise_std_m_s > 0.0
            or self.yaw_noise_std_rad > 0.0
            or self.yaw_rate_noise_std_rad_s > 0.0
        )


def initial_gusts(
    num_vehicles: int, config: DisturbanceConfig, rng: np.random.Generator
) -> np.ndarray:
    """Gust velocities (num_vehicles, 2) [north, east] drawn from the stationary law.

    Draws nothing (and returns zeros) when gusts are off.
    """
    if not config.has_gusts:
        return np.zeros((num_vehicles, 2))
    return rng.normal(0.0, config.wind_gust_std_m_s, size=(num_vehicles, 2))


def next_gusts(
    gusts_ne_m_s: np.ndarray,
    dt_s: float,
    config: DisturbanceConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Exact Ornstein-Uhlenbeck update of the gusts over ``dt_s``; returns a new array."""
    if not config.has_gusts:
        return gusts_ne_m_s
    decay = math.exp(-dt_s / config.wind_gust_tau_s)
    drive = config.wind_gust_std_m_s * math.sqrt(max(0.0, 1.0 - decay * decay))
    return gusts_ne_m_s * decay + rng.normal(0.0, drive, size=gusts_ne_m_s.shape)


def noisy_measurement(
    pos_ned_m: np.ndarray,
    vel_ned_m_s: np.ndarray,
    yaw_rad: np.ndarray,
    yaw_rate_rad_s: np.ndarray,
    config: DisturbanceConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Copies of the four arrays with the configured white noise added (yaw re-wrapped).

    A quantity whose noise is off is copied without drawing random numbers.
    """
    pos = pos_ned_m.copy()
    vel = vel_ned_m_s.copy()
    yaw = yaw_rad.copy()
    rate = yaw_rate_rad_s.copy()
    if config.pos_noise_std_m > 0.0:
        pos += rng.normal(0.0, config.pos_noise_std_m, size=pos.shape)
    if config.vel_noise_std_m_s > 0.0:
        vel += rng.normal(0.0, config.vel_noise_std_m_s, size=vel.shape)
    if config.yaw_noise_std_rad > 0.0:
        yaw += rng.normal(0.0, config.yaw_noise_std_rad, size=yaw.shape)
        yaw = (yaw + np.pi) % (2.0 * np.pi) - np.pi
    if config.yaw_rate_noise_std_rad_s > 0.0:
        rate += rng.normal(0.0, config.yaw_rate_noise_std_rad_s, size=rate.shape)
    return pos, vel, yaw, rate
