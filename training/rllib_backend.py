"""PPO on Ray RLlib: the same environments, reward models, curriculum, metrics and policy
bundle as the Stable-Baselines3 trainer (:mod:`training.trainer`), sampled by RLlib env
runners on one machine or on a Ray cluster.

Pieces, in the order a run uses them:

* :class:`RLlibNavVectorEnv` — the batched simulation (:class:`~training.envs.core.
  BatchedNavSim`) as a gymnasium ``VectorEnv`` with *next-step* autoreset, which is what
  RLlib's ``SingleAgentEnvRunner`` expects: the step after an episode ends returns the reset
  observation of that slot (reward 0, not done) and ignores its action. Each env runner owns
  one of these; it records the outcome of every finished episode for the driver to collect.
* :func:`make_rllib_env` — the env creator registered with RLlib (``env_config`` holds
  :class:`~training.envs.config.NavEnvConfig` fields plus ``reward_scale``).
* :func:`ppo_config` — a preset's :class:`~training.presets.PPOSettings` mapped onto RLlib's
  ``PPOConfig`` (``paper``: train batch 10,000, lr 5e-5, lambda 1.0, kl_coeff 0.2, ...).
* :class:`RLlibTrainer` — curriculum iterations (``algo.train()``), a stage switch pushed to
  every env runner, ``metrics.csv`` with :data:`training.trainer.METRIC_FIELDS`,
  checkpoints/resume and the bundle export (:func:`policy_layers_from_state`).

Ray is imported lazily: importing this module needs gymnasium and numpy only, so the env
creator can be imported on any node that has uavnav installed.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from training.curriculum import CurriculumState
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.spaces import make_spaces
from training.presets import PPOSettings, Preset, get_preset

MODULE_ID = "default_policy"  # RLlib's single-agent module id
RLLIB_ENV_ID = "uavnav-indoor-nav"  # the name make_rllib_env is registered under with Ray
_NAV_KEYS = {f.name for f in fields(NavEnvConfig)}


class RayUnavailableError(RuntimeError):
    """Ray could not be started or the cluster at the given address could not be joined."""


# ---------------------------------------------------------------------------- environment
class RLlibNavVectorEnv(VectorEnv):
    """N vehicles of the navigation task with next-step autoreset, for RLlib env runners.

    ``reward_scale`` multiplies the reward the learner sees; the recorded outcomes keep the
    raw episode return. Only finished episodes carry an ``info`` (``reason``,
    ``episode_return``, ``episode_length``), so per-step transfers stay small.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, config: NavEnvConfig, num_envs: int, reward_scale: float = 1.0) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.sim = BatchedNavSim(config, self.num_envs)
        self.reward_scale = float(reward_scale)
        self.single_observation_space, self.single_action_space = make_spaces(self.sim)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._pending = np.zeros(self.num_envs, dtype=bool)  # ended last step, reset on this one
        self._epoch = 0  # bumped by scenario switches / room rotations: fresh episode draws
        self._base_seed: int | None = None
        self._outcomes: list[tuple[str, float, int]] = []
        self._steps = 0

    @property
    def scenario(self) -> str:
        return self.sim.config.scenario

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode in every slot. RLlib passes the same seed at every restart of
        its env runner, so the generator is seeded from (seed, epoch)."""
        if seed is not None:
            self._base_seed = int(seed)
        if self._base_seed is not None:
            self._np_random, _ = gym.utils.seeding.np_random(self._base_seed + 7919 * self._epoch)
        self.sim.rng = self.np_random
        for _, _, phys in self.sim.groups:
            phys.rng = self.np_random
        self.sim.reset_slots(np.arange(self.num_envs))
        self._pending[:] = False
        return self.sim.observe(), {}

    def step(self, actions):
        sim = self.sim
        out = sim.step(np.asarray(actions).reshape(-1))
        obs = out.obs
        reward = out.reward * np.float32(self.reward_scale)
        terminated, truncated = out.terminated.copy(), out.truncated.copy()
        pending = np.flatnonzero(self._pending)
        if pending.size:  # these slots ended on the previous step: this step is their reset
            sim.reset_slots(pending)
            obs = obs.copy()
            obs[pending] = sim.observe()[pending]
            reward[pending] = 0.0
            terminated[pending] = False
            truncated[pending] = False
        self._steps += self.num_envs - pending.size
        ended = np.flatnonzero(terminated | truncated)
        infos: dict[str, Any] = {}
        for i in ended:
            reason = "goal" if out.goal[i] else "collision" if out.collision[i] else "timeout"
            ret, length = float(out.episode_return[i]), int(out.episode_length[i])
            self._outcomes.append((reason, ret, length))
            infos = self._add_info(infos, {"reason": reason, "episode_return": ret,
                                           "episode_length": length}, int(i))
        self._pending[:] = False
        self._pending[ended] = True
        return obs, reward, terminated, truncated, infos

    def set_scenario(self, spec: str) -> None:
        """Fly another room (a curriculum stage). The env runner must restart its episodes."""
        self.sim.set_scenario(spec)
        self._epoch += 1

    def rotate_rooms(self) -> None:
        """Next window of a large room pool. The env runner must restart its episodes."""
        self.sim.rotate_rooms()
        self._epoch += 1

    def drain(self) -> dict:
        """Outcomes ``(reason, raw return, length)`` and env steps since the last drain."""
        got = {"scenario": self.scenario, "outcomes": self._outcomes, "steps": self._steps}
        self._outcomes, self._steps = [], 0
        return got


def make_rllib_env(env_config: dict) -> gym.Env | VectorEnv:
    """RLlib env creator. ``env_config``: NavEnvConfig fields and ``reward_scale``; RLlib
    adds ``num_envs`` when it asks for the vector env (the only form the trainer uses)."""
    cfg = dict(env_config)
    num_envs = cfg.pop("num_envs", None)
    scale = float(cfg.pop("reward_scale", 1.0))
    unknown = set(cfg) - _NAV_KEYS
    if unknown:
        raise ValueError(f"unknown env_config keys {sorted(unknown)}; known: "
                         f"{sorted(_NAV_KEYS | {'reward_scale', 'num_envs'})}")
    nav = NavEnvConfig(**cfg)
    if num_envs is None:
        from training.envs.gym_env import IndoorNavEnv

        return IndoorNavEnv(config=nav)
    return RLlibNavVectorEnv(nav, int(num_envs), reward_scale=scale)


# ---------------------------------------------------------------------------- PPO settings
def ppo_config(preset: Preset, env_config: dict, *, num_env_runners: int = 0,
               seed: int = 0, ppo: PPOSettings | None = None):
    """``PPOConfig`` for a preset. ``num_envs`` vehicles are split over the env runners
    (at least one each); ``num_env_runners=0`` samples in the driver process."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    register_env(RLLIB_ENV_ID, make_rllib_env)
    p = ppo or preset.ppo
    if num_env_runners < 0:
        raise ValueError(f"num_env_runners must be >= 0, got {num_env_runners}")
    per_runner = max(1, math.ceil(p.num_envs / max(1, num_env_runners)))
    return (
        PPOConfig()
        .environment(env=RLLIB_ENV_ID, env_config=dict(env_config),
                     disable_env_checking=True)
        .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=per_runner,
                     rollout_fragment_length="auto",
                     gym_env_vectorize_mode=gym.VectorizeMode.VECTOR_ENTRY_POINT,
                     num_cpus_per_env_runner=1)
        .learners(num_learners=0)
        .training(
            train_batch_size_per_learner=p.batch_steps, minibatch_size=p.minibatch_size,
            num_epochs=p.n_epochs, lr=p.learning_rate, gamma=p.gamma, lambda_=p.gae_lambda,
            clip_param=p.clip_range,
            vf_clip_param=p.vf_clip if p.vf_clip is not None else float("inf"),
            vf_loss_coeff=p.vf_coef, entropy_coeff=p.ent_coef,
            use_kl_loss=p.kl_penalty, kl_coeff=p.kl_coeff, kl_target=p.kl_target,
            grad_clip=p.max_grad_norm if math.isfinite(p.max_grad_norm) else None,
        )
        .rl_module(model_config=DefaultModelConfig(
            fcnet_hiddens=list(p.hidden_sizes), fcnet_activation=p.activation,
            head_fcnet_hiddens=[], vf_share_layers=False))
        .debugging(seed=seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=1)
    )


# ---------------------------------------------------------------------------- bundle weights
def policy_layers_from_state(state: dict[str, Any]) -> tuple[list, list]:
    """(policy layers, value layers) as ``save_bundle`` wants them — ``(W (out, in), b)``
    pairs, hidden layers first — from the state dict of RLlib's default PPO torch module
    with separate actor/critic MLPs (``encoder.actor_encoder.*`` + ``pi.*``,
    ``encoder.critic_encoder.*`` + ``vf.*``)."""

    def pairs(prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
        keys = [k for k in state if k.startswith(prefix) and k.endswith(".weight")]
        # Sort by the numeric index of the layer inside its Sequential.
        keys.sort(key=lambda k: [int(t) if t.isdigit() else t for t in k.split(".")])
        return [(np.asarray(state[k], np.float32),
                 np.asarray(state[k[:-len("weight")] + "bias"], np.float32)) for k in keys]

    pi = pairs("encoder.actor_encoder.") + pairs("pi.")
    vf = pairs("encoder.critic_encoder.") + pairs("vf.")
    if not pi or not vf:
        raise ValueError("the RLlib module state has no separate actor/critic MLPs "
                         f"(keys: {sorted(state)[:6]}...); train with vf_share_layers=False")
    return pi, vf


# ---------------------------------------------------------------------------- runners
def _restart_episodes(runner) -> None:
    """Make the env runner reset every env at its next sample (no RLlib API for this)."""
    if not hasattr(runner, "_needs_initial_reset"):
        raise RuntimeError("this RLlib version's env runner has no `_needs_initial_reset`; "
                           "the curriculum stage switch needs updating for it")
    runner._needs_initial_reset = True


def _poll_runner(runner, scenario: str, rotate: bool) -> dict | None:
    """On one env runner: collect its outcomes, then make it fly ``scenario`` (switching
    if needed) and rotate a large room pool. Returns what was collected and the scenario
    the runner flies now."""
    env = getattr(runner, "env", None)
    if env is None:
        return None
    env = env.unwrapped
    got = env.drain()
    got["worker_index"] = int(getattr(runner, "worker_index", 0))
    if env.scenario != scenario:
        env.set_scenario(scenario)
        _restart_episodes(runner)
    elif rotate and env.sim.rotates_rooms:
        env.rotate_rooms()
        _restart_episodes(runner)
    got["now_scenario"] = env.scenario
    return got


# ---------------------------------------------------------------------------- local Ray auth
_LOCAL_RAY_TOKEN: str | None = None  # one per process: Ray's client caches the first token


def local_ray_auth_env() -> str:
    """Make a local Ray instance start with the authentication mode this process's Ray
    client already has, and give it a token without writing one to ``~/.ray``.

    Ray reads ``RAY_AUTH_MODE`` when ``ray`` is imported (ray >= 2.61; 2.60 read it later),
    and the Ray processes that ``ray.init`` spawns read it from the environment. Setting
    ``RAY_AUTH_MODE=disabled`` after the import therefore starts a head without auth while
    the client insists on a token ("Token authentication is enabled on this client, but it
    has no token"), and a bare ``ray.init`` in token mode writes ``~/.ray/auth_token``.
    Here the environment is made to agree with the client: its mode is exported, and in
    token mode, when no token is configured (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or
    ``~/.ray/auth_token``), a random per-process token is put in ``RAY_AUTH_TOKEN`` for the
    client and the processes it starts. Returns the mode, ``"token"`` or ``"disabled"``.
    Only for a local instance: a cluster keeps whatever authentication it was started with.
    """
    global _LOCAL_RAY_TOKEN
    import secrets

    from ray import _raylet

    get_mode = getattr(_raylet, "get_authentication_mode", None)
    if get_mode is None:  # a Ray without token authentication
        return "disabled"
    mode = "token" if get_mode() == _raylet.AuthenticationMode.TOKEN else "disabled"
    os.environ["RAY_AUTH_MODE"] = mode
    if mode == "token":
        loader = _raylet.AuthenticationTokenLoader.instance()
        if _LOCAL_RAY_TOKEN is not None:
            os.environ["RAY_AUTH_TOKEN"] = _LOCAL_RAY_TOKEN
        elif not loader.has_token(ignore_auth_mode=True):
            _LOCAL_RAY_TOKEN = secrets.token_hex(32)
            os.environ["RAY_AUTH_TOKEN"] = _LOCAL_RAY_TOKEN
    return mode


@dataclass(frozen=True)
class RayConfig:
    """Where RLlib runs.

    address: None starts a local Ray instance in this process (``num_cpus`` CPUs, files
      under ``temp_dir`` or a fresh temporary directory); ``"auto"`` or ``"HOST:PORT"``
      joins a running cluster (``ray start --head`` on one node).
    num_env_runners: sampling processes (0 = sample in the driver); the preset's vehicles
      are split over them.
    ppo: replaces the preset's PPO settings (tests and benchmarks use small batches).
    """

    address: str | None = None
    num_env_runners: int = 0
    num_cpus: int | None = None
    temp_dir: str | None = None
    ppo: PPOSettings | None = None

    def __post_init__(self) -> None:
        if self.num_env_runners < 0:
            raise ValueError(f"num_env_runners must be >= 0, got {self.num_env_runners}")
        if self.address is not None and (self.num_cpus is not None or self.temp_dir):
            raise ValueError("num_cpus / temp_dir apply to a local Ray instance only; "
                             "drop them when joining a cluster with address=...")


class RLlibTrainer:
    """PPO on RLlib with the SB3 trainer's outputs (``metrics.csv``, ``bundle/``,
    checkpoints under ``checkpoint/``). Owns the Ray instance it starts and the algorithm:
    use it as a context manager or call :meth:`close`."""

    def __init__(self, config, ray_config: RayConfig = RayConfig()) -> None:
        self.config = config  # training.trainer.TrainConfig
        self.ray_config = ray_config
        preset = get_preset(config.preset)
        if config.curriculum is not None:
            preset = replace(preset, curriculum=config.curriculum)
        if ray_config.ppo is not None:
            preset = replace(preset, ppo=ray_config.ppo)
        preset.curriculum.require_goal_subgoals("the RLlib backend")
        from autonomy.actions import PAPER_ACTIONS

        if preset.actions.describe_mismatch(PAPER_ACTIONS) is not None:
            raise ValueError(f"the RLlib backend trains the paper's 15-action table only; "
                             f"preset {preset.name!r} flies another action space: train it "
                             "with --backend sb3")
        self.preset: Preset = preset
        self.out = Path(config.out_dir)
        self.ckpt = self.out / "checkpoint"
        self.metrics_csv = self.out / "metrics.csv"
        self.algo = None
        self._started_ray = False
        self._ray_tmp: tempfile.TemporaryDirectory | None = None
        self.runner_log: list[dict] = []  # per iteration: {worker_index: scenario sampled}

    # ------------------------------------------------------------------ lifetime
    def __enter__(self) -> RLlibTrainer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.algo is not None:
            self.algo.stop()
            self.algo = None
        if self._started_ray:
            import ray

            ray.shutdown()
            self._started_ray = False
        if self._ray_tmp is not None:
            self._ray_tmp.cleanup()
            self._ray_tmp = None

    def _start_ray(self) -> None:
        import ray

        rc = self.ray_config
        if ray.is_initialized():
            return
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                                      logging_level="ERROR")
        if rc.address is None:
            local_ray_auth_env()
            tmp = rc.temp_dir
            if tmp is None:  # short: Ray puts unix sockets there
                self._ray_tmp = tempfile.TemporaryDirectory(prefix="uavnav-ray-")
                tmp = self._ray_tmp.name
            # address="local": a new instance even where RAY_ADDRESS names a cluster.
            kwargs.update(address="local",
                          num_cpus=rc.num_cpus or max(1, rc.num_env_runners + 1),
                          _temp_dir=str(Path(tmp).resolve()))
        else:
            kwargs["address"] = rc.address  # the cluster's own auth: nothing set here
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = (f"join the Ray cluster at {rc.address!r}" if rc.address is not None
                     else "start a local Ray instance")
            hint = ("start one with `ray start --head` (workers: `ray start --address "
                    "HEAD:6379`), or drop --address to train on a local instance; a cluster "
                    "with token authentication needs its token here (RAY_AUTH_TOKEN or "
                    "RAY_AUTH_TOKEN_PATH)"
                    if rc.address is not None else "check the temp dir and free memory")
            raise RayUnavailableError(f"cannot {where}: {exc}; {hint}") from exc
        self._started_ray = True

    def env_config(self, scenario: str) -> dict:
        return {"scenario": scenario, "reward_model": self.config.reward_model,
                "decision_period_s": self.preset.decision_period_s,
                "max_episode_steps": self.preset.max_episode_steps,
                "reward_scale": self.preset.ppo.reward_scale}

    def _build(self, scenario: str):
        # Algorithm (a Tune Trainable) makes a log directory under ~/ray_results unless told
        # otherwise; keep it inside the run directory.
        import ray.tune.trainable.trainable as trainable_mod

        logs = self.out / "ray_logs"
        logs.mkdir(parents=True, exist_ok=True)
        trainable_mod.DEFAULT_STORAGE_PATH = str(logs)
        cfg = ppo_config(self.preset, self.env_config(scenario),
                         num_env_runners=self.ray_config.num_env_runners, seed=self.config.seed)
        return cfg.build_algo()

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        cfg, p = self.config, self.preset.ppo
        self.out.mkdir(parents=True, exist_ok=True)
        cur_state = CurriculumState(self.preset.curriculum)
        iteration, wall_before, rows = 0, 0.0, []
        resumed = (self.ckpt / "state.json").exists()
        if resumed:
            state = json.loads((self.ckpt / "state.json").read_text())
            if state.get("backend") != "rllib":
                raise ValueError(f"{self.ckpt} holds a {state.get('backend', 'sb3')} checkpoint; "
                                 "resume it with that backend or pick another --out")
            cur_state = CurriculumState.from_json(self.preset.curriculum, state["curriculum"])
            iteration, wall_before = state["iteration"], state["wall_s"]
            rows = [r for r in _read_rows(self.metrics_csv) if int(r["iteration"]) <= iteration]
        self._start_ray()
        import torch

        torch.manual_seed(cfg.seed)
        torch.set_num_threads(p.torch_threads)
        self.algo = self._build(cur_state.stage.scenario)
        if resumed:
            self.algo.restore_from_path(str((self.ckpt / "algorithm").resolve()))
            self._poll(cur_state.stage.scenario, rotate=False)
            print(f"resumed {self.out} at iteration {iteration} "
                  f"(stage {cur_state.stage.name})", file=sys.stderr)
        self._write_rows(rows)
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.max_iterations or cur_state.curriculum.fixed_iterations,
                       initial=iteration, unit="it", dynamic_ncols=True,
                       desc=f"rllib/{self.preset.name}/m{cfg.reward_model}")
        start = time.perf_counter()
        while not cur_state.finished and (cfg.max_iterations is None
                                          or iteration < cfg.max_iterations):
            t0 = time.perf_counter()
            result = self.algo.train()
            dt = time.perf_counter() - t0
            # Collect this iteration's episodes; rotate a large room pool for the next one.
            polled = self._poll(cur_state.stage.scenario, rotate=True)
            iteration += 1
            row = self._row(iteration, cur_state, polled, result, dt, rows,
                            wall_before + time.perf_counter() - start)
            switched = cur_state.record(row["goal_rate"])
            rows.append(row)
            self._append_row(row)
            if bar is not None:
                bar.set_postfix_str(f"{row['stage']} goal {row['goal_rate']:.0%} "
                                    f"ma5 {row['goal_rate_ma5']:.0%} {row['steps_per_s']:.0f} st/s")
                bar.update(1)
            if switched and not cur_state.finished:
                self._poll(cur_state.stage.scenario, rotate=False)  # every runner switches
            if iteration % cfg.checkpoint_every == 0 or cur_state.finished:
                self._checkpoint(cur_state, iteration, wall_before + time.perf_counter() - start)
        if bar is not None:
            bar.close()
        wall = wall_before + time.perf_counter() - start
        self._checkpoint(cur_state, iteration, wall)
        bundle = self.export_bundle(rows, wall)
        return {"iterations": iteration, "wall_s": wall, "bundle": str(bundle),
                "finished": cur_state.finished}

    def _poll(self, scenario: str, rotate: bool) -> list[dict]:
        got = self.algo.env_runner_group.foreach_env_runner(
            lambda r: _poll_runner(r, scenario, rotate), local_env_runner=True)
        return [g for g in got if g is not None]

    def env_runner_scenarios(self) -> dict[int, str]:
        """{worker_index: scenario its env flies now} for every env runner (0 = local)."""
        got = self.algo.env_runner_group.foreach_env_runner(
            lambda r: None if r.env is None else (int(r.worker_index), r.env.unwrapped.scenario),
            local_env_runner=True)
        return dict(g for g in got if g is not None)

    # ------------------------------------------------------------------ metrics
    def _row(self, iteration, cur_state, polled, result, dt, rows, wall) -> dict:
        outcomes = [o for g in polled for o in g["outcomes"]]
        self.runner_log.append({g["worker_index"]: g["scenario"] for g in polled
                                if g["steps"] > 0})
        k = len(outcomes)
        reasons = [o[0] for o in outcomes]
        goal = reasons.count("goal") / k if k else 0.0
        recent = (list(cur_state._recent)[-(cur_state.curriculum.window - 1):] + [goal]
                  if cur_state.curriculum.window > 1 else [goal])
        steps = sum(g["steps"] for g in polled)
        before = int(rows[-1]["steps"]) if rows else 0
        learner = result.get("learners", {}).get(MODULE_ID, {})
        return {
            "iteration": iteration, "stage": cur_state.stage.name,
            "stage_iteration": cur_state.iteration_in_stage + 1,
            "scenario": cur_state.stage.scenario, "episodes": k, "goal_rate": goal,
            "collision_rate": reasons.count("collision") / k if k else 0.0,
            "timeout_rate": reasons.count("timeout") / k if k else 0.0,
            "mean_return": float(np.mean([o[1] for o in outcomes])) if k else 0.0,
            "mean_episode_length": float(np.mean([o[2] for o in outcomes])) if k else 0.0,
            "goal_rate_ma5": float(np.mean(recent)), "steps": before + steps,
            "iteration_s": dt, "steps_per_s": steps / dt if dt > 0 else 0.0, "wall_s": wall,
            "kl": float(learner.get("mean_kl_loss", 0.0)),
            "kl_coeff": float(learner.get("curr_kl_coeff", 0.0)),
            "entropy": float(learner.get("entropy", 0.0)),
            "value_loss": float(learner.get("vf_loss", 0.0)),
        }

    def _write_rows(self, rows: list[dict]) -> None:
        from training.trainer import write_metrics

        write_metrics(self.metrics_csv, rows)

    def _append_row(self, row: dict) -> None:
        from training.trainer import append_metrics

        append_metrics(self.metrics_csv, row)

    def _checkpoint(self, cur_state, iteration: int, wall: float) -> None:
        self.ckpt.mkdir(parents=True, exist_ok=True)
        self.algo.save_to_path(str((self.ckpt / "algorithm").resolve()))
        state = {"backend": "rllib", "iteration": iteration, "wall_s": wall,
                 "curriculum": cur_state.to_json()}
        tmp = self.ckpt / "state.json.tmp"
        tmp.write_text(json.dumps(state))
        tmp.replace(self.ckpt / "state.json")

    # ------------------------------------------------------------------ export
    def learner_state(self) -> dict[str, np.ndarray]:
        """The learner's module weights (numpy), critic included."""
        weights = self.algo.learner_group.get_weights(module_ids=[MODULE_ID])
        return {k: np.asarray(v) for k, v in weights[MODULE_ID].items()}

    def export_bundle(self, rows: list[dict], wall: float) -> Path:
        import ray
        import torch

        from autonomy.actions import PAPER_ACTIONS
        from autonomy.observation import ObservationSpec
        from autonomy.policy import save_bundle
        from training.trainer import _jsonable, stage_summary

        layers, value_layers = policy_layers_from_state(self.learner_state())
        nav = NavEnvConfig()  # the env runners fly the default lidar and observation
        obs_spec = ObservationSpec(num_beams=nav.lidar_beams, max_range_m=nav.lidar_range_m)
        by_stage = stage_summary(rows)
        spec = {
            "observation": obs_spec.to_json(),
            "actions": PAPER_ACTIONS.to_json(),
            "decision_period_s": self.preset.decision_period_s,
            "lidar": {"num_beams": nav.lidar_beams, "max_range_m": nav.lidar_range_m},
            "network": {"activation": self.preset.ppo.activation},
            "reward_model": self.config.reward_model,
            "max_episode_steps": self.preset.max_episode_steps,
            "curriculum": self.preset.curriculum.to_json(),
            "training": {
                "backend": "rllib", "ray": ray.__version__,
                "num_env_runners": self.ray_config.num_env_runners,
                "preset": self.preset.name, "seed": self.config.seed,
                "command": self.command_line(),
                "iterations": len(rows), "steps": int(rows[-1]["steps"]) if rows else 0,
                "wall_s": wall, "stages": by_stage, "ppo": _jsonable(asdict(self.preset.ppo)),
                "python": platform.python_version(), "torch": torch.__version__,
            },
        }
        return save_bundle(self.out / "bundle", spec, layers, value_layers)

    def command_line(self) -> str:
        c, rc = self.config, self.ray_config
        parts = ["uavnav", "train", "--backend", "rllib", "--preset", c.preset,
                 "--reward-model", str(c.reward_model), "--seed", str(c.seed), "--out",
                 c.out_dir, "--num-env-runners", str(rc.num_env_runners)]
        if rc.address is not None:
            parts += ["--address", rc.address]
        if c.max_iterations is not None:
            parts += ["--max-iterations", str(c.max_iterations)]
        return " ".join(parts)


def _read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))
