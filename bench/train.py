"""Training throughput of the `paper` and `fast` presets: a few PPO iterations each.

    python bench/train.py --json [--iterations 3] [--backend sb3|rllib] [--num-env-runners K]

Prints one JSON object: per preset, environment steps per second during rollout collection
alone (`env_steps_per_s`, policy inference included, as SB3 collects), the median
wall-clock time of one whole iteration (`iteration_s`: collection + PPO update) and the
median training throughput (`train_steps_per_s` = batch steps / iteration_s).

`--backend rllib` (needs the rllib extra) times RLlib's PPO on a local Ray instance with K
env runners (0 = sampling in the driver): `env_steps_per_s` is the steps sampled over
RLlib's env-runner sampling time, `iteration_s` the wall time of one `algo.train()`.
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


def _sampled_steps(runner) -> int:
    return sum(len(e) for e in runner.sample())


def bench_rllib_preset(name: str, iterations: int, num_env_runners: int) -> dict:
    import torch

    from training.curriculum import Curriculum, Stage
    from training.rllib_backend import RayConfig, RLlibTrainer
    from training.trainer import TrainConfig

    with tempfile.TemporaryDirectory() as tmp:
        cur = Curriculum((Stage("bench", "paper-room", iterations=iterations + 1),))
        cfg = TrainConfig(preset=name, out_dir=tmp, curriculum=cur, progress=False,
                          tensorboard=False)
        with RLlibTrainer(cfg, RayConfig(num_env_runners=num_env_runners)) as trainer:
            trainer._start_ray()
            torch.set_num_threads(trainer.preset.ppo.torch_threads)
            trainer.algo = trainer._build("paper-room")
            group = trainer.algo.env_runner_group
            trainer.algo.train()  # warm-up
            trainer._poll("paper-room", False)
            it_s, env_sps, steps = [], [], []
            for _ in range(iterations):
                t0 = time.perf_counter()
                trainer.algo.train()
                it_s.append(time.perf_counter() - t0)
                # The env runners count the steps they sampled (and forget them here).
                steps.append(sum(g["steps"] for g in trainer._poll("paper-room", False)))
                # Collection alone: one rollout fragment on every env runner, in parallel.
                t0 = time.perf_counter()
                n = sum(group.foreach_env_runner(_sampled_steps,
                                                 local_env_runner=num_env_runners == 0))
                env_sps.append(n / (time.perf_counter() - t0))
                trainer._poll("paper-room", False)
        batch = statistics.median(steps)
        return {
            "preset": name, "backend": "rllib", "num_env_runners": num_env_runners,
            "batch_steps": int(batch), "iterations": iterations,
            "env_steps_per_s": round(statistics.median(env_sps), 1),
            "iteration_s": round(statistics.median(it_s), 3),
            "train_steps_per_s": round(batch / statistics.median(it_s), 1),
            "torch_threads": torch.get_num_threads(),
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--presets", default="fast,paper")
    ap.add_argument("--backend", choices=["sb3", "rllib"], default="sb3")
    ap.add_argument("--num-env-runners", type=int, default=0, help="rllib only")
    args = ap.parse_args()
    if args.backend == "rllib":
        results = [bench_rllib_preset(n, args.iterations, args.num_env_runners)
                   for n in args.presets.split(",")]
    else:
        results = [bench_preset(n, args.iterations) for n in args.presets.split(",")]
    out = {"backend": args.backend, "results": results,
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version()}}
    for r in results:
        out[r["preset"]] = {k: r[k] for k in ("env_steps_per_s", "iteration_s",
                                              "train_steps_per_s")}
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
