"""The runtime's tracker of moving obstacles for every slot of a ``BatchedNavSim``.

Each slot has its own :class:`autonomy.perception.MovingObstacleTracker`, fed the scans the
simulator casts between decisions when walkers are about (``BatchedNavSim.tracking_scans``,
every ``NavEnvConfig.people_scan_period_s``: the 10 Hz OBSTACLE_DISTANCE a vehicle's
runtime gets), at the pose each was cast from. What the shield predicts
(:meth:`FastTrackers.movers`) and what the map leaves out (:meth:`mover_elements`) come
from these tracks, as on the vehicle.
"""

from __future__ import annotations

import time

import numpy as np

from autonomy.braking import Movers
from autonomy.perception import MovingObstacleTracker, TrackerConfig, shield_tracks
from autonomy.safety import MoverTracks, RangeScan
from simvehicle.lidar import to_obstacle_distance
from training.envs.core import BatchedNavSim


class FastTrackers:
    """One tracker per slot of ``sim`` (module docstring)."""

    def __init__(self, sim: BatchedNavSim, config: TrackerConfig | None = None,
                 sigma_gain: float = 1.0) -> None:
        self.sim = sim
        self.trackers = [MovingObstacleTracker(config) for _ in range(sim.num_envs)]
        self.sigma_gain = float(sigma_gain)
        self.increment_deg = to_obstacle_distance(np.full((1, sim.lidar.num_beams), np.inf),
                                                  sim.lidar).increment_deg
        self.max_cm = float(sim.lidar.max_distance_cm)
        self.update_s: list[float] = []  # wall seconds per tracker update (one slot, one scan)

    def reset(self, slots: np.ndarray) -> None:
        for i in np.atleast_1d(slots):
            self.trackers[int(i)].reset()

    def scan(self, distances_cm: np.ndarray, t_s: float) -> RangeScan:
        return RangeScan(distances_cm, self.increment_deg, 0.0, self.max_cm, float(t_s))

    def update(self, active: np.ndarray) -> None:
        """Feed every active slot the scans its last step cast."""
        for t, cm, pos, yaw in self.sim.tracking_scans:
            tt = np.broadcast_to(np.asarray(t, dtype=np.float64), (self.sim.num_envs,))
            for i in np.flatnonzero(active):
                t0 = time.perf_counter()
                self.trackers[i].update(self.scan(cm[i], tt[i]), pos[i], float(yaw[i]),
                                        float(tt[i]))
                self.update_s.append(time.perf_counter() - t0)

    def movers(self, pos_ne_m: np.ndarray, yaw_rad: np.ndarray, t_s: np.ndarray,
               active: np.ndarray) -> Movers:
        """Every slot's moving tracks predicted to ``t_s`` (N,), in its body frame at
        ``pos_ne_m`` (N, 2), ``yaw_rad`` (N,); keep-off radius = the track's radius plus
        ``sigma_gain`` x its largest position sigma; velocity sigma likewise."""
        n = self.sim.num_envs
        rows = [MoverTracks.from_tracks(shield_tracks(self.trackers[i]),
                                        self.trackers[i].predict, float(t_s[i]), self.sigma_gain)
                if active[i] else None for i in range(n)]
        m = max(1, max((r.radius_m.size for r in rows if r is not None), default=0))
        p, v = np.zeros((n, m, 2)), np.zeros((n, m, 2))
        rad, sig = np.zeros((n, m)), np.zeros((n, m))
        for i, r in enumerate(rows):
            if r is not None and r.radius_m.size:
                k = r.radius_m.size
                p[i, :k], v[i, :k], rad[i, :k], sig[i, :k] = (r.pos_ne_m, r.vel_ne_m_s,
                                                              r.radius_m, r.sigma_vel_m_s)
        return Movers.from_ne(p, v, rad, sig, pos_ne_m, yaw_rad)

    def mover_elements(self, slot: int, distances_cm: np.ndarray, pos_ne_m: np.ndarray,
                       yaw_rad: float) -> np.ndarray:
        """Which elements of this scan of ``slot`` are its moving tracks (bool (72,))."""
        return self.trackers[slot].mover_elements(self.scan(distances_cm, 0.0), pos_ne_m,
                                                  float(yaw_rad))
