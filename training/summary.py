"""Run summary: final evaluation on paper-room and unseen procedural rooms, plots, JSON."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from autonomy.policy import Policy
from autonomy.safety import SafetyConfig
from training.envs.config import NavEnvConfig
from training.evaluate import evaluate
from training.report import plot_goal_rate, plot_trajectories

# Procedural rooms used for the generalisation check; training never uses these seeds.
UNSEEN_PROCEDURAL = "procedural:1000-1019"


def write_run_summary(trainer, result: dict, eval_episodes: int = 1000) -> dict:
    out = Path(trainer.out)
    bundle = Path(result["bundle"])
    plot_goal_rate(trainer.metrics_csv, out / "goal_rate.png",
                   title=f"{trainer.preset.name} preset, reward model {trainer.config.reward_model}")
    final: dict = {"iterations": result["iterations"], "wall_s": round(result["wall_s"], 1)}
    if eval_episodes > 0:
        policy = Policy.load(bundle)
        # a policy trained with the shield in the loop is evaluated with it (it leans on it)
        shield = SafetyConfig(decision_period_s=trainer.preset.decision_period_s) \
            if policy.spec.shield_in_training else None
        # its interventions are counted in the results, not logged one by one
        logging.getLogger("uavnav.safety").setLevel(logging.ERROR)
        for name, scen in (("paper_room", "paper-room"), ("unseen_procedural", UNSEEN_PROCEDURAL)):
            cfg = NavEnvConfig(scenario=scen, reward_model=trainer.config.reward_model,
                               decision_period_s=trainer.preset.decision_period_s,
                               max_episode_steps=trainer.preset.max_episode_steps)
            res = evaluate(policy, cfg, episodes=eval_episodes, seed=12345,
                           keep_trajectories=12, progress=trainer.config.progress,
                           shield=shield)
            final[name] = res.to_json()
            if name == "paper_room":
                from training.envs.scenarios import resolve_scenarios

                plot_trajectories(resolve_scenarios(scen)[0], res.trajectories, res.goals_ne_m,
                                  out / "trajectories.png",
                                  title=f"paper-room evaluation: goal rate {res.goal_rate:.1%}")
    summary = {"config": {"preset": trainer.preset.name, "reward_model": trainer.config.reward_model,
                          "seed": trainer.config.seed},
               "final": final, "bundle": str(bundle)}
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    # The bundle carries its evaluation too.
    spec_path = bundle / "spec.json"
    spec = json.loads(spec_path.read_text())
    spec["training"]["evaluation"] = final
    spec_path.write_text(json.dumps(spec, indent=2, sort_keys=True) + "\n")
    summary["path"] = str(path)
    return summary
