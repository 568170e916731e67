"""The door benchmark: goal, collision and time figures through one door of each width;
prints JSON.

``door:W`` (:mod:`simvehicle.world.door`) is a wall across a 15 x 12 m room with one door W m
wide; start and goal lie 4-6 m either side at random offsets, the initial heading is random.
Each width is flown with ``uavnav eval``'s defaults (fast simulation, planner on, shield on
with the shipped ``SafetyConfig``), the bundle's deterministic actions, seeds the training
never drew (training's door rooms are flown with the trainer's own generator; this bench
seeds the evaluation with 7000 + 100 x width):

    python bench/doors.py [--bundle holonomic] [--episodes 1000] [--widths 0.8 0.9 1.0]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autonomy.navigation import NavigatorConfig  # noqa: E402
from autonomy.policy import Policy  # noqa: E402
from autonomy.safety import SafetyConfig  # noqa: E402
from training.bundled import BUNDLED, bundled_path  # noqa: E402
from training.envs.config import NavEnvConfig  # noqa: E402
from training.evaluate import evaluate  # noqa: E402


def run(bundle: str, widths: list[float], episodes: int) -> dict:
    policy = Policy.load(bundled_path(bundle) if bundle in BUNDLED else bundle)
    spec = policy.spec
    out: dict = {"bundle": bundle, "episodes_per_width": episodes, "shield": "on (defaults)",
                 "planner": "on (defaults)", "widths": {}}
    for w in widths:
        cfg = NavEnvConfig(scenario=f"door:{w:g}", reward_model=int(spec.raw.get("reward_model", 2)),
                           lidar_beams=spec.observation.num_beams,
                           lidar_range_m=spec.observation.max_range_m,
                           decision_period_s=spec.decision_period_s,
                           max_episode_steps=int(spec.raw.get("max_episode_steps", 300)))
        t0 = time.perf_counter()
        res = evaluate(policy, cfg, episodes=episodes, seed=7000 + int(round(100 * w)),
                       shield=SafetyConfig(decision_period_s=spec.decision_period_s),
                       planner=NavigatorConfig(), spl=True)
        out["widths"][f"{w:g}"] = {
            "goal_rate": res.goal_rate, "collision_rate": res.collision_rate,
            "timeout_rate": res.timeout_rate, "unreachable_rate": res.unreachable_rate,
            "spl": res.spl, "time_efficiency": res.time_efficiency,
            "mean_time_to_goal_s": res.mean_time_to_goal_s,
            "turning_in_place": res.details["motion"]["turning_in_place"],
            "interventions": res.interventions, "wall_s": round(time.perf_counter() - t0, 1)}
    return out


def main() -> int:
    # the interventions are counted in the JSON, not logged one by one
    logging.getLogger("uavnav.safety").setLevel(logging.ERROR)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="holonomic", help="bundled name or bundle directory")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--widths", type=float, nargs="+", default=[0.8, 0.9, 1.0])
    args = ap.parse_args()
    print(json.dumps(run(args.bundle, args.widths, args.episodes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
