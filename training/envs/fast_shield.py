"""The safety shield of the fast simulation: the runtime's ``SafetyShield`` for every vehicle
slot of a ``BatchedNavSim``, its braking verdicts computed for all slots at once.

The fast evaluation (``uavnav eval --shield on``) and training with the shield in the loop
(``NavEnvConfig.shield``) both fly through it.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np

from autonomy.braking import UINT16_UNKNOWN, Movers, ResponseState, ScanArcs, admissible_speeds
from autonomy.safety import RangeScan, SafetyConfig, SafetyInput, SafetyShield
from simvehicle.lidar import cast, to_obstacle_distance
from training.envs.core import BatchedNavSim

PEOPLE_MODES = ("tracked", "truth", "off")


class FastShield:
    """One ``SafetyShield`` per vehicle slot of a ``BatchedNavSim`` (each logs and counts its
    own interventions), fed the braking shield's verdicts for all slots at once: the slots'
    OBSTACLE_DISTANCE views and their exact velocity-controller state from the physics.

    ``scan_drop_pct``: each decision, each slot's new scan is lost with this probability
    (seeded) and the shield works on the last one it got, seen from where the vehicle is
    now; beyond the range timeout it counts as stale. ``log_interventions``: False keeps
    the shields from logging each intervention's start (training counts them only).

    ``people`` (when the rooms have walkers): ``"tracked"`` (default) predicts the tracks
    of ``trackers`` (:class:`training.envs.fast_tracking.FastTrackers`: each slot's own
    tracker on its scans, as on the vehicle; made here when not given); ``"truth"`` the
    walkers' true positions and last-step velocities (what a perfect tracker would give:
    the shield's own share of a result); ``"off"`` none (people are then only what the
    scan shows now). Given ``trackers`` are the caller's to feed (``FastTrackers.update``,
    after each step) and reset; trackers made here are fed at each :meth:`filter` with the
    scans of the step before and reset by :meth:`forget` (training with the shield in the
    loop)."""

    def __init__(self, config: SafetyConfig, sim: BatchedNavSim, seed: int,
                 scan_drop_pct: float = 0.0, log_interventions: bool = True,
                 people: str = "tracked", trackers=None) -> None:
        if people not in PEOPLE_MODES:
            raise ValueError(f"people must be one of {PEOPLE_MODES}, got {people!r}")
        if not 0.0 <= scan_drop_pct <= 100.0:
            raise ValueError(f"scan_drop_pct must be in [0, 100], got {scan_drop_pct!r}")
        self.sim = sim
        self.config = replace(config, decision_period_s=sim.config.decision_period_s)
        self.shields = [SafetyShield(self.config, log_interventions=log_interventions)
                        for _ in range(sim.num_envs)]
        self.table = sim.actions.frd_table  # (A, 3) forward, right m/s, yaw rate rad/s
        # lidar noise and scan drops draw from their own generators: the episodes stay
        # those of shield off
        self.rng = np.random.default_rng(seed + 7919) if sim.lidar.is_random else None
        self.drop_rng = np.random.default_rng(seed + 104729)
        self.scan_drop_pct = float(scan_drop_pct)
        n = sim.num_envs
        self._scan_cm = np.full((n, 72), UINT16_UNKNOWN, dtype=np.uint16)
        self._scan_pose = np.zeros((n, 3))  # north, east, yaw where the kept scan was taken
        self._scan_t = np.full(n, -np.inf)
        self._increment_deg = to_obstacle_distance(np.full((1, sim.lidar.num_beams), np.inf),
                                                   sim.lidar).increment_deg
        self.people = people if sim.crowd is not None else "off"
        self.trackers = trackers
        self._own_trackers = self.people == "tracked" and trackers is None
        if self._own_trackers:
            from training.envs.fast_tracking import FastTrackers

            self.trackers = FastTrackers(sim, sigma_gain=self.config.sigma_gain)

    def forget(self, slots: np.ndarray) -> None:
        """New episodes in ``slots``: no scan kept from the last one (nor tracks, when the
        trackers are this shield's)."""
        self._scan_t[slots] = -np.inf
        if self._own_trackers:
            self.trackers.reset(slots)

    def _movers(self, pos: np.ndarray, yaw: np.ndarray, t: np.ndarray, active: np.ndarray
                ) -> Movers | None:
        """Every slot's movers in its body frame (see ``people``)."""
        sim = self.sim
        if self.people == "off":
            return None
        if self.people == "tracked":
            if self._own_trackers:
                self.trackers.update(active)
            return self.trackers.movers(pos, yaw, t, active)
        crowd = sim.crowd
        vel = crowd.step_ne_m / (sim.config.decision_period_s
                                 / max(1, len(sim.tracking_scans)))
        there = crowd.present
        return Movers.from_ne(np.where(there[..., None], crowd.pos_ne_m, 0.0), vel,
                              np.where(there, crowd.radius_m, 0.0), np.zeros(there.shape),
                              pos, yaw)

    def _response(self, yaw: np.ndarray) -> ResponseState:
        sim = self.sim
        n = sim.num_envs
        v, thr, integ = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
        rate = np.zeros(n)
        for _, idx, phys in sim.groups:
            st = phys.state
            v[idx], thr[idx], integ[idx] = (st.vel_ned_m_s[:, :2], st.thrust_acc_ne_m_s2,
                                            st.vel_int_ne_m_s2)
            rate[idx] = st.yaw_rate_rad_s
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]

        def body(a: np.ndarray) -> np.ndarray:  # NE -> body [forward, right]
            return np.concatenate([c * a[:, :1] + s * a[:, 1:], -s * a[:, :1] + c * a[:, 1:]],
                                  axis=1)

        # the setpoint each slot flies now (body frame; it stays for the shield's delay)
        return ResponseState(body(v), body(thr), body(integ), np.zeros((n, 2)), rate,
                             sim._setpoints[:, :2].copy())

    def filter(self, actions: np.ndarray, active: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions, setpoints (N, 3) [forward, right, yaw rate] with NaN rows where the
        action is flown as it is, bool (N,) slots whose setpoint the shield changed)."""
        sim = self.sim
        cfg = self.config
        pos, yaw = sim.true_pose()
        acts = np.asarray(actions).reshape(-1)
        n = sim.num_envs
        t = sim.steps.astype(np.float64) * sim.config.decision_period_s
        max_cm, inc = float(sim.lidar.max_distance_cm), self._increment_deg
        # a noise-free lidar at the pose of the simulator's last scan reads that scan: it is
        # reused instead of cast again (rooms without an active slot are not cast at all)
        last = sim.last_scan
        same = np.zeros(n, dtype=bool)
        if self.rng is None and last is not None:
            sp, sy = sim.last_scan_true_pose
            same = (sp == pos).all(axis=1) & (sy == yaw)
        for sc, idx, _ in sim.groups:
            fresh = self.drop_rng.random(idx.size) >= self.scan_drop_pct / 100.0
            fresh |= ~np.isfinite(self._scan_t[idx])  # an episode starts with a scan
            if same[idx].all():
                cm = last[0][idx]
            elif self.rng is None and not active[idx].any():
                continue  # nothing flies here; its kept scan is not used
            else:
                crowd = sim.crowd
                movers = None if crowd is None else (crowd.pos_ne_m[idx], crowd.radius_m[idx])
                cm = to_obstacle_distance(cast(sc.geometry, pos[idx], yaw[idx], sim.lidar,
                                               self.rng, movers=movers), sim.lidar).distances_cm
            rows = idx[fresh]
            self._scan_cm[rows] = cm[fresh]
            self._scan_pose[rows] = np.column_stack([pos[rows], yaw[rows]])
            self._scan_t[rows] = t[rows]
        age = t - self._scan_t
        stale = age > cfg.range_timeout_s
        # the kept scan, seen from where the vehicle is now
        d_ne = pos - self._scan_pose[:, :2]
        c0, s0 = np.cos(self._scan_pose[:, 2]), np.sin(self._scan_pose[:, 2])
        fwd_m, right_m = c0 * d_ne[:, 0] + s0 * d_ne[:, 1], -s0 * d_ne[:, 0] + c0 * d_ne[:, 1]
        turned = np.mod(yaw - self._scan_pose[:, 2] + np.pi, 2 * np.pi) - np.pi
        arcs = ScanArcs.from_scans(self._scan_cm, inc, 0.0, max_cm, cfg.braking, stale=stale)
        arcs = arcs.moved(fwd_m, right_m, turned)
        asked = self.table[acts]
        response = self._response(yaw)
        verdicts = admissible_speeds(np.hypot(asked[:, 0], asked[:, 1]), asked[:, 2], arcs,
                                     response, cfg.braking,
                                     direction_rad=np.arctan2(asked[:, 1], asked[:, 0]),
                                     margin_m=np.zeros(n),
                                     movers=self._movers(pos, yaw, t, active))
        setpoints = np.full((n, 3), np.nan)
        hit = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(active):
            scan = RangeScan(self._scan_cm[i], inc, 0.0, max_cm, float(self._scan_t[i]))
            d = self.shields[i].filter(float(asked[i, 0]), float(asked[i, 2]), SafetyInput(
                t_s=float(t[i]), telemetry_age_s=0.0, estimator_healthy=True,
                pos_ne_m=(float(pos[i, 0]), float(pos[i, 1])), yaw_rad=float(yaw[i]),
                scan=scan, response=response.take(np.array([i])),
                braking=(float(verdicts.forward_m_s[i]), verdicts.limited_by[i],
                         float(verdicts.clearance_m[i]), float(verdicts.right_m_s[i]),
                         float(verdicts.slide_rad[i]))), right_m_s=float(asked[i, 1]))
            if d.interventions:
                hit[i] = True
                setpoints[i] = (d.forward_m_s, d.right_m_s, d.yaw_rate_rad_s)
        return acts, setpoints, hit

    @property
    def counts(self) -> dict[str, int]:
        total: Counter = Counter()
        for s in self.shields:
            total.update(s.counts)
        return dict(total)
