"""Training throughput of the `paper` and `fast` presets: a few PPO iterations each.

    python bench/train.py --json [--iterations 3]

Prints one JSON object: per preset, environment steps per second during rollout collection
alone (`env_steps_per_s`, policy inference included, as SB3 collects), the median
wall-clock time of one whole iteration (`iteration_s`: collection + PPO update) and the
median training throughput (`train_steps_per_s` = batch steps / iteration_s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def bench_preset(name: str, iterations: int) -> dict:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from training.curriculum import Curriculum, Stage
    from training.envs.sb3_vec import IndoorNavVecEnv
    from training.trainer import TrainConfig, Trainer

    warnings.filterwarnings("ignore", message=".*mini-batch size.*")
    with tempfile.TemporaryDirectory() as tmp:
        cur = Curriculum((Stage("bench", "paper-room", iterations=iterations + 1),))
        trainer = Trainer(TrainConfig(preset=name, out_dir=tmp, curriculum=cur, progress=False,
                                      tensorboard=False))
        trainer._seed_everything()
        p = trainer.preset.ppo
        env = IndoorNavVecEnv(trainer._env_config("paper-room"), p.num_envs, seed=0)
        model = trainer._make_model(env)

        class Timer(BaseCallback):
            def _on_rollout_start(self) -> None:
                self.t0 = time.perf_counter()

            def _on_rollout_end(self) -> None:
                self.collect_s = time.perf_counter() - self.t0

            def _on_step(self) -> bool:
                return True

        timer = Timer()
        model.learn(p.batch_steps, reset_num_timesteps=False, callback=timer)  # warm-up
        it_s, env_sps = [], []
        for _ in range(iterations):
            t0 = time.perf_counter()
            model.learn(p.batch_steps, reset_num_timesteps=False, callback=timer)
            it_s.append(time.perf_counter() - t0)
            env_sps.append(p.batch_steps / timer.collect_s)
        return {
            "preset": name, "batch_steps": p.batch_steps, "iterations": iterations,
            "env_steps_per_s": round(statistics.median(env_sps), 1),
            "iteration_s": round(statistics.median(it_s), 3),
            "train_steps_per_s": round(p.batch_steps / statistics.median(it_s), 1),
            "torch_threads": torch.get_num_threads(),
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--presets", default="fast,paper")
    args = ap.parse_args()
    results = [bench_preset(n, args.iterations) for n in args.presets.split(",")]
    out = {"results": results,
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version()}}
    for r in results:
        out[r["preset"]] = {k: r[k] for k in ("env_steps_per_s", "iteration_s",
                                              "train_steps_per_s")}
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
