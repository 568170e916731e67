"""``BatchedMulticopter``: N simulated vehicles in one room, stepped together.

A thin stateful wrapper over the pure ``step_with_collisions``: it owns the state, the gust
process and the random generator. The same class serves one vehicle behind the MAVLink
endpoint and hundreds in the training environment.
"""

from __future__ import annotations

import numpy as np

from simvehicle.disturbance import (
    DisturbanceConfig,
    initial_gusts,
    next_gusts,
    noisy_measurement,
)
from simvehicle.world.geometry import Geometry

from .collision import StepResult, step_with_known_clearance
from .config import DynamicsConfig, DynamicsParams, as_params
from .state import VehicleState, wrap_angle

DEFAULT_DYNAMICS = DynamicsConfig()
NO_DISTURBANCE = DisturbanceConfig()


def _as_index(idx: np.ndarray | int | slice, num_vehicles: int) -> np.ndarray:
    """Normalise an int, int array, bool mask or slice to an array of vehicle rows."""
    if isinstance(idx, slice):
        return np.arange(num_vehicles)[idx]
    arr = np.asarray(idx)
    if arr.dtype == bool:
        if arr.shape != (num_vehicles,):
            raise ValueError(
                f"a boolean vehicle mask must have shape ({num_vehicles},), got {arr.shape}"
            )
        return np.flatnonzero(arr)
    if not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(
            f"vehicle index must be ints, a bool mask or a slice, got dtype {arr.dtype}"
        )
    arr = arr.reshape(-1)
    if arr.size and (arr.min() < -num_vehicles or arr.max() >= num_vehicles):
        raise IndexError(f"vehicle index out of range for {num_vehicles} vehicles: {arr}")
    return arr % num_vehicles if arr.size else arr


class BatchedMulticopter:
    """N multicopters answering body-frame velocity + yaw-rate setpoints.

    ``state`` is the true state (NED, see ``VehicleState``); ``measured()`` is what the
    sensors would report. Randomness (gusts, sensor noise) comes only from ``rng``; with
    ``rng=None`` an unseeded generator is used. ``config`` may be one ``DynamicsConfig``
    for all vehicles or ``DynamicsParams.from_configs`` with one per vehicle.
    Vehicles start on the ground at the origin, at rest, facing north: call ``reset``.
    """

    def __init__(
        self,
        num_vehicles: int,
        geometry: Geometry | None = None,
        *,
        vehicle_radius_m: float = 0.3,
        config: DynamicsConfig | DynamicsParams = DEFAULT_DYNAMICS,
        disturbance: DisturbanceConfig = NO_DISTURBANCE,
        rng: np.random.Generator | None = None,
    ) -> None:
        n = int(num_vehicles)
        if n < 1:
            raise ValueError(f"num_vehicles must be >= 1, got {num_vehicles!r}")
        if not float(vehicle_radius_m) > 0.0:
            raise ValueError(f"vehicle_radius_m must be > 0, got {vehicle_radius_m!r}")
        if not isinstance(disturbance, DisturbanceConfig):
            raise TypeError(
                f"disturbance must be a DisturbanceConfig, got {type(disturbance).__name__}"
            )
        self.num_vehicles = n
        self.geometry = geometry
        self.vehicle_radius_m = float(vehicle_radius_m)
        self.params = as_params(config, n)
        self.config = config
        self.disturbance = disturbance
        self.rng = rng if rng is not None else np.random.default_rng()
        self.state = VehicleState.zeros(n)
        self.gust_ne_m_s = initial_gusts(n, disturbance, self.rng)
        # (geometry, horizontal positions, their clearance) after the last step.
        self._last_clearance: tuple[Geometry, np.ndarray, np.ndarray] | None = None

    def reset(
        self,
        idx: np.ndarray | int | slice,
        pos_ned_m: np.ndarray,
        yaw_rad: np.ndarray | float,
    ) -> None:
        """Place the chosen vehicles at ``pos_ned_m`` ((K, 3) or (3,)) with ``yaw_rad``
        ((K,) or scalar), at rest: velocity, accelerations, yaw rate and controller state
        zeroed, gusts redrawn.
        ``idx``: int, int array, bool mask over all vehicles, or slice.
        """
        rows = _as_index(idx, self.num_vehicles)
        k = rows.size
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        if pos.shape == (3,):
            pos = np.broadcast_to(pos, (k, 3))
        if pos.shape != (k, 3):
            raise ValueError(
                f"pos_ned_m must have shape ({k}, 3) or (3,) for {k} vehicles, got {pos.shape}"
            )
        yaw = np.asarray(yaw_rad, dtype=np.float64)
        if yaw.ndim == 0:
            yaw = np.broadcast_to(yaw, (k,))
        if yaw.shape != (k,):
            raise ValueError(f"yaw_rad must have shape ({k},) or be a scalar, got {yaw.shape}")
        if not (np.isfinite(pos).all() and np.isfinite(yaw).all()):
            raise ValueError("reset pose must be finite (got NaN/inf)")
        if (pos[:, 2] > 0.0).any():
            raise ValueError(
                "pos_ned_m z must be <= 0 (NED z is down, the ground is z = 0; fly at "
                f"z = -altitude), got z = {pos[:, 2].max()}"
            )
        s = self.state
        s.pos_ned_m[rows] = pos
        s.vel_ned_m_s[rows] = 0.0
        s.acc_ned_m_s2[rows] = 0.0
        s.yaw_rad[rows] = wrap_angle(yaw)
        s.yaw_rate_rad_s[rows] = 0.0
        s.thrust_acc_ne_m_s2[rows] = 0.0
        s.vel_int_ne_m_s2[rows] = 0.0
        if self.disturbance.has_gusts and k:
            self.gust_ne_m_s[rows] = initial_gusts(k, self.disturbance, self.rng)

    def step(self, setpoints: np.ndarray, dt_s: float) -> StepResult:
        """Fly every vehicle for ``dt_s`` under ``setpoints`` (N, 4) in SETPOINT_FIELDS
        order; collided vehicles are stopped at the contact point and reported."""
        wind = self.gust_ne_m_s if self.disturbance.has_gusts else None
        self.state, result = step_with_known_clearance(
            self.state,
            setpoints,
            dt_s,
            self.params,
            self.geometry,
            self.vehicle_radius_m,
            wind,
            self._start_clearance(),
        )
        if self.geometry is not None:
            self._last_clearance = (
                self.geometry,
                self.state.pos_ned_m[:, :2].copy(),
                result.clearance_m.copy(),
            )
        if wind is not None:
            self.gust_ne_m_s = next_gusts(self.gust_ne_m_s, dt_s, self.disturbance, self.rng)
        return result

    def _start_clearance(self) -> np.ndarray | None:
        """Clearance of the current positions, re-evaluated only for vehicles that moved
        (reset, or state edited) since the last step; None when nothing is known."""
        last = self._last_clearance
        if last is None or last[0] is not self.geometry:
            return None
        geometry, pos_ne, clearance = last
        now = self.state.pos_ned_m[:, :2]
        if now.shape != pos_ne.shape:
            return None
        moved = np.flatnonzero((now != pos_ne).any(axis=1))
        clearance = clearance.copy()
        if moved.size:
            clearance[moved] = geometry.clearance(now[moved])
        return clearance

    def measured(self) -> VehicleState:
        """A copy of the state with the configured sensor noise (draws from ``rng``)."""
        s = self.state
        if not self.disturbance.has_sensor_noise:
            return s.copy()
        pos, vel, yaw, rate = noisy_measurement(
            s.pos_ned_m, s.vel_ned_m_s, s.yaw_rad, s.yaw_rate_rad_s, self.disturbance, self.rng
        )
        return VehicleState(
            pos,
            vel,
            s.acc_ned_m_s2.copy(),
            yaw,
            rate,
            s.thrust_acc_ne_m_s2.copy(),
            s.vel_int_ne_m_s2.copy(),
        )
