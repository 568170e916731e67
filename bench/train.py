"""Training throughput of the `paper` and `fast` presets: a few PPO iterations each.

    python bench/train.py --json [--iterations 3] [--backend sb3|rllib] [--num-env-runners K]

Prints one JSON object: per preset, environment steps per second during rollout collection
alone (`env_steps_per_s`, policy inference included, as SB3 collects), the median
wall-clock time of one whole iteration (`iteration_s`: collection + PPO update) and the
median training throughput (`train_steps_per_s` = batch steps / iteration_s).

`--backend rllib` (needs the rllib extra) times RLlib's PPO on a local Ray instance with K
env runners (0 = sampling in the driver): `env_steps_per_s` is the steps sampled over
RLlib's env-runner sampling time, `iteration_s` the wall time of one `algo.train()`.

`--mode mavlink` times training in the loop instead (`uavnav train --mode mavlink`: K
`uavnav sim --sim-control` instances in lockstep, trimmed streams, started on free ports):

    python bench/train.py --json --mode mavlink [--instances 2] [--speed-factor 20]
        [--iterations 4] [--steps-per-iteration 500] [--no-init]

It starts from the bundled policy (episodes as long as in fine-tuning; `--no-init`: an
untrained policy, mostly short crashes) and prints the median over iterations of the env
steps per second during collection, the late-step rate and the lost steps and restarts of
the whole run.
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


def bench_mavlink(preset: str, instances: int, speed_factor: float, iterations: int,
                  steps_per_iteration: int, init: bool) -> dict:
    import csv

    from training.bundled import default_bundle_path
    from training.curriculum import Curriculum, Stage
    from training.trainer import TrainConfig
    from training.trainer_mavlink import MavlinkTrainer, MavlinkTrainSettings

    warnings.filterwarnings("ignore", message=".*mini-batch size.*")
    n_steps = max(2, steps_per_iteration // instances)
    with tempfile.TemporaryDirectory() as tmp:
        cur = Curriculum((Stage("bench", "paper-room", iterations=iterations),))
        cfg = TrainConfig(preset=preset, out_dir=tmp, curriculum=cur, progress=False,
                          tensorboard=False, max_iterations=iterations)
        settings = MavlinkTrainSettings(
            instances=instances, speed_factor=speed_factor, n_steps=n_steps,
            init_bundle=str(default_bundle_path()) if init else None)
        t0 = time.perf_counter()
        MavlinkTrainer(cfg, settings).run()
        wall = time.perf_counter() - t0
        with open(Path(tmp) / "metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    steps = len(rows) * instances * n_steps
    late = sum(int(r["late_steps"]) for r in rows)
    return {
        "mode": "mavlink", "preset": preset, "instances": instances,
        "speed_factor": speed_factor, "init": "bundled policy" if init else "untrained",
        "iterations": len(rows), "steps_per_iteration": instances * n_steps,
        "env_steps_per_s": round(statistics.median(float(r["env_steps_per_s"]) for r in rows), 1),
        "env_steps_per_s_each": [round(float(r["env_steps_per_s"]), 1) for r in rows],
        "iteration_s": round(statistics.median(float(r["iteration_s"]) for r in rows), 2),
        "late_steps": late, "late_step_rate": round(late / steps, 4),
        "lost_steps": sum(int(r["lost_steps"]) for r in rows),
        "restarts": sum(int(r["restarts"]) for r in rows),
        "episodes": sum(int(r["episodes"]) for r in rows),
        "goal_rate": round(sum(float(r["goal_rate"]) * int(r["episodes"]) for r in rows)
                           / max(1, sum(int(r["episodes"]) for r in rows)), 3),
        "wall_s": round(wall, 1), "load_average_1min_after": round(os.getloadavg()[0], 2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--presets", default="fast,paper")
    ap.add_argument("--backend", choices=["sb3", "rllib"], default="sb3")
    ap.add_argument("--num-env-runners", type=int, default=0, help="rllib only")
    ap.add_argument("--mode", choices=["fast", "mavlink"], default="fast")
    ap.add_argument("--instances", type=int, default=2, help="mavlink only")
    ap.add_argument("--speed-factor", type=float, default=20.0, help="mavlink only")
    ap.add_argument("--steps-per-iteration", type=int, default=500, help="mavlink only")
    ap.add_argument("--no-init", action="store_true", help="mavlink: untrained policy")
    args = ap.parse_args()
    if args.mode == "mavlink":
        res = bench_mavlink(args.presets.split(",")[0], args.instances, args.speed_factor,
                            args.iterations, args.steps_per_iteration, not args.no_init)
        res["machine"] = {"cpus": os.cpu_count(), "python": platform.python_version()}
        print(json.dumps(res) if args.json else json.dumps(res, indent=2))
        return 0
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
