"""Fast batched evaluation of a policy bundle: goal / collision / timeout rates, mean time to
goal and path efficiency (path length / straight-line start-goal distance) over exactly N
episodes, deterministic (argmax) actions, seeded."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from autonomy.policy import Policy
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim


@dataclass
class EvalResult:
    episodes: int
    goal_rate: float
    collision_rate: float
    timeout_rate: float
    mean_time_to_goal_s: float | None
    path_efficiency: float | None
    scenario: str = ""
    trajectories: list[np.ndarray] = field(default_factory=list, repr=False)
    goals_ne_m: list[np.ndarray] = field(default_factory=list, repr=False)
    outcomes: list[str] = field(default_factory=list, repr=False)

    def to_json(self) -> dict:
        return {
            "episodes": self.episodes, "goal_rate": self.goal_rate,
            "collision_rate": self.collision_rate, "timeout_rate": self.timeout_rate,
            "mean_time_to_goal_s": self.mean_time_to_goal_s,
            "path_efficiency": self.path_efficiency, "scenario": self.scenario,
        }


def evaluate(policy: Policy, config: NavEnvConfig, episodes: int = 1000, seed: int = 0,
             num_envs: int = 100, keep_trajectories: int = 0, progress: bool = False) -> EvalResult:
    """Run exactly ``episodes`` episodes of ``config`` with ``policy``."""
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    n = min(num_envs, episodes)
    sim = BatchedNavSim(config, n)
    sim.seed(seed)
    quota = np.array([len(range(i, episodes, n)) for i in range(n)])
    sim.reset_slots(np.arange(n))
    obs = sim.observe()
    active = quota > 0
    outcomes: list[str] = []
    times, effs = [], []
    trajs: list[list[np.ndarray]] = [[sim.true_pose()[0][i].copy()] for i in range(n)]
    kept: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval {config.scenario}", unit="ep")
    while active.any():
        actions = np.asarray(policy.act(obs))
        out = sim.step(actions)
        pos, _ = sim.true_pose()
        done = (out.terminated | out.truncated) & active
        for i in np.flatnonzero(active):
            trajs[i].append(pos[i].copy())
        for i in np.flatnonzero(done):
            reason = "goal" if out.goal[i] else "collision" if out.collision[i] else "timeout"
            outcomes.append(reason)
            if reason == "goal":
                times.append(out.episode_length[i] * config.decision_period_s)
                straight = float(np.hypot(*(sim.start_ne_m[i] - sim.goal_ne_m[i])))
                effs.append(sim.path_length_m[i] / max(straight, 1e-9))
            if len(kept) < keep_trajectories:
                kept.append(np.array(trajs[i]))
                goals.append(sim.goal_ne_m[i].copy())
            quota[i] -= 1
            if bar is not None:
                bar.update(1)
        ended = np.flatnonzero(done)
        if ended.size:
            sim.reset_slots(ended)
            active = quota > 0
            new = sim.observe()
            out.obs[ended] = new[ended]
            p0, _ = sim.true_pose()
            for i in ended:
                trajs[i] = [p0[i].copy()]
        obs = out.obs
    if bar is not None:
        bar.close()
    k = len(outcomes)
    return EvalResult(
        episodes=k,
        goal_rate=outcomes.count("goal") / k,
        collision_rate=outcomes.count("collision") / k,
        timeout_rate=outcomes.count("timeout") / k,
        mean_time_to_goal_s=float(np.mean(times)) if times else None,
        path_efficiency=float(np.mean(effs)) if effs else None,
        scenario=config.scenario, trajectories=kept, goals_ne_m=goals, outcomes=outcomes,
    )
