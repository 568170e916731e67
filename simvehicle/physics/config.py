"""Vehicle-response parameters: the typed config and its array form for batched stepping.

``DynamicsConfig`` holds plain floats (hashable, comparable, one source of defaults). The
defaults of the response parameters were fitted to a PX4 SITL recording (SIH quadrotor,
default parameters) by ``bench/fit_px4_response.py``; see ``docs/simulation.md``.

``DynamicsParams`` is the array form the step functions use. Built from one config it holds
arrays of shape ``(1,)`` shared by any batch; built from a sequence of configs, one value per
vehicle (shape ``(N,)``), so a batch can fly N different vehicles in one call (domain
randomisation, batched fits).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class DynamicsConfig:
    """How the simulated multicopter answers velocity / yaw-rate setpoints.

    Horizontal (NED north/east), shaped like PX4's velocity controller flying a body with
    linear drag (see ``dynamics``): the acceleration command is
    ``(v_sp - v) / tau_xy_s + integral``, the integral grows with gain ``ki_xy_1_s2``
    (with PX4's tracking anti-windup); the command is limited in norm to
    ``acc_max_xy_m_s2`` (the tilt limit) and the thrust acceleration the vehicle actually
    produces follows it at a rate of at most ``jerk_max_xy_m_s3`` (attitude response);
    drag ``drag_xy_1_s`` acts on the velocity relative to the air, so the top speed is
    ``acc_max_xy_m_s2 / drag_xy_1_s``. With ``ki_xy_1_s2`` and ``drag_xy_1_s`` zero and loose
    limits this is a first-order lag of time constant ``tau_xy_s``.
    Vertical (NED down): first-order lag ``tau_z_s``, acceleration limit ``acc_max_z_m_s2``.
    Yaw: the yaw rate follows its setpoint through a first-order lag ``tau_yaw_s`` with the
    yaw acceleration limited to ``yaw_acc_max_rad_s2``.
    Setpoints are clipped to ``vel_max_xy_m_s`` (horizontal norm, like MPC_XY_VEL_MAX),
    ``vel_max_up_m_s`` / ``vel_max_down_m_s`` (MPC_Z_VEL_MAX_UP / _DN) and
    ``yaw_rate_max_rad_s`` (MC_YAWRATE_MAX).

    The defaults of tau_xy_s, ki_xy_1_s2, drag_xy_1_s, jerk_max_xy_m_s3, tau_yaw_s and
    yaw_acc_max_rad_s2 are the fit to the PX4 SIH recording; acc_max_xy_m_s2 is
    g tan(45 deg) (MPC_TILTMAX_AIR), never reached in that recording; the vertical ones
    follow PX4 defaults (MPC_Z_VEL_P_ACC = 4 -> 0.25 s).

    Integration: each step is cut into sub-steps no longer than ``max_substep_s``; with a
    geometry, also short enough that no vehicle travels more than
    ``max_substep_travel_radius_frac`` of its radius per sub-step (no tunnelling).
    """

    tau_xy_s: float = 0.638
    ki_xy_1_s2: float = 0.431
    drag_xy_1_s: float = 1.0
    acc_max_xy_m_s2: float = 9.81
    jerk_max_xy_m_s3: float = 3.37
    vel_max_xy_m_s: float = 12.0
    tau_z_s: float = 0.25
    acc_max_z_m_s2: float = 4.0
    vel_max_up_m_s: float = 3.0
    vel_max_down_m_s: float = 1.5
    tau_yaw_s: float = 0.486
    yaw_acc_max_rad_s2: float = 0.379
    yaw_rate_max_rad_s: float = math.radians(200.0)
    max_substep_s: float = 0.025
    max_substep_travel_radius_frac: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise TypeError(
                    f"DynamicsConfig.{f.name} must be a number, got {type(value).__name__}; "
                    "for per-vehicle values build DynamicsParams.from_configs([...])"
                )
            may_be_zero = f.name in ("ki_xy_1_s2", "drag_xy_1_s")
            if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not may_be_zero):
                bound = ">= 0" if may_be_zero else "> 0"
                raise ValueError(
                    f"DynamicsConfig.{f.name} must be finite and {bound}, got {value!r}"
                )
        if self.max_substep_travel_radius_frac > 1.0:
            raise ValueError(
                "DynamicsConfig.max_substep_travel_radius_frac must be <= 1 (a sub-step "
                f"longer than the vehicle radius can skip thin obstacles), got "
                f"{self.max_substep_travel_radius_frac!r}"
            )
        fastest_s = min(self.tau_xy_s, self.tau_z_s, self.tau_yaw_s)
        if self.drag_xy_1_s > 0.0:
            fastest_s = min(fastest_s, 1.0 / self.drag_xy_1_s)
        if self.max_substep_s > 0.2 * fastest_s:
            raise ValueError(
                f"DynamicsConfig.max_substep_s={self.max_substep_s} is too long for the "
                f"fastest time constant ({fastest_s:.3g} s): keep it <= {0.2 * fastest_s:.3g} s "
                "so the explicit integration stays accurate"
            )


# Parameters that may differ per vehicle; the integration settings are batch-wide.
PER_VEHICLE_FIELDS = (
    "tau_xy_s",
    "ki_xy_1_s2",
    "drag_xy_1_s",
    "acc_max_xy_m_s2",
    "jerk_max_xy_m_s3",
    "vel_max_xy_m_s",
    "tau_z_s",
    "acc_max_z_m_s2",
    "vel_max_up_m_s",
    "vel_max_down_m_s",
    "tau_yaw_s",
    "yaw_acc_max_rad_s2",
    "yaw_rate_max_rad_s",
)


@dataclass(frozen=True)
class DynamicsParams:
    """Array form of ``DynamicsConfig``.

    Each per-vehicle field is an array of shape ``(1,)`` (one value for the whole batch) or
    ``(N,)`` (one per vehicle); it broadcasts against ``(N,)`` arrays. ``max_substep_s`` and
    ``max_substep_travel_radius_frac`` are batch-wide floats.
    """

    tau_xy_s: np.ndarray
    ki_xy_1_s2: np.ndarray
    drag_xy_1_s: np.ndarray
    acc_max_xy_m_s2: np.ndarray
    jerk_max_xy_m_s3: np.ndarray
    vel_max_xy_m_s: np.ndarray
    tau_z_s: np.ndarray
    acc_max_z_m_s2: np.ndarray
    vel_max_up_m_s: np.ndarray
    vel_max_down_m_s: np.ndarray
    tau_yaw_s: np.ndarray
    yaw_acc_max_rad_s2: np.ndarray
    yaw_rate_max_rad_s: np.ndarray
    max_substep_s: float
    max_substep_travel_radius_frac: float

    @property
    def batch_size(self) -> int | None:
        """Number of vehicles the arrays are sized for, or None when shared by any batch."""
        n = self.tau_xy_s.shape[0]
        return None if n == 1 else n

    @classmethod
    def from_config(cls, config: DynamicsConfig) -> DynamicsParams:
        """One config shared by every vehicle of any batch size."""
        per_vehicle = {
            name: np.array([getattr(config, name)], dtype=np.float64) for name in PER_VEHICLE_FIELDS
        }
        return cls(
            **per_vehicle,
            max_substep_s=config.max_substep_s,
            max_substep_travel_radius_frac=config.max_substep_travel_radius_frac,
        )

    @classmethod
    def from_configs(cls, configs: Sequence[DynamicsConfig]) -> DynamicsParams:
        """One config per vehicle; the integration settings are the finest of them all."""
        if len(configs) == 0:
            raise ValueError("DynamicsParams.from_configs needs at least one DynamicsConfig")
        per_vehicle = {
            name: np.array([getattr(c, name) for c in configs], dtype=np.float64)
            for name in PER_VEHICLE_FIELDS
        }
        return cls(
            **per_vehicle,
            max_substep_s=min(c.max_substep_s for c in configs),
            max_substep_travel_radius_frac=min(c.max_substep_travel_radius_frac for c in configs),
        )


def as_params(config: DynamicsConfig | DynamicsParams, num_vehicles: int) -> DynamicsParams:
    """Accept either form and check that per-vehicle arrays fit ``num_vehicles``."""
    if isinstance(config, DynamicsConfig):
        return DynamicsParams.from_config(config)
    if not isinstance(config, DynamicsParams):
        raise TypeError(f"expected DynamicsConfig or DynamicsParams, got {type(config).__name__}")
    n = config.batch_size
    if n is not None and n != num_vehicles:
        raise ValueError(
            f"DynamicsParams holds values for {n} vehicles but the batch has {num_vehicles}; "
            "build it from one config per vehicle or from a single shared config"
        )
    return config
