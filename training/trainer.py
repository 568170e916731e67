"""The PPO trainer: curriculum iterations, metrics (CSV + TensorBoard), progress, checkpoints,
resume, and the policy-bundle export.

One iteration = one PPO update on ``num_envs * n_steps`` freshly collected steps (the study's
train batch). Metrics of an iteration count the episodes that finished while its batch was
collected.
"""

from __future__ import annotations

import csv
import json
import platform
import random
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from autonomy.policy import save_bundle
from training.curriculum import Curriculum, CurriculumState
from training.envs.config import NavEnvConfig
from training.envs.sb3_vec import IndoorNavVecEnv
from training.ppo_kl import KLPenaltyPPO
from training.presets import Preset, get_preset

METRIC_FIELDS = [
    "iteration", "stage", "stage_iteration", "scenario", "episodes", "goal_rate",
    "collision_rate", "timeout_rate", "mean_return", "mean_episode_length", "goal_rate_ma5",
    "steps", "iteration_s", "steps_per_s", "wall_s", "kl", "kl_coeff", "entropy",
    "value_loss", "shield_interventions_per_step",
]


def write_metrics(path: Path, rows: list[dict], fields: list[str] = METRIC_FIELDS) -> None:
    """(Re)write a metrics CSV with the header ``fields`` (:data:`METRIC_FIELDS`, both
    backends; the in-the-loop mode adds its own columns after them)."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def stage_summary(rows: list[dict]) -> dict[str, dict]:
    """Per curriculum stage: iterations, room, final and maximum goal-rate moving average
    (what a bundle's spec records of its training; both backends)."""
    by_stage: dict[str, dict] = {}
    for r in rows:
        s = by_stage.setdefault(r["stage"], {"iterations": 0, "max_goal_rate_ma5": 0.0,
                                             "scenario": r["scenario"]})
        s["iterations"] += 1
        s["final_goal_rate_ma5"] = float(r["goal_rate_ma5"])
        s["max_goal_rate_ma5"] = max(s["max_goal_rate_ma5"], float(r["goal_rate_ma5"]))
    return by_stage


def append_metrics(path: Path, row: dict, fields: list[str] = METRIC_FIELDS) -> None:
    with path.open("a", newline="") as f:
        csv.DictWriter(f, fieldnames=fields).writerow(row)


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "fast"
    reward_model: int = 2
    seed: int = 0
    out_dir: str = "runs/fast"
    checkpoint_every: int = 10
    max_iterations: int | None = None  # stop early (tests, smoke runs)
    curriculum: Curriculum | None = None  # None = the preset's
    eval_episodes: int | None = None  # None = the preset's
    progress: bool = True
    tensorboard: bool = True


class _ScaleReward(VecEnvWrapper):
    """The learner sees ``reward * scale``; infos keep the raw episode statistics."""

    def __init__(self, venv, scale: float) -> None:
        super().__init__(venv)
        self.scale = scale

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, r, d, i = self.venv.step_wait()
        return obs, r * self.scale, d, i


class _EpisodeCollector(BaseCallback):
    """Collects finished-episode outcomes, and the wall time of collection, during a rollout."""

    def __init__(self) -> None:
        super().__init__()
        self.reset_counts()

    def reset_counts(self) -> None:
        self.reasons: list[str] = []
        self.returns: list[float] = []
        self.lengths: list[int] = []
        self.collect_s = 0.0

    def _on_rollout_start(self) -> None:
        self._t0 = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.collect_s += time.perf_counter() - self._t0

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "reason" in info:
                self.reasons.append(info["reason"])
                self.returns.append(info["episode"]["r"])
                self.lengths.append(info["episode"]["l"])
        return True


class Trainer:
    mode = "fast"  # the batched simulation; training.trainer_mavlink: "mavlink"
    metric_fields = METRIC_FIELDS

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        preset = get_preset(config.preset)
        if config.curriculum is not None:
            preset = replace(preset, curriculum=config.curriculum)
        self.preset: Preset = preset
        self.out = Path(config.out_dir)
        self.ckpt = self.out / "checkpoint"
        self.metrics_csv = self.out / "metrics.csv"
        self._interventions_seen = 0  # the shield's count at the last metrics row

    # ------------------------------------------------------------------ setup
    def _env_config(self, scenario: str) -> NavEnvConfig:
        lo, hi = self.preset.subgoal_lookahead_m
        return NavEnvConfig(scenario=scenario, reward_model=self.config.reward_model,
                            actions=self.preset.actions,
                            lidar_rays_per_beam=self.preset.lidar_rays_per_beam,
                            observation_version=self.preset.observation_version,
                            decision_period_s=self.preset.decision_period_s,
                            max_episode_steps=self.preset.max_episode_steps,
                            subgoal_lookahead_m=hi,
                            subgoal_lookahead_min_m=None if lo == hi else lo)

    def _make_model(self, env) -> PPO:
        p = self.preset.ppo
        kwargs: dict[str, Any] = dict(
            n_steps=p.n_steps, batch_size=p.minibatch_size, n_epochs=p.n_epochs,
            learning_rate=p.learning_rate, gamma=p.gamma, gae_lambda=p.gae_lambda,
            clip_range=p.clip_range, ent_coef=p.ent_coef, vf_coef=p.vf_coef,
            max_grad_norm=p.max_grad_norm, normalize_advantage=p.normalize_advantage,
            policy_kwargs=dict(net_arch=dict(pi=list(p.hidden_sizes), vf=list(p.hidden_sizes)),
                               activation_fn=torch.nn.Tanh if p.activation == "tanh"
                               else torch.nn.ReLU),
            seed=self.config.seed, device="cpu", verbose=0,
        )
        if p.kl_penalty or p.vf_clip is not None:
            return KLPenaltyPPO("MlpPolicy", env, kl_coeff=p.kl_coeff if p.kl_penalty else 0.0,
                                kl_target=p.kl_target, vf_clip=p.vf_clip, **kwargs)
        return KLPenaltyPPO("MlpPolicy", env, kl_coeff=0.0, vf_clip=None, **kwargs)

    def _make_env(self, scenario: str, seed: int, subgoals: str = "goal", shield: bool = False):
        """(the env PPO's env wraps, the env PPO learns on) for a stage's rooms."""
        p = self.preset.ppo
        base = IndoorNavVecEnv(replace(self._env_config(scenario), subgoals=subgoals,
                                       shield=shield), p.num_envs, seed=seed)
        return base, (_ScaleReward(base, p.reward_scale) if p.reward_scale != 1.0 else base)

    def _before_iteration(self, base_env, env, model, iteration: int) -> None:
        """Large room pools fly a window at a time: the next window each iteration."""
        if base_env.sim.rotates_rooms and iteration > 0:
            base_env.sim.rotate_rooms()
            model._last_obs = env.reset()
            model._last_episode_starts = np.ones(self.preset.ppo.num_envs, dtype=bool)

    def _row_extras(self, base_env, collector) -> dict:
        """Mode-specific metrics columns of an iteration: in a stage with the shield in the
        loop, the interventions it started per env step of this iteration."""
        counts = getattr(base_env, "interventions", {})
        if not counts:
            self._interventions_seen = 0
            return {}
        total = sum(counts.values())
        seen = self._interventions_seen
        self._interventions_seen = total
        new = total - seen if total >= seen else total  # a new env counts from 0 again
        return {"shield_interventions_per_step": new / self.preset.ppo.batch_steps}

    def _progress_text(self, row: dict) -> str:
        return (f"{row['stage']} goal {row['goal_rate']:.0%} ma5 {row['goal_rate_ma5']:.0%} "
                f"{row['steps_per_s']:.0f} st/s")

    def _seed_everything(self) -> None:
        s = self.config.seed
        random.seed(s)
        np.random.seed(s)  # noqa: NPY002 - SB3 and torch helpers read the global state
        torch.manual_seed(s)
        torch.set_num_threads(self.preset.ppo.torch_threads)

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        cfg = self.config
        self._seed_everything()
        self.out.mkdir(parents=True, exist_ok=True)
        cur_state = CurriculumState(self.preset.curriculum)
        iteration, wall_before = 0, 0.0
        rows: list[dict] = []
        resumed = (self.ckpt / "state.json").exists()
        if resumed:
            state = json.loads((self.ckpt / "state.json").read_text())
            if state.get("backend", "sb3") != "sb3":
                raise ValueError(
                    f"{self.out} holds a {state['backend']} run; resume it with "
                    f"`--backend {state['backend']}` or pick another --out")
            if state.get("mode", "fast") != self.mode:
                raise ValueError(
                    f"{self.out} holds a --mode {state.get('mode', 'fast')} run; resume it with "
                    f"`--mode {state.get('mode', 'fast')}` or pick another --out")
            cur_state = CurriculumState.from_json(self.preset.curriculum, state["curriculum"])
            iteration, wall_before = state["iteration"], state["wall_s"]
            rows = [r for r in _read_rows(self.metrics_csv) if int(r["iteration"]) <= iteration]
        stage = cur_state.stage
        base_env, env = self._make_env(stage.scenario, cfg.seed + iteration,
                                       **_subgoal_kwargs(stage))
        try:
            return self._run(base_env, env, cur_state, iteration, wall_before, rows, resumed,
                             state if resumed else {})
        finally:
            base_env.close()

    def _run(self, base_env, env, cur_state, iteration, wall_before, rows, resumed,
             state) -> dict:
        cfg = self.config
        if resumed:
            model = KLPenaltyPPO.load(self.ckpt / "model.zip", env=env, device="cpu")
            model.kl_coeff = state["kl_coeff"]
            print(f"resumed {self.out} at iteration {iteration} "
                  f"(stage {cur_state.stage.name})", file=sys.stderr)
        else:
            model = self._make_model(env)
        if cfg.tensorboard:
            from stable_baselines3.common.logger import configure

            model.set_logger(configure(str(self.out / "tb"), ["tensorboard"]))
        self._write_rows(rows)
        collector = _EpisodeCollector()
        limit = cur_state.curriculum.fixed_iterations
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.max_iterations or limit, initial=iteration, unit="it",
                       desc=f"{self.preset.name}/m{cfg.reward_model}", dynamic_ncols=True)
        start = time.perf_counter()
        try:
            iteration = self._iterations(base_env, env, model, cur_state, iteration, wall_before,
                                         rows, collector, bar, start)
        except KeyboardInterrupt:
            # the model as it stands, at the last finished iteration: `--resume` goes on there
            self._write_checkpoint(model, self._done_curriculum, self._done_iterations,
                                   wall_before + time.perf_counter() - start)
            print(f"\ninterrupted: checkpoint of iteration {self._done_iterations} in "
                  f"{self.ckpt}; run the same command again to resume", file=sys.stderr)
            raise
        finally:
            if bar is not None:
                bar.close()
        wall = wall_before + time.perf_counter() - start
        self._checkpoint(model, cur_state, iteration, wall)
        bundle = self.export_bundle(model, rows, wall)
        return {"iterations": iteration, "wall_s": wall, "bundle": str(bundle),
                "finished": cur_state.finished}

    def _iterations(self, base_env, env, model, cur_state, iteration, wall_before, rows,
                    collector, bar, start) -> int:
        cfg, p = self.config, self.preset.ppo
        self._done_iterations, self._done_curriculum = iteration, cur_state.to_json()
        while not cur_state.finished and (cfg.max_iterations is None or iteration < cfg.max_iterations):
            collector.reset_counts()
            t0 = time.perf_counter()
            self._before_iteration(base_env, env, model, iteration)
            model.learn(total_timesteps=p.batch_steps, reset_num_timesteps=False,
                        callback=collector, progress_bar=False)
            dt = time.perf_counter() - t0
            iteration += 1
            row = self._row(iteration, cur_state, collector, dt, p.batch_steps,
                            wall_before + time.perf_counter() - start, model)
            row.update(self._row_extras(base_env, collector))
            switched = cur_state.record(row["goal_rate"])
            rows.append(row)
            self._append_row(row)
            self._log_tb(model, row)
            if bar is not None:
                bar.set_postfix_str(self._progress_text(row))
                bar.update(1)
            if switched and not cur_state.finished:
                stage = cur_state.stage
                base_env.set_scenario(stage.scenario, **_subgoal_kwargs(stage))
                model._last_obs = env.reset()
                model._last_episode_starts = np.ones(p.num_envs, dtype=bool)
            if iteration % cfg.checkpoint_every == 0 or cur_state.finished:
                self._checkpoint(model, cur_state, iteration, wall_before + time.perf_counter() - start)
            self._done_iterations, self._done_curriculum = iteration, cur_state.to_json()
        return iteration

    # ------------------------------------------------------------------ metrics
    def _row(self, iteration, cur_state, col, dt, steps, wall, model) -> dict:
        k = len(col.reasons)
        goal = col.reasons.count("goal") / k if k else 0.0
        # Moving average over this stage's iterations so far (this one included).
        recent = list(cur_state._recent)[-(cur_state.curriculum.window - 1):] + [goal] \
            if cur_state.curriculum.window > 1 else [goal]
        stats = getattr(model, "last_train_stats", {})
        return {
            "iteration": iteration, "stage": cur_state.stage.name,
            "stage_iteration": cur_state.iteration_in_stage + 1,
            "scenario": cur_state.stage.scenario, "episodes": k, "goal_rate": goal,
            "collision_rate": col.reasons.count("collision") / k if k else 0.0,
            "timeout_rate": col.reasons.count("timeout") / k if k else 0.0,
            "mean_return": float(np.mean(col.returns)) if k else 0.0,
            "mean_episode_length": float(np.mean(col.lengths)) if k else 0.0,
            "goal_rate_ma5": float(np.mean(recent)), "steps": iteration * steps,
            "iteration_s": dt, "steps_per_s": steps / dt, "wall_s": wall,
            "kl": stats.get("kl", 0.0), "kl_coeff": stats.get("kl_coeff", 0.0),
            "entropy": stats.get("entropy", 0.0), "value_loss": stats.get("value_loss", 0.0),
        }

    def _write_rows(self, rows: list[dict]) -> None:
        write_metrics(self.metrics_csv, rows, self.metric_fields)

    def _append_row(self, row: dict) -> None:
        append_metrics(self.metrics_csv, row, self.metric_fields)

    def _log_tb(self, model, row: dict) -> None:
        if not self.config.tensorboard:
            return
        for key in ("goal_rate", "collision_rate", "timeout_rate", "mean_return",
                    "mean_episode_length", "goal_rate_ma5", "steps_per_s"):
            model.logger.record(f"uavnav/{key}", row[key])
        model.logger.dump(row["iteration"])

    def _checkpoint(self, model, cur_state, iteration: int, wall: float) -> None:
        self._write_checkpoint(model, cur_state.to_json(), iteration, wall)

    def _write_checkpoint(self, model, curriculum: dict, iteration: int, wall: float) -> None:
        self.ckpt.mkdir(parents=True, exist_ok=True)
        model.save(self.ckpt / "model.zip")
        state = {"backend": "sb3", "mode": self.mode, "iteration": iteration, "wall_s": wall,
                 "kl_coeff": getattr(model, "kl_coeff", 0.0), "curriculum": curriculum}
        tmp = self.ckpt / "state.json.tmp"
        tmp.write_text(json.dumps(state))
        tmp.replace(self.ckpt / "state.json")

    # ------------------------------------------------------------------ export
    def _env_spec(self, model) -> dict:
        """The bundle's observation and lidar entries, from the env trained on."""
        base = model.get_env()
        while hasattr(base, "venv"):
            base = base.venv
        sim = base.sim
        return {"observation": sim.obs_spec.to_json(),
                "lidar": {"num_beams": sim.lidar.num_beams, "max_range_m": sim.lidar.max_range_m,
                          "rays_per_beam": sim.lidar.rays_per_beam}}

    def _training_extras(self) -> dict:
        """More ``training`` entries of the bundle's spec (mode-specific)."""
        return {}

    def export_bundle(self, model, rows: list[dict], wall: float) -> Path:
        env_spec = self._env_spec(model)
        layers = _policy_layers(model)
        value_layers = _value_layers(model)
        by_stage = stage_summary(rows)
        spec = {
            "observation": env_spec["observation"],
            "actions": self.preset.actions.to_json(),
            "decision_period_s": self.preset.decision_period_s,
            "lidar": env_spec["lidar"],
            "network": {"activation": self.preset.ppo.activation},
            "reward_model": self.config.reward_model,
            "max_episode_steps": self.preset.max_episode_steps,
            "curriculum": self.preset.curriculum.to_json(),
            "training": {
                "preset": self.preset.name, "seed": self.config.seed,
                "command": _command_line(self.config),
                "iterations": len(rows), "steps": int(rows[-1]["steps"]) if rows else 0,
                "wall_s": wall, "stages": by_stage, "ppo": _jsonable(asdict(self.preset.ppo)),
                "subgoal_lookahead_m": list(self.preset.subgoal_lookahead_m),
                "python": platform.python_version(), "torch": torch.__version__,
                **self._training_extras(),
            },
        }
        return save_bundle(self.out / "bundle", spec, layers, value_layers)


def _subgoal_kwargs(stage) -> dict:
    """``subgoals=`` for a route stage's env and ``shield=True`` for a stage with the shield
    in the loop, nothing for the study's task (the in-the-loop envs take no such argument;
    their trainer refuses route and shield stages)."""
    out: dict = {"subgoals": stage.subgoals} if stage.subgoals != "goal" else {}
    if getattr(stage, "shield", False):
        out["shield"] = True
    return out


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, float) and not np.isfinite(v):
            out[k] = str(v)
        elif isinstance(v, tuple):
            out[k] = list(v)
        else:
            out[k] = v
    return out


def _linear_pairs(seq) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy())
            for m in seq if isinstance(m, torch.nn.Linear)]


def _policy_layers(model) -> list[tuple[np.ndarray, np.ndarray]]:
    pol = model.policy
    return _linear_pairs(pol.mlp_extractor.policy_net) + _linear_pairs([pol.action_net])


def _value_layers(model) -> list[tuple[np.ndarray, np.ndarray]]:
    pol = model.policy
    return _linear_pairs(pol.mlp_extractor.value_net) + _linear_pairs([pol.value_net])


def _read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _command_line(c: TrainConfig) -> str:
    parts = ["uavnav", "train", "--preset", c.preset, "--reward-model", str(c.reward_model),
             "--seed", str(c.seed), "--out", c.out_dir]
    if c.max_iterations is not None:
        parts += ["--max-iterations", str(c.max_iterations)]
    return " ".join(parts)
