"""The batched navigation simulation behind every training environment.

N vehicle slots fly the paper's task at once on :mod:`simvehicle` physics and lidar: no
Python loop over vehicles (only over rooms, when a pool of rooms is used). Per decision
step: action table -> body-frame setpoints -> physics for one decision period -> lidar
scan -> OBSTACLE_DISTANCE view -> the runtime's own observation function
(:func:`autonomy.observation.build_observation`) -> reward terms.

Episodes: start and goal are two distinct candidate points of the slot's room, the initial
yaw is uniform in [-pi, pi); goal (within the goal radius) and collision terminate, the
step limit truncates. Randomness only from the generator given to :meth:`reset_slots`.

``config.subgoals == "route"``: the observation points at the true map's route subgoal
(:mod:`training.envs.routes`) instead of the goal, the progress reward measures the
route's cost to go and the heading reward the heading to the subgoal flown to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autonomy.actions import ActionSpace
from autonomy.observation import ObservationSpec, build_observation, heading_to_goal_rad
from simvehicle.lidar import LidarConfig, ObstacleDistance, cast, to_obstacle_distance
from simvehicle.physics import BatchedMulticopter
from simvehicle.world.people import (
    Crowd,
    contacts_with_people,
    random_walkers,
    room_to_back_off,
    scenario_walkers,
    walker_count,
    walker_roadmap,
)
from training.envs.config import NavEnvConfig
from training.envs.routes import RouteConfig, RouteMaps
from training.envs.scenarios import resolve_scenarios
from training.rewards import TERMS, RewardConfig, compute_rewards, velocity_heading


@dataclass
class StepOutput:
    """Everything one batched step produces, (N,) arrays unless stated."""

    obs: np.ndarray  # (N, obs_size) float32, after the step (before any reset)
    reward: np.ndarray
    terminated: np.ndarray  # goal or collision
    truncated: np.ndarray  # step limit reached without terminating
    goal: np.ndarray
    collision: np.ndarray
    terms: dict[str, np.ndarray]
    episode_return: np.ndarray  # return so far including this step
    episode_length: np.ndarray  # steps so far including this step
    distance_m: np.ndarray
    heading_rad: np.ndarray
    # a walker walked into a vehicle that could not get away (also in ``collision``);
    # the rest of ``collision`` is the vehicle's fault (see simvehicle.world.people)
    collision_by_person: np.ndarray | None = None
    person_contact: np.ndarray | None = None  # the collision was with a walker (either way)


class BatchedNavSim:
    """N slots of the navigation task. Not a gym API itself: see the env adapters."""

    def __init__(self, config: NavEnvConfig, num_envs: int, *,
                 actions: ActionSpace | None = None) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.config = config
        self.num_envs = int(num_envs)
        self.actions = config.actions if actions is None else actions
        self.reward_cfg = RewardConfig(model=config.reward_model)
        self.lidar = LidarConfig(num_beams=config.lidar_beams, max_range_m=config.lidar_range_m,
                                 noise_std_m=config.lidar_noise_std_m,
                                 dropout_prob=config.lidar_dropout_prob,
                                 rays_per_beam=config.lidar_rays_per_beam)
        self.obs_spec = ObservationSpec(num_beams=config.lidar_beams,
                                        max_range_m=config.lidar_range_m,
                                        version=config.observation_version)
        self.rng = np.random.default_rng()
        self._window = 0
        self._build_groups(resolve_scenarios(config.scenario))
        n = self.num_envs
        self.goal_ne_m = np.zeros((n, 2))
        self.start_ne_m = np.zeros((n, 2))
        self.prev_distance_m = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.step_budget = np.full(n, config.max_episode_steps, dtype=np.int64)  # this episode's
        self.returns = np.zeros(n)
        self.path_length_m = np.zeros(n)
        self._setpoints = np.zeros((n, 4))
        self.live_slots: np.ndarray | None = None  # see observe and step
        self.last_scan: tuple[np.ndarray, ObstacleDistance] | None = None  # set by observe
        self.last_scan_true_pose: tuple[np.ndarray, np.ndarray] | None = None
        self.last_vel_ne_m_s = np.zeros((n, 2))  # measured at the last observe (N, E) m/s
        self.subgoal_ne_m = np.zeros((n, 2))  # what the observation points at
        self._route_idx = np.zeros(n, dtype=np.int64)  # each slot's field in its RouteMap
        self.lookahead_m = np.full(n, config.subgoal_lookahead_m)  # each slot's, this episode
        self.routes: RouteMaps | None = None
        self._set_routes()

    def _set_routes(self) -> None:
        if self.config.subgoals == "route":
            if self.routes is None or \
                    self.routes.config.lookahead_m != self.config.subgoal_lookahead_m:
                self.routes = RouteMaps(RouteConfig(lookahead_m=self.config.subgoal_lookahead_m))
        else:
            self.routes = None

    # ------------------------------------------------------------------ rooms
    def _build_groups(self, pool: tuple) -> None:
        """Fly the current window of the room pool: one physics batch per distinct room.

        A pool larger than ``config.max_rooms`` is flown a window at a time; window ``w``
        takes pool entries ``w + k * stride`` (k < max_rooms, stride = len // max_rooms), so
        a pool like ``paper-room*64,procedural:0-63`` keeps paper-room in every window
        beside four generated rooms. Slots go round-robin over the window's entries.
        """
        self.pool = pool
        m = min(len(pool), self.config.max_rooms, self.num_envs)
        stride = max(1, len(pool) // m)
        window = [pool[(self._window + k * stride) % len(pool)] for k in range(m)]
        distinct: list = []
        for sc in window:
            if not any(sc is d for d in distinct):
                distinct.append(sc)
        entry_group = [next(g for g, d in enumerate(distinct) if d is sc) for sc in window]
        self.slot_room = np.array([entry_group[i % m] for i in range(self.num_envs)])
        self.scenarios = tuple(distinct)
        self.groups = []
        for k, sc in enumerate(distinct):
            idx = np.flatnonzero(self.slot_room == k)
            phys = BatchedMulticopter(idx.size, sc.geometry, vehicle_radius_m=sc.vehicle_radius_m,
                                      disturbance=self.config.disturbance, rng=self.rng)
            self.groups.append((sc, idx, phys))
        self.goal_radius_m = np.array([
            self.config.goal_radius_m or distinct[r].goal_radius_m for r in self.slot_room])
        self._build_crowd()

    def people_density(self, scenario) -> float:
        """Random walkers per 400 m^2 in ``scenario``: the config's, else the scenario's."""
        return self.config.people_per_400m2 or scenario.people_per_400m2

    def _build_crowd(self) -> None:
        """The walkers of every slot (None when no room of the window has people)."""
        most = 0
        for sc in self.scenarios:
            density = self.people_density(sc)
            count = len(sc.people)
            if density > 0:
                count += walker_count(density, walker_roadmap(sc.geometry).free_area_m2)
            most = max(most, count)
        self.crowd = Crowd(self.num_envs, most) if most else None
        n = self.num_envs
        self.person_distance_m = np.full(n, np.inf)  # closest surface gap this episode (m)
        self.tracking_scans: list[tuple] = []  # the last step's scans between decisions

    @property
    def rotates_rooms(self) -> bool:
        """True when the pool holds more rooms than one window flies."""
        return len(self.pool) > min(self.config.max_rooms, self.num_envs)

    def rotate_rooms(self) -> None:
        """Move to the next window of the pool; call reset_slots on every slot after."""
        self._window += 1
        self._build_groups(self.pool)

    def set_scenario(self, spec: str, subgoals: str | None = None,
                     shield: bool | None = None) -> None:
        """Switch every slot to another room (a curriculum stage change) and, when given,
        to another subgoal mode (``NavEnvConfig.subgoals``) and shield setting (the env
        adapter flies it); call reset after."""
        from dataclasses import replace

        self.config = replace(self.config, scenario=spec,
                              subgoals=self.config.subgoals if subgoals is None else subgoals,
                              shield=self.config.shield if shield is None else bool(shield))
        self._set_routes()
        self._window = 0
        self._build_groups(resolve_scenarios(spec))

    def seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)
        for _, _, phys in self.groups:
            phys.rng = self.rng

    # ------------------------------------------------------------------ state views
    def true_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True (pos_ne_m (N, 2), yaw_rad (N,)) of every slot."""
        pos = np.empty((self.num_envs, 2))
        yaw = np.empty(self.num_envs)
        for _, idx, phys in self.groups:
            pos[idx] = phys.state.pos_ned_m[:, :2]
            yaw[idx] = phys.state.yaw_rad
        return pos, yaw

    def _measured_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measured (pos_ne_m (N, 2), yaw_rad (N,), vel_ne_m_s (N, 2)): the true state, or
        with the disturbance's sensor noise."""
        pos = np.empty((self.num_envs, 2))
        yaw = np.empty(self.num_envs)
        vel = np.empty((self.num_envs, 2))
        noisy = self.config.disturbance.has_sensor_noise
        for _, idx, phys in self.groups:
            m = phys.measured() if noisy else phys.state
            pos[idx] = m.pos_ned_m[:, :2]
            yaw[idx] = m.yaw_rad
            vel[idx] = m.vel_ned_m_s[:, :2]
        return pos, yaw, vel

    def observe(self) -> np.ndarray:
        """Observation of every slot, (N, obs_size) float32.

        ``live_slots`` (bool (N,) or None = all): with a noise-free lidar, only rooms with
        at least one of these slots are scanned again; the others keep their last scan
        (an evaluation's slots whose episodes are all done). ``last_scan_true_pose`` is the
        true pose each slot's scan was cast from."""
        true_pos, true_yaw = self.true_pose()
        prev = self.last_scan
        if prev is None:
            distances = np.empty((self.num_envs, 72), dtype=np.uint16)
            scan_pos, scan_yaw = np.array(true_pos), np.array(true_yaw)
        else:
            distances = prev[0].copy()
            scan_pos, scan_yaw = (a.copy() for a in self.last_scan_true_pose)
        only = self.live_slots if not self.lidar.is_random and prev is not None else None
        od = None if prev is None else prev[1]
        crowd = self.crowd
        for sc, idx, _ in self.groups:
            if only is not None and not only[idx].any():
                continue
            movers = None if crowd is None else (crowd.pos_ne_m[idx], crowd.radius_m[idx])
            ranges = cast(sc.geometry, true_pos[idx], true_yaw[idx], self.lidar,
                          self.rng if self.lidar.is_random else None, movers=movers)
            od = to_obstacle_distance(ranges, self.lidar)
            distances[idx] = od.distances_cm
            scan_pos[idx], scan_yaw[idx] = true_pos[idx], true_yaw[idx]
        pos, yaw, vel = self._measured_state()
        self.last_scan = (distances, od)
        self.last_scan_true_pose = (scan_pos, scan_yaw)
        self.last_pose = (pos, yaw)
        self.last_vel_ne_m_s = vel
        if self.routes is None:
            return self.observe_toward(self.goal_ne_m)
        for sc, idx, _ in self.groups:
            self.subgoal_ne_m[idx] = self.routes.get(sc).subgoals(
                self._route_idx[idx], true_pos[idx], self.goal_ne_m[idx], self.lookahead_m[idx])
        return self.observe_toward(self.subgoal_ne_m)

    def progress_distance_m(self, pos_ne_m: np.ndarray) -> np.ndarray:
        """What the progress reward measures from positions (N, 2): the straight-line
        distance to the goal, or (route subgoals) the route's cost to go (m-equivalent)."""
        if self.routes is None:
            return np.hypot(*(pos_ne_m - self.goal_ne_m).T)
        out = np.empty(self.num_envs)
        for sc, idx, _ in self.groups:
            out[idx] = self.routes.get(sc).cost_to_go(self._route_idx[idx], pos_ne_m[idx])
        return out

    def observe_toward(self, goals_ne_m: np.ndarray) -> np.ndarray:
        """The observation of the last :meth:`observe` (same scan, same measured pose) with
        other goals, e.g. a planner's subgoals (N, 2); no new scan is cast."""
        distances, od = self.last_scan
        pos, yaw = self.last_pose
        return build_observation(self.obs_spec, pos, yaw, goals_ne_m, distances,
                                 od.increment_deg, od.angle_offset_deg, od.min_distance_cm,
                                 od.max_distance_cm, vel_ne_m_s=self.last_vel_ne_m_s)

    # ------------------------------------------------------------------ episodes
    def reset_slots(self, slots: np.ndarray) -> None:
        """Start new episodes in ``slots`` (int indices): draw start, goal and yaw."""
        slots = np.asarray(slots, dtype=np.int64)
        if slots.size == 0:
            return
        for sc, idx, phys in self.groups:
            mine = slots[np.isin(slots, idx)]
            if mine.size == 0:
                continue
            pts = sc.points_ne_m
            p = pts.shape[0]
            a = self.rng.integers(0, p, size=mine.size)
            b = sc.draw_goals(a, self.rng)  # distinct from a (another side of a door)
            yaw = self.rng.uniform(-math.pi, math.pi, size=mine.size)
            local = np.searchsorted(idx, mine)
            pos = np.c_[pts[a], np.full(mine.size, -sc.altitude_m)]
            phys.reset(local, pos, yaw)
            self.start_ne_m[mine] = pts[a]
            self.goal_ne_m[mine] = pts[b]
            if self.routes is not None:
                self._route_idx[mine] = self.routes.get(sc).prepare(pts[b])
                lo = self.config.subgoal_lookahead_min_m
                hi = self.config.subgoal_lookahead_m
                self.lookahead_m[mine] = hi if lo is None else self.rng.uniform(lo, hi, mine.size)
        self.prev_distance_m[slots] = self.progress_distance_m(self.start_ne_m)[slots]
        self._reset_people(slots)
        self.steps[slots] = 0
        self.returns[slots] = 0.0
        self.path_length_m[slots] = 0.0
        self._set_budgets(slots)

    def _reset_people(self, slots: np.ndarray) -> None:
        """New walkers for each slot's episode: the room's hand-drawn ones and the random
        ones of its density (drawn from the env's generator, away from the start)."""
        self.person_distance_m[slots] = np.inf
        if self.crowd is None:
            return
        for slot in np.atleast_1d(slots):
            sc = self.scenarios[int(self.slot_room[slot])]
            walkers = scenario_walkers(sc.people)
            radii = [w.radius_m for w in sc.people]
            density = self.people_density(sc)
            if density > 0:
                extra = random_walkers(sc.geometry, density, self.rng, self.start_ne_m[slot])
                walkers += extra
                radii += [None] * len(extra)
            self.crowd.reset_slot(int(slot), walkers, radii)

    def _set_budgets(self, slots: np.ndarray) -> None:
        """Each slot's step budget for the episode (or leg) it starts
        (:meth:`NavEnvConfig.episode_steps`)."""
        if self.config.step_budget == "fixed":  # training's: no path search per reset
            self.step_budget[slots] = self.config.max_episode_steps
            return
        for slot in np.atleast_1d(slots):
            self.step_budget[slot] = self.config.episode_steps(
                self.scenarios[int(self.slot_room[slot])], self.start_ne_m[slot],
                self.goal_ne_m[slot])

    def place(self, slot: int, pos_ne_m, yaw_rad: float, goal_ne_m) -> None:
        """Put one slot at a chosen pose (at rest, at the room's altitude) with a chosen goal."""
        for sc, idx, phys in self.groups:
            if slot in idx:
                local = int(np.searchsorted(idx, slot))
                phys.reset(np.array([local]), np.array([[pos_ne_m[0], pos_ne_m[1], -sc.altitude_m]]),
                           np.array([yaw_rad]))
        self.start_ne_m[slot] = pos_ne_m
        self.set_goal(slot, goal_ne_m)
        self._reset_people(np.array([slot]))

    def set_goal(self, slot: int, goal_ne_m) -> None:
        """Give a slot a new goal from where it is now (a new leg of a goal list)."""
        pos, _ = self.true_pose()
        self.start_ne_m[slot] = pos[slot]
        self.goal_ne_m[slot] = goal_ne_m
        if self.routes is not None:
            sc = self.scenarios[int(self.slot_room[slot])]
            self._route_idx[slot] = self.routes.get(sc).prepare(np.asarray(goal_ne_m))[0]
        self.prev_distance_m[slot] = float(self.progress_distance_m(pos)[slot])
        self.steps[slot] = 0
        self.returns[slot] = 0.0
        self.path_length_m[slot] = 0.0
        self._set_budgets(np.array([slot]))

    def step(self, actions: np.ndarray, setpoints: np.ndarray | None = None) -> StepOutput:
        """Apply one action per slot for one decision period (rooms without a ``live_slots``
        slot are not stepped, see ``observe``).

        ``setpoints`` (N, 3) [forward m/s, right m/s, yaw rate rad/s], NaN rows = the action's,
        overrides what is flown (a safety shield that slows a vehicle between the table's
        speeds or backs it away); the reward sees the forward speed flown."""
        actions = np.asarray(actions).reshape(-1)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"expected {self.num_envs} actions, got {actions.shape[0]}")
        sp = self.actions.to_frd_setpoints(actions)  # (N, 3): forward, right m/s, yaw rad/s
        self._setpoints[:, 0] = sp[:, 0]
        self._setpoints[:, 1] = sp[:, 1]
        self._setpoints[:, 3] = sp[:, 2]
        if setpoints is not None:
            over = np.asarray(setpoints, dtype=np.float64)
            if over.shape != (self.num_envs, 3):
                raise ValueError(f"setpoints must be ({self.num_envs}, 3) [forward, right, yaw "
                                 f"rate], got {over.shape}")
            rows = ~np.isnan(over).any(axis=1)
            self._setpoints[rows, 0] = over[rows, 0]
            self._setpoints[rows, 1] = over[rows, 1]
            self._setpoints[rows, 3] = over[rows, 2]
            sp = self._setpoints[:, [0, 1, 3]]
        collided = np.zeros(self.num_envs, dtype=bool)
        before, _ = self.true_pose()
        d = self.config.disturbance
        # rooms without a live slot stand still (only without gusts and sensor noise, whose
        # draws would shift the other rooms' random numbers)
        only = self.live_slots if not (d.has_gusts or d.has_sensor_noise) else None
        by_person = contact = None
        if self.crowd is None:
            self._fly(self.config.decision_period_s, only, collided)
        else:
            by_person, contact = self._fly_among_people(only, collided)
        pos, yaw = self.true_pose()
        self.path_length_m += np.hypot(*(pos - before).T)
        distance = np.hypot(*(pos - self.goal_ne_m).T)
        if self.routes is None:
            progress = distance
            heading = heading_to_goal_rad(pos, yaw, self.goal_ne_m)
        else:  # along the route, towards the subgoal this step flew to
            progress = self.progress_distance_m(pos)
            heading = heading_to_goal_rad(pos, yaw, self.subgoal_ne_m)
        # no progress counted from or to a cell off the route map (inf cost to go)
        known = np.isfinite(progress) & np.isfinite(self.prev_distance_m)
        now = np.where(np.isfinite(progress), progress, 0.0)
        before_m = np.where(known, self.prev_distance_m, now)
        goal = (distance <= self.goal_radius_m) & ~collided
        speed, along = velocity_heading(heading, sp[:, 0], sp[:, 1])
        reward, terms = compute_rewards(
            self.reward_cfg, prev_distance_m=before_m, distance_m=now,
            heading_rad=along, speed_m_s=speed, reached_goal=goal, collided=collided)
        self.prev_distance_m = progress
        self.steps += 1
        self.returns += reward
        terminated = goal | collided
        truncated = (self.steps >= self.step_budget) & ~terminated
        return StepOutput(
            obs=self.observe(), reward=reward.astype(np.float32), terminated=terminated,
            truncated=truncated, goal=goal, collision=collided, terms=terms,
            episode_return=self.returns.copy(), episode_length=self.steps.copy(),
            distance_m=distance, heading_rad=heading, collision_by_person=by_person,
            person_contact=contact)

    def _fly(self, dt_s: float, only: np.ndarray | None, collided: np.ndarray) -> None:
        """Physics for ``dt_s`` under the slots' setpoints; collisions OR into ``collided``."""
        for _, idx, phys in self.groups:
            if only is not None and not only[idx].any():
                continue
            res = phys.step(self._setpoints[idx], dt_s)
            collided[idx] |= res.collided

    def _fly_among_people(self, only: np.ndarray | None, collided: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """The decision period in ``people_scan_period_s`` chunks: walkers and vehicles
        move, contacts are checked, and a scan is cast at the end of each chunk (the scans
        a vehicle's tracker gets at the lidar's rate: ``tracking_scans``, (t_s (N,),
        distances_cm (N, 72), pos_ne_m (N, 2), yaw_rad (N,)) each). Returns
        (by_person, person_contact)."""
        crowd = self.crowd
        period = self.config.decision_period_s
        chunks = max(1, int(round(period / self.config.people_scan_period_s)))
        dt = period / chunks
        radius = np.array([self.scenarios[int(r)].vehicle_radius_m for r in self.slot_room])
        by_person = np.zeros(self.num_envs, dtype=bool)
        contact = np.zeros(self.num_envs, dtype=bool)
        self.tracking_scans = []
        t0 = self.steps * period
        for k in range(chunks):
            before, _ = self.true_pose()
            people_before = crowd.pos_ne_m.copy()
            crowd.step(dt)
            walls = np.zeros(self.num_envs, dtype=bool)
            self._fly(dt, only, walls)
            pos, yaw = self.true_pose()
            hit, mine, gap = contacts_with_people(before, pos, people_before, crowd.pos_ne_m,
                                                  crowd.radius_m, radius, dt, self._escape_clear)
            hit &= ~(walls | collided)  # a wall was hit first (the physics stopped it there)
            by_person |= mine & hit
            contact |= hit
            collided |= walls | hit
            np.minimum(self.person_distance_m, gap, out=self.person_distance_m)
            self.tracking_scans.append((t0 + (k + 1) * dt, self._scan_cm(pos, yaw), pos, yaw))
        return by_person, contact

    def _scan_cm(self, pos: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """OBSTACLE_DISTANCE distances (N, 72) of every slot at these true poses, walkers
        included (noise-free: the tracking scans between decisions)."""
        out = np.empty((self.num_envs, 72), dtype=np.uint16)
        clean = self.lidar if not self.lidar.is_random else \
            LidarConfig(num_beams=self.lidar.num_beams, max_range_m=self.lidar.max_range_m,
                        rays_per_beam=self.lidar.rays_per_beam)
        for sc, idx, _ in self.groups:
            ranges = cast(sc.geometry, pos[idx], yaw[idx], clean,
                          movers=(self.crowd.pos_ne_m[idx], self.crowd.radius_m[idx]))
            out[idx] = to_obstacle_distance(ranges, clean).distances_cm
        return out

    def _escape_clear(self, slots: np.ndarray, pos_ne_m: np.ndarray,
                      away_ne: np.ndarray) -> np.ndarray:
        """Whether each slot's vehicle at ``pos_ne_m`` (K, 2) had 1 m of free space along
        the unit directions ``away_ne`` (K, 2) (away from the walker that reached it)."""
        ok = np.ones(len(slots), dtype=bool)
        for k, slot in enumerate(slots):
            sc = self.scenarios[int(self.slot_room[slot])]
            ok[k] = room_to_back_off(sc.geometry, pos_ne_m[k:k + 1], away_ne[k:k + 1],
                                     sc.vehicle_radius_m)[0]
        return ok


def slot_info(out: StepOutput, i: int, path_length_m: float, straight_m: float) -> dict:
    """The per-slot ``info`` dict: reasons, reward terms, and episode stats when done."""
    info = {
        "goal": bool(out.goal[i]),
        "collision": bool(out.collision[i]),
        "timeout": bool(out.truncated[i]),
        "distance_m": float(out.distance_m[i]),
        "heading_rad": float(out.heading_rad[i]),
        "reward_terms": {k: float(out.terms[k][i]) for k in TERMS},
    }
    if out.terminated[i] or out.truncated[i]:
        info["reason"] = "goal" if out.goal[i] else "collision" if out.collision[i] else "timeout"
        info["is_success"] = bool(out.goal[i])
        info["episode"] = {"r": float(out.episode_return[i]), "l": int(out.episode_length[i]),
                           "path_length_m": path_length_m, "straight_line_m": straight_m}
    return info
