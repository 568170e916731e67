"""Evaluation of a policy bundle: goal / collision / timeout / unreachable rates, mean time
to goal, ``path_length_ratio`` (path flown / straight-line start-goal distance, goal episodes,
>= 1) and SPL (:mod:`training.spl`: success weighted by the shortest collision-free path on
the true map) over exactly N episodes, deterministic (argmax) actions, seeded.

With ``planner`` (fast) or ``MavlinkEnvConfig.planner`` (in the loop) the policy flies to
the subgoals of :mod:`autonomy.navigation` (online map + global planner), as ``uavnav fly``
does; an episode without a route for ``unreachable_timeout_s`` ends as ``unreachable``.

* ``evaluate`` — fast: the batched training simulation (``training.envs.core``);
* ``evaluate_mavlink`` — in the loop: the in-the-loop env (``training.envs.mavlink_env``),
  i.e. link, estimator and observation of the runtime against ``uavnav sim`` over UDP.

Both return the same :class:`EvalResult`, so the two can be compared. Both take an optional
``shield`` (``autonomy.safety.SafetyConfig``): every setpoint then goes through
``autonomy.safety.SafetyShield`` as in flight, and the result counts the interventions by
name (``interventions``) and the episodes with at least one (``episodes_with_intervention``).
In the fast evaluation the shield reads each vehicle's OBSTACLE_DISTANCE view (the same
72-sector message the runtime receives, at the true pose) and the exact controller state of
the physics; what it lets through (a cut, a slide, a backoff: a body-frame velocity and yaw
rate) is what the vehicle flies. The result also carries ``time_efficiency`` and the share
of decisions turning in place, overall and per layout.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.navigation import BatchedNavigator, NavigatorConfig
from autonomy.policy import Policy
from autonomy.safety import SafetyConfig
from simvehicle.world.building import layout_kind
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.fast_shield import FastShield
from training.envs.scenarios import parse_spec
from training.spl import shortest_path_length_m

log = logging.getLogger("uavnav.eval")


@dataclass
class EvalResult:
    episodes: int
    goal_rate: float
    collision_rate: float
    timeout_rate: float
    mean_time_to_goal_s: float | None
    path_length_ratio: float | None  # path flown / straight line, goal episodes (>= 1)
    scenario: str = ""
    trajectories: list[np.ndarray] = field(default_factory=list, repr=False)
    goals_ne_m: list[np.ndarray] = field(default_factory=list, repr=False)
    outcomes: list[str] = field(default_factory=list, repr=False)
    mode: str = "fast"
    shield: bool = False
    interventions: dict[str, int] = field(default_factory=dict)
    episodes_with_intervention: int = 0
    details: dict[str, Any] = field(default_factory=dict)
    planner: bool = False
    spl: float | None = None  # success weighted by path length, in [0, 1]
    # success weighted by time: (shortest path / the bundle's top speed) / time to goal
    time_efficiency: float | None = None
    unreachable_rate: float = 0.0
    by_layout: dict[str, dict[str, Any]] = field(default_factory=dict)
    collision_by_person_rate: float = 0.0  # a walker reached a vehicle that could not get away
    # the walkers of the kept trajectories' episodes, (T, P, 2) [north, east] m, NaN = absent
    people_trajectories: list[np.ndarray] = field(default_factory=list, repr=False)

    def to_json(self) -> dict:
        """The metrics; ``details`` holds mode-specific extras (late steps, lost vehicles)."""
        return {
            "episodes": self.episodes, "goal_rate": self.goal_rate,
            "collision_rate": self.collision_rate, "timeout_rate": self.timeout_rate,
            "collision_by_person_rate": self.collision_by_person_rate,
            "mean_time_to_goal_s": self.mean_time_to_goal_s,
            "unreachable_rate": self.unreachable_rate,
            "path_length_ratio": self.path_length_ratio, "spl": self.spl,
            "time_efficiency": self.time_efficiency,
            "turning_in_place": self.details.get("motion", {}).get("turning_in_place"),
            "scenario": self.scenario, "mode": self.mode, "shield": self.shield,
            "planner": self.planner,
            "interventions": dict(sorted(self.interventions.items())),
            "episodes_with_intervention": self.episodes_with_intervention,
            "by_layout": self.by_layout,
            "details": self.details,
        }


def _summarise(outcomes: list[str], times: list[float], effs: list[float], **kw: Any) -> EvalResult:
    k = len(outcomes)
    return EvalResult(
        episodes=k,
        goal_rate=outcomes.count("goal") / k,
        collision_rate=outcomes.count("collision") / k,
        timeout_rate=outcomes.count("timeout") / k,
        mean_time_to_goal_s=float(np.mean(times)) if times else None,
        unreachable_rate=outcomes.count("unreachable") / k,
        collision_by_person_rate=outcomes.count("collision_by_person") / k,
        path_length_ratio=float(np.mean(effs)) if effs else None, outcomes=outcomes, **kw)


class _FastPlanner:
    """The navigation layer (``autonomy.navigation``) for every slot of a ``BatchedNavSim``:
    each decision it maps the slot's last scan from its measured pose, plans, and turns the
    observation towards the subgoal. A slot without a route holds (setpoint 0) and ends as
    ``unreachable`` after ``unreachable_timeout_s`` without one."""

    def __init__(self, config: NavigatorConfig, sim: BatchedNavSim,
                 unreachable_timeout_s: float = 10.0, fence: bool = False,
                 trackers=None) -> None:
        self.sim = sim
        self.trackers = trackers  # FastTrackers: the map leaves their moving tracks out
        self.fence = fence  # the planner knows each room's outer walls (its geofence)
        self.nav = BatchedNavigator(config, sim.num_envs)
        self.timeout_s = float(unreachable_timeout_s)
        self.hold = np.zeros(sim.num_envs, dtype=bool)
        self.subgoal_ne_m = np.zeros((sim.num_envs, 2))  # of the last observe (N, E) m
        self.cost_s: list[float] = []

    def reset(self, slots: np.ndarray) -> None:
        self.nav.reset(slots, self.sim.goal_ne_m)
        self.hold[slots] = False
        if self.fence:
            for i in np.asarray(slots).reshape(-1):
                g = self.sim.scenarios[int(self.sim.slot_room[i])].geometry
                self.nav.navs[i].set_fence((0.0, g.size_n_m, 0.0, g.size_e_m))

    def observe(self, active: np.ndarray) -> np.ndarray:
        sim = self.sim
        distances, od = sim.last_scan
        pos, yaw = sim.last_pose
        t = sim.steps * sim.config.decision_period_s
        sub = np.array(sim.goal_ne_m, dtype=np.float64)
        self.hold[:] = False
        for i in np.flatnonzero(active):
            t0 = time.perf_counter()
            movers = None if self.trackers is None else \
                self.trackers.mover_elements(i, distances[i], pos[i], float(yaw[i]))
            d = self.nav.navs[i].update(float(t[i]), pos[i], float(yaw[i]), distances[i],
                                        od.increment_deg, od.angle_offset_deg,
                                        od.max_distance_cm, od.min_distance_cm, movers=movers)
            self.cost_s.append(time.perf_counter() - t0)
            if d.subgoal_ne_m is None:
                self.hold[i] = True
            else:
                sub[i] = d.subgoal_ne_m
        self.subgoal_ne_m = sub
        return sim.observe_toward(sub)

    def given_up(self) -> np.ndarray:
        """Slots unreachable for ``unreachable_timeout_s`` (their episodes end)."""
        t = self.sim.steps * self.sim.config.decision_period_s
        return np.array([nv.unreachable_since_s is not None
                         and t[i] - nv.unreachable_since_s >= self.timeout_s
                         for i, nv in enumerate(self.nav.navs)])

    def stats(self) -> dict[str, Any]:
        c = np.array(self.cost_s) * 1e3
        return {"plans": self.nav.plans, "stall_blocks": self.nav.stalls,
                "fence": "room" if self.fence else "none",
                "decision_ms_median": float(np.median(c)) if c.size else None,
                "decision_ms_p99": float(np.percentile(c, 99)) if c.size else None}


def evaluate(policy: Policy, config: NavEnvConfig, episodes: int = 1000, seed: int = 0,
             num_envs: int = 100, keep_trajectories: int = 0, progress: bool = False,
             shield: SafetyConfig | None = None, scan_drop_pct: float = 0.0,
             planner: NavigatorConfig | None = None, spl: bool = False,
             fence: bool = False, record_dir: str | Path | None = None,
             record_episodes: int = 3, person_tracks: str = "tracked") -> EvalResult:
    """Run exactly ``episodes`` episodes of ``config`` with ``policy`` in the fast simulation,
    with every setpoint filtered by a safety shield of ``shield`` when given, and the
    policy flying to the subgoals of the navigation layer when ``planner`` is given.
    ``spl``: also measure SPL against the shortest collision-free path on the true map
    (a grid search per new start/goal pair, ~0.05 s each; ``uavnav eval`` asks for it).
    ``record_dir``: write the first ``record_episodes`` episodes there as MCAP files
    (:mod:`training.eval_recording`). ``person_tracks``: what the shield knows of walkers
    (``training.envs.fast_shield.FastShield``'s ``people``)."""
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    # the bundle's action space and lidar
    config = replace(config, actions=policy.spec.actions,
                     lidar_rays_per_beam=policy.spec.lidar_rays_per_beam,
                     observation_version=policy.spec.observation.version)
    n = min(num_envs, episodes)
    # every room of the pool is flown (slots go round-robin over the rooms), not only the
    # first window a training run would fly
    pool = len(parse_spec(config.scenario))
    if pool > config.max_rooms:
        config = replace(config, max_rooms=min(pool, n))
    sim = BatchedNavSim(config, n)
    sim.seed(seed)
    trackers = None
    if sim.crowd is not None and person_tracks == "tracked":
        from training.envs.fast_tracking import FastTrackers

        trackers = FastTrackers(sim, sigma_gain=(shield or SafetyConfig()).sigma_gain)
    guard = FastShield(shield, sim, seed, scan_drop_pct, people=person_tracks,
                       trackers=trackers) if shield is not None else None
    plan = _FastPlanner(planner, sim, fence=fence, trackers=trackers) \
        if planner is not None else None
    spl_episodes: list[tuple] = []
    touched = np.zeros(n, dtype=bool)
    with_intervention = 0
    quota = np.array([len(range(i, episodes, n)) for i in range(n)])
    sim.reset_slots(np.arange(n))
    obs = sim.observe()
    active = quota > 0
    if plan is not None:
        plan.reset(np.arange(n))
        obs = plan.observe(active)
    outcomes: list[str] = []
    budgets: list[int] = []  # each episode's step budget
    kinds: list[str] = []
    times, effs = [], []
    trajs: list[list[np.ndarray]] = [[sim.true_pose()[0][i].copy()] for i in range(n)]
    walks: list[list[np.ndarray]] = [[] for _ in range(n)]  # walkers, for kept episodes
    kept_walks: list[np.ndarray] = []
    kept: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    motion = _MotionShares(n)
    people = _PeopleStats() if sim.crowd is not None else None
    recordings = None
    if record_dir is not None:
        from training.eval_recording import EvalRecordings

        recordings = EvalRecordings(record_dir, record_episodes, sim, config.decision_period_s)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval {config.scenario}", unit="ep")
    while active.any():
        actions = np.asarray(policy.act(obs))
        setpoints = None
        if guard is not None:
            actions, setpoints, hit = guard.filter(actions, active)
            touched |= hit
        if plan is not None and plan.hold.any():
            setpoints = np.full((n, 3), np.nan) if setpoints is None else setpoints
            setpoints[plan.hold] = 0.0  # no route: hold where it is
        asked = sim.actions.frd_table[np.asarray(actions).reshape(-1)]
        motion.count(asked, setpoints, active)
        if recordings is not None:
            recordings.decision(sim, plan, asked, setpoints, hit if guard is not None else None)
        out = sim.step(actions, setpoints)
        if trackers is not None:
            trackers.update(active)
        pos, _ = sim.true_pose()
        gave_up = plan.given_up() & ~out.terminated if plan is not None else np.zeros(n, bool)
        done = (out.terminated | out.truncated | gave_up) & active
        for i in np.flatnonzero(active):
            trajs[i].append(pos[i].copy())
        if sim.crowd is not None and len(kept) < keep_trajectories:
            here = np.where(sim.crowd.present[..., None], sim.crowd.pos_ne_m, np.nan)
            for i in np.flatnonzero(active):
                walks[i].append(here[i].copy())
        for i in np.flatnonzero(done):
            by_person = out.collision_by_person is not None and out.collision_by_person[i]
            reason = "goal" if out.goal[i] else "collision_by_person" if by_person else \
                "collision" if out.collision[i] else "unreachable" if gave_up[i] else "timeout"
            outcomes.append(reason)
            if people is not None:
                people.end(sim, i, out)
            budgets.append(int(sim.step_budget[i]))
            kinds.append(layout_kind(sim.scenarios[int(sim.slot_room[i])]))
            motion.end(i, kinds[-1])
            if recordings is not None:
                recordings.end(i, float(sim.steps[i] * config.decision_period_s), reason)
            if reason == "goal":
                times.append(out.episode_length[i] * config.decision_period_s)
                straight = float(np.hypot(*(sim.start_ne_m[i] - sim.goal_ne_m[i])))
                effs.append(sim.path_length_m[i] / max(straight, 1e-9))
            if spl:  # the shortest paths are searched at the end, room by room
                spl_episodes.append((int(sim.slot_room[i]), tuple(sim.start_ne_m[i]),
                                     tuple(sim.goal_ne_m[i]), float(sim.path_length_m[i]),
                                     reason == "goal",
                                     float(out.episode_length[i] * config.decision_period_s)))
            if len(kept) < keep_trajectories:
                kept.append(np.array(trajs[i]))
                goals.append(sim.goal_ne_m[i].copy())
                if walks[i]:
                    kept_walks.append(np.array(walks[i]))
            walks[i] = []
            quota[i] -= 1
            with_intervention += int(touched[i])
            touched[i] = False
            if bar is not None:
                bar.update(1)
        ended = np.flatnonzero(done)
        if ended.size:
            sim.reset_slots(ended)
            if trackers is not None:
                trackers.reset(ended)
            if guard is not None:
                guard.forget(ended)
            if plan is not None:
                plan.reset(ended)
            active = quota > 0
            sim.live_slots = active  # rooms whose episodes are all done stand still
            new = sim.observe()
            out.obs[ended] = new[ended]
            p0, _ = sim.true_pose()
            for i in ended:
                trajs[i] = [p0[i].copy()]
        obs = out.obs if plan is None else plan.observe(active)
    if bar is not None:
        bar.close()
    if recordings is not None:
        recordings.close()
    # the shortest paths room by room (each room's free grid is built once), kept in
    # episode order
    spl_terms = [0.0] * len(spl_episodes)
    te_terms = [0.0] * len(spl_episodes)
    top = config.actions.max_speed_m_s
    for k in sorted(range(len(spl_episodes)), key=lambda k: spl_episodes[k][0]):
        room, a, b, flown, ok, dur = spl_episodes[k]
        spl_terms[k], te_terms[k] = _spl_term(sim.scenarios[room], a, b, flown, ok, dur, top)
    details: dict[str, Any] = {"motion": motion.summary(),
                               "step_budget": _budget_summary(config, budgets)}
    if plan is not None:
        details["planner"] = plan.stats()
    if people is not None:
        details["people"] = people.summary()
        details["people"]["tracks"] = person_tracks
        if trackers is not None and trackers.update_s:
            c = np.asarray(trackers.update_s) * 1e3
            details["people"]["tracker_update_ms_median"] = float(np.median(c))
            details["people"]["tracker_update_ms_p99"] = float(np.percentile(c, 99))
    return _summarise(outcomes, times, effs, scenario=config.scenario, trajectories=kept,
                      people_trajectories=kept_walks, goals_ne_m=goals, mode="fast", shield=guard is not None,
                      interventions=guard.counts if guard is not None else {},
                      episodes_with_intervention=with_intervention, details=details,
                      planner=plan is not None,
                      spl=float(np.mean(spl_terms)) if spl_terms else None,
                      time_efficiency=float(np.mean(te_terms)) if te_terms else None,
                      by_layout=_by_layout(kinds, outcomes, spl_terms if spl else None,
                                           te_terms if spl else None, details["motion"]))


class _PeopleStats:
    """Per episode with walkers: how many walked, how close the vehicle came to one (the
    least surface-to-surface gap, m) and whether a collision was with a walker."""

    def __init__(self) -> None:
        self.walkers: list[int] = []
        self.gap_m: list[float] = []
        self.at_fault = 0
        self.by_person = 0

    def end(self, sim: BatchedNavSim, slot: int, out) -> None:
        self.walkers.append(int(sim.crowd.present[slot].sum()))
        self.gap_m.append(float(sim.person_distance_m[slot]))
        if out.person_contact is not None and out.person_contact[slot]:
            if out.collision_by_person[slot]:
                self.by_person += 1
            else:
                self.at_fault += 1

    def summary(self) -> dict[str, Any]:
        g = np.asarray(self.gap_m)
        seen = g[np.isfinite(g)]
        k = max(1, len(self.gap_m))
        return {"walkers_median": float(np.median(self.walkers)) if self.walkers else 0.0,
                "collision_with_person_at_fault_rate": self.at_fault / k,
                "collision_by_person_rate": self.by_person / k,
                "min_gap_m_median": float(np.median(seen)) if seen.size else None,
                "min_gap_m_p5": float(np.percentile(seen, 5)) if seen.size else None,
                "episodes_within_0.5m": int((seen < 0.5).sum())}


def _budget_summary(config: NavEnvConfig, budgets: list[int]) -> dict[str, Any]:
    """How the episodes' step budgets were set (NavEnvConfig.step_budget) and their range."""
    b = np.asarray(budgets if budgets else [config.max_episode_steps])
    return {"mode": config.step_budget, "base_steps": config.max_episode_steps,
            "budget_speed_m_s": config.budget_speed_m_s if config.step_budget == "path" else None,
            "min_steps": int(b.min()), "median_steps": float(np.median(b)),
            "max_steps": int(b.max())}


class _MotionShares:
    """What the vehicles did with their decisions, from the setpoints flown (after the
    shield): ``moving`` (forward or sideways speed >= 0.05 m/s), ``turning_in_place``
    (slower, yaw rate non-zero) or ``standing`` (neither: a hold, a stop, the policy's
    zero action). Shares of all decisions of the finished episodes, in total and per
    layout kind. A forward-only vehicle whose fastest turn is 2/12 rad/s needs 9.4 s for
    90 degrees: where the shares go says where the time of an episode went."""

    KINDS = ("moving", "turning_in_place", "standing")

    def __init__(self, n: int) -> None:
        self.now = np.zeros((n, 3), dtype=np.int64)
        self.total: dict[str, np.ndarray] = {}

    def count(self, asked: np.ndarray, setpoints: np.ndarray | None,
              active: np.ndarray) -> None:
        """asked (N, 3) [forward m/s, right m/s, yaw rate rad/s] of the actions; setpoints
        (N, 3) [forward, right, yaw rate] with NaN rows where the action is flown as it is."""
        speed = np.hypot(asked[:, 0], asked[:, 1]).astype(np.float64)
        rate = np.abs(asked[:, 2]).astype(np.float64)
        if setpoints is not None:
            rows = ~np.isnan(setpoints).any(axis=1)
            speed[rows] = np.hypot(setpoints[rows, 0], setpoints[rows, 1])
            rate[rows] = np.abs(setpoints[rows, 2])
        moving = speed >= 0.05
        turning = ~moving & (rate > 1e-6)
        kind = np.where(moving, 0, np.where(turning, 1, 2))
        idx = np.flatnonzero(active)
        np.add.at(self.now, (idx, kind[idx]), 1)

    def end(self, slot: int, layout: str) -> None:
        self.total[layout] = self.total.get(layout, np.zeros(3, np.int64)) + self.now[slot]
        self.now[slot] = 0

    def summary(self) -> dict[str, Any]:
        def shares(c: np.ndarray) -> dict[str, float]:
            t = max(int(c.sum()), 1)
            return {k: float(v) / t for k, v in zip(self.KINDS, c, strict=True)}

        all_ = sum(self.total.values(), np.zeros(3, np.int64))
        out: dict[str, Any] = shares(all_)
        if len(self.total) > 1:
            out["by_layout"] = {k: shares(v) for k, v in sorted(self.total.items())}
        return out


def _by_layout(kinds: list[str], outcomes: list[str], spl_terms: list[float] | None,
               te_terms: list[float] | None = None, motion: dict[str, Any] | None = None
               ) -> dict[str, dict[str, Any]]:
    """Per layout kind (``simvehicle.world.building.layout_kind``) of a pool with more than
    one kind: episodes, goal / collision / timeout / unreachable rates, SPL, time efficiency
    and (fast evaluation) the share of decisions turning in place."""
    if len(set(kinds)) < 2:
        return {}
    out: dict[str, dict[str, Any]] = {}
    for kind in sorted(set(kinds)):
        idx = [k for k, x in enumerate(kinds) if x == kind]
        got = [outcomes[k] for k in idx]
        row: dict[str, Any] = {"episodes": len(idx)}
        for name in ("goal", "collision", "collision_by_person", "timeout", "unreachable"):
            row[f"{name}_rate"] = got.count(name) / len(idx)
        row["spl"] = float(np.mean([spl_terms[k] for k in idx])) if spl_terms else None
        row["time_efficiency"] = float(np.mean([te_terms[k] for k in idx])) \
            if te_terms else None
        shares = (motion or {}).get("by_layout", {}).get(kind)
        row["turning_in_place"] = None if shares is None else shares["turning_in_place"]
        out[kind] = row
    return out


def _spl_term(scenario, start_ne_m, goal_ne_m, flown_m: float, success: bool,
              time_s: float, top_speed_m_s: float) -> tuple[float, float]:
    """One episode's (SPL term, time-efficiency term). SPL (Anderson et al. 2018):
    S * l / max(p, l), with l the shortest collision-free path on the true map and p the
    path flown. Time efficiency: S * min(1, (l / v) / t), with v the bundle's top speed
    (the fastest its action table flies) and t the time to goal."""
    if not success:
        return 0.0, 0.0
    shortest = shortest_path_length_m(scenario, start_ne_m, goal_ne_m)
    if shortest is None:
        return 0.0, 0.0
    ideal_s = shortest / max(top_speed_m_s, 1e-9)
    return float(shortest / max(flown_m, shortest)), float(min(1.0, ideal_s / max(time_s, 1e-9)))


def evaluate_mavlink(policy: Policy, config: NavEnvConfig, episodes: int = 20, seed: int = 0,
                     link: Any = None, keep_trajectories: int = 0,
                     progress: bool = False, spl: bool = False,
                     max_restarts: int = 5) -> EvalResult:
    """Run exactly ``episodes`` episodes in the loop over MAVLink (``MavlinkNavEnv``).

    ``link`` is a ``training.envs.mavlink_env.MavlinkEnvConfig`` (None: start a simulator at
    speed factor 10, no shield); its ``shield`` switches the safety shield on. Episode k flies
    room ``k % len(pool)`` of ``config.scenario``; starts, goals and yaws come from ``seed``.
    Time to goal counts decision periods, as in the fast evaluation; positions are the
    runtime's estimates.

    A link that fails mid-episode (a command unanswered after its resends, a stopped vehicle
    clock, a simulator that exited) is not the policy's outcome: the env is closed, a new
    one is made (a simulator it started is started again; a ``link.url`` is reconnected),
    logged on ``uavnav.eval`` (WARNING), and the episode is flown again with the same start,
    goal and yaw (the draws are replayed from ``seed``). ``details["restarts"]`` counts
    them; more than ``max_restarts`` raise the last failure.
    """
    import gymnasium as gym

    from training.envs.mavlink_env import LINK_FAILURES, MavlinkEnvConfig, MavlinkNavEnv

    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    # the bundle's action space and lidar
    config = replace(config, actions=policy.spec.actions,
                     lidar_rays_per_beam=policy.spec.lidar_rays_per_beam,
                     observation_version=policy.spec.observation.version)
    link = link if link is not None else MavlinkEnvConfig()
    outcomes: list[str] = []
    times: list[float] = []
    effs: list[float] = []
    kept: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    with_intervention = 0
    steps = 0
    lost_texts: list[list[str]] = []
    collisions: list[dict] = []
    spl_terms: list[float] = []
    te_terms: list[float] = []
    kinds: list[str] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval mavlink {config.scenario}", unit="ep")
    restarts = 0
    carried = {"late_steps": 0, "offboard_recoveries": 0}
    carried_counts: Counter = Counter()
    env = MavlinkNavEnv(config, link)
    replay = False
    try:
        k = 0
        while k < episodes:
            try:
                if replay:  # a new env: its draws replayed up to episode k
                    gym.Env.reset(env, seed=seed)
                    for j in range(k):
                        env._draw_episode({"room": j % len(env.rooms)})
                    replay = False
                obs, info = env.reset(seed=seed if k == 0 else None,
                                      options={"room": k % len(env.rooms)})
                traj = [info["pos_ne_m"]]
                goal_ne = info["goal_ne_m"]
                start_ne = info["start_ne_m"]
                room = env.rooms[k % len(env.rooms)].scenario
                while True:
                    obs, _, terminated, truncated, info = env.step(int(policy.act(obs)))
                    traj.append(info["pos_ne_m"])
                    if terminated or truncated:
                        break
            except LINK_FAILURES as exc:
                if restarts >= max_restarts:
                    raise
                restarts += 1
                log.warning("episode %d: the link failed (%s); restarting the simulator link "
                            "(restart %d of at most %d) and flying the episode again",
                            k, exc, restarts, max_restarts)
                carried["late_steps"] += env.late_steps
                carried["offboard_recoveries"] += env.offboard_recoveries
                if env.shield is not None:
                    carried_counts.update(env.shield.counts)
                env.close()
                env = MavlinkNavEnv(config, link)
                replay = True
                continue
            ep = info["episode"]
            steps += int(ep["l"])
            outcomes.append(info["reason"])
            kinds.append(layout_kind(room))
            if info["reason"] == "goal":
                times.append(ep["l"] * config.decision_period_s)
                effs.append(ep["path_length_m"] / max(ep["straight_line_m"], 1e-9))
            if spl:
                spl_k, te_k = _spl_term(room, start_ne, goal_ne, float(ep["path_length_m"]),
                                        info["reason"] == "goal",
                                        ep["l"] * config.decision_period_s,
                                        config.actions.max_speed_m_s)
                spl_terms.append(spl_k)
                te_terms.append(te_k)
            with_intervention += int(ep["steps_with_intervention"] > 0)
            if info["reason"] == "lost":
                lost_texts.append(info.get("vehicle_texts", []))
            if info["reason"] == "collision":
                collisions.append({"episode": k, "vehicle_texts": info.get("vehicle_texts", []),
                                   "last_steps": info.get("last_steps", [])})
            if len(kept) < keep_trajectories:
                kept.append(np.array(traj))
                goals.append(np.asarray(goal_ne).copy())
            if bar is not None:
                bar.update(1)
            k += 1
        if env.shield is not None:
            carried_counts.update(env.shield.counts)
        counts = dict(carried_counts) if env.shield is not None else {}
        details = {"speed_factor": None if link.url else link.speed_factor,
                   "lost_rate": outcomes.count("lost") / len(outcomes),
                   "steps": steps, "late_steps": carried["late_steps"] + env.late_steps,
                   "offboard_recoveries": carried["offboard_recoveries"]
                   + env.offboard_recoveries,
                   "restarts": restarts,
                   "pause_between_steps": link.pause_between_steps,
                   # per lost episode, the vehicle's last STATUSTEXTs (why it disarmed)
                   "lost_vehicle_texts": lost_texts,
                   # per collision: the vehicle's texts and the last steps before it
                   "collisions": collisions}
    finally:
        env.close()
        if bar is not None:
            bar.close()
    return _summarise(outcomes, times, effs, scenario=config.scenario, trajectories=kept,
                      goals_ne_m=goals, mode="mavlink", shield=link.shield is not None,
                      interventions=counts, episodes_with_intervention=with_intervention,
                      details=details, planner=link.planner is not None,
                      spl=float(np.mean(spl_terms)) if spl_terms else None,
                      time_efficiency=float(np.mean(te_terms)) if te_terms else None,
                      by_layout=_by_layout(kinds, outcomes, spl_terms if spl else None,
                                           te_terms if spl else None))
