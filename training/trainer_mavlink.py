"""Training in the loop: the PPO trainer on K simulated vehicles over MAVLink.

``MavlinkTrainer`` is :class:`training.trainer.Trainer` (same rewards, curriculum stages,
metrics CSV, TensorBoard, checkpoints / resume and bundle format) whose env is
:class:`training.envs.mavlink_vec.MavlinkVecEnv`: K ``uavnav sim --sim-control`` instances in
lockstep, stepped concurrently on one event loop. What changes:

* the batch: ``num_envs`` = K vehicles; ``n_steps`` per vehicle is the preset's train batch
  over K (``n_steps`` overrides it), the minibatch at most the batch;
* a checkpoint after every iteration (an iteration takes minutes in the loop), and Ctrl-C
  leaves one (:meth:`Trainer.run`);
* ``init_bundle``: the policy and value networks start from a bundle's weights (fine-tuning
  a policy of the fast simulation), after its spec was checked against this run;
* more metrics columns per iteration: rollout throughput (``env_steps_per_s``: env steps
  over the wall time of collection, policy inference included), ``late_steps``,
  ``late_step_rate``, ``lost_steps`` (truncated episodes) and ``restarts`` of simulators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from autonomy.actions import PAPER_ACTIONS
from autonomy.observation import ObservationSpec
from autonomy.policy import Policy, PolicyBundleError
from training.envs.mavlink_env import MavlinkEnvConfig
from training.envs.mavlink_vec import MavlinkVecConfig, MavlinkVecEnv
from training.trainer import METRIC_FIELDS, TrainConfig, Trainer, _command_line, _ScaleReward

MAVLINK_FIELDS = ["env_steps_per_s", "late_steps", "late_step_rate", "lost_steps", "restarts"]
"""Columns the in-the-loop mode adds after :data:`training.trainer.METRIC_FIELDS`."""


@dataclass(frozen=True)
class MavlinkTrainSettings:
    """What the in-the-loop mode adds to :class:`TrainConfig`.

    instances: K vehicles. connect: URLs of K running ``uavnav sim --sim-control`` (one
    vehicle each); empty = start K on free ports. speed_factor: of the simulators started
    (lockstep: how fast one decision period is flown). init_bundle: start the networks from
    this bundle. n_steps: steps per vehicle per iteration (None = the preset's batch / K).
    max_restarts: simulator restarts allowed in the run. sim_log_dir: keep the simulators'
    output there (None: temporary files).
    """

    instances: int = 2
    connect: tuple[str, ...] = ()
    speed_factor: float = 20.0
    init_bundle: str | None = None
    n_steps: int | None = None
    max_restarts: int = 20
    sim_log_dir: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.instances, bool) or not isinstance(self.instances, int) \
                or self.instances < 1:
            raise ValueError(f"--instances must be >= 1, got {self.instances!r}")
        if self.connect and len(self.connect) != self.instances:
            raise ValueError(f"--connect gives {len(self.connect)} URLs for --instances "
                             f"{self.instances}: give one URL per instance")
        if not (math.isfinite(self.speed_factor) and self.speed_factor > 0):
            raise ValueError(f"--speed-factor must be > 0, got {self.speed_factor!r}")
        if self.n_steps is not None and self.n_steps < 2:
            raise ValueError(f"--n-steps must be >= 2, got {self.n_steps!r}")
        if self.connect:
            from autonomy.link import check_url

            for url in self.connect:
                check_url(url)


class MavlinkTrainer(Trainer):
    mode = "mavlink"
    metric_fields = METRIC_FIELDS + MAVLINK_FIELDS

    def __init__(self, config: TrainConfig, settings: MavlinkTrainSettings) -> None:
        super().__init__(replace(config, checkpoint_every=1))
        self.preset.curriculum.require_goal_subgoals("--mode mavlink")
        self.settings = settings
        p = self.preset.ppo
        k = settings.instances
        n_steps = settings.n_steps or max(2, math.ceil(p.batch_steps / k))
        self.preset = replace(self.preset, ppo=replace(
            p, num_envs=k, n_steps=n_steps, minibatch_size=min(p.minibatch_size, k * n_steps)))
        self._counted = {"steps": 0, "late_steps": 0, "lost_steps": 0, "restarts": 0}
        self.init_policy = self._check_init() if settings.init_bundle else None

    # ------------------------------------------------------------------ init bundle
    def _check_init(self) -> Policy:
        """Load ``init_bundle`` and check it fits this run (before any simulator starts)."""
        cfg = self._env_config("paper-room")
        obs = ObservationSpec(num_beams=cfg.lidar_beams, max_range_m=cfg.lidar_range_m,
                              version=cfg.observation_version)
        path = self.settings.init_bundle
        policy = Policy.load(path, expect_observation=obs, expect_actions=PAPER_ACTIONS,
                             expect_decision_period_s=self.preset.decision_period_s)
        p = self.preset.ppo
        if tuple(policy.spec.hidden_sizes) != tuple(p.hidden_sizes) \
                or policy.spec.activation != p.activation:
            raise PolicyBundleError(
                f"{path}: the bundle's network is {list(policy.spec.hidden_sizes)} "
                f"{policy.spec.activation}, preset {self.preset.name!r} trains "
                f"{list(p.hidden_sizes)} {p.activation}: pick the preset the bundle was trained "
                f"with ({policy.spec.raw.get('training', {}).get('preset', '?')})")
        return policy

    def _load_init(self, model) -> None:
        """Copy the bundle's policy (and value, when it has them) layers into ``model``."""
        policy = self.init_policy
        assert policy is not None and policy.path is not None
        weights = policy.path / policy.spec.raw.get("weights", {}).get("file", "weights.npz")
        with np.load(weights, allow_pickle=False) as z:
            value = [(z[f"vf.{i}.weight"], z[f"vf.{i}.bias"])
                     for i in range(len(policy.layers)) if f"vf.{i}.weight" in z.files]
        pol = model.policy
        _copy_into([*_linears(pol.mlp_extractor.policy_net), pol.action_net], policy.layers)
        targets = [*_linears(pol.mlp_extractor.value_net), pol.value_net]
        if len(value) == len(targets):
            _copy_into(targets, value)
        else:
            print(f"note: {policy.path} has no value network; the critic starts untrained")

    # ------------------------------------------------------------------ Trainer hooks
    def _make_env(self, scenario: str, seed: int):
        s = self.settings
        # A loaded machine stalls the shared event loop now and then: the offboard-loss
        # failsafe waits a wall second (not evaluation's quarter second: in lockstep each
        # step's setpoint goes out right before its run anyway), and a reset may wait longer
        # than 10 s for OFFBOARD (a failed reset costs a simulator restart).
        link = MavlinkEnvConfig(speed_factor=s.speed_factor, pause_between_steps=True,
                                ready_timeout_s=20.0,
                                offboard_loss_timeout_s=min(60.0, max(1.0, s.speed_factor)))
        vec = MavlinkVecConfig(instances=s.instances, urls=tuple(s.connect), link=link,
                               max_restarts=s.max_restarts, sim_log_dir=s.sim_log_dir)
        if s.sim_log_dir is not None:
            Path(s.sim_log_dir).mkdir(parents=True, exist_ok=True)
        base = MavlinkVecEnv(self._env_config(scenario), vec, seed=seed)
        p = self.preset.ppo
        return base, (_ScaleReward(base, p.reward_scale) if p.reward_scale != 1.0 else base)

    def _make_model(self, env):
        model = super()._make_model(env)
        if self.init_policy is not None:
            self._load_init(model)
        return model

    def _before_iteration(self, base_env, env, model, iteration: int) -> None:
        pass  # a pool's rooms are drawn per episode (sim control), none rotate

    def _row_extras(self, base_env, collector) -> dict:
        now = base_env.counters()
        d = {k: now[k] - self._counted.get(k, 0) for k in now}
        self._counted = now
        steps = max(d["steps"], 1)
        return {"env_steps_per_s": d["steps"] / collector.collect_s if collector.collect_s
                else 0.0, "late_steps": d["late_steps"],
                "late_step_rate": d["late_steps"] / steps, "lost_steps": d["lost_steps"],
                "restarts": d["restarts"]}

    def _progress_text(self, row: dict) -> str:
        return (f"{row['stage']} goal {row['goal_rate']:.0%} ma5 {row['goal_rate_ma5']:.0%} "
                f"{row['env_steps_per_s']:.0f} env st/s late {row['late_step_rate']:.1%} "
                f"lost {row['lost_steps']} restarts {row['restarts']}")

    def _log_tb(self, model, row: dict) -> None:
        if self.config.tensorboard:
            for key in MAVLINK_FIELDS:
                model.logger.record(f"uavnav/{key}", row[key])
        super()._log_tb(model, row)

    def _env_spec(self, model) -> dict:
        base = model.get_env()
        while hasattr(base, "venv"):
            base = base.venv
        cfg = base.config
        return {"observation": base.obs_spec.to_json(),
                "lidar": {"num_beams": cfg.lidar_beams, "max_range_m": cfg.lidar_range_m}}

    def _training_extras(self) -> dict:
        s = self.settings
        cmd = _command_line(self.config) + f" --mode mavlink --instances {s.instances}"
        cmd += f" --speed-factor {s.speed_factor:g}"
        if s.init_bundle:
            cmd += f" --init {s.init_bundle}"
        if s.n_steps:
            cmd += f" --n-steps {s.n_steps}"
        if self.config.curriculum is not None and len(self.config.curriculum.stages) == 1:
            cmd += f" --scenario {self.config.curriculum.stages[0].scenario}"
        extras = {"mode": "mavlink", "instances": s.instances, "speed_factor": s.speed_factor,
                  "command": cmd, "simulators": "connected" if s.connect else "started"}
        if self.init_policy is not None:
            extras["init"] = {"bundle": str(s.init_bundle),
                              "weights_sha256": self.init_policy.spec.raw.get("weights", {})
                              .get("sha256")}
        return extras


def _linears(seq) -> list[torch.nn.Linear]:
    return [m for m in seq if isinstance(m, torch.nn.Linear)]


def _copy_into(modules: list[torch.nn.Linear], layers) -> None:
    if len(modules) != len(layers):
        raise PolicyBundleError(f"the bundle has {len(layers)} layers, the model {len(modules)}")
    with torch.no_grad():
        for m, (w, b) in zip(modules, layers, strict=True):
            if tuple(m.weight.shape) != tuple(w.shape):
                raise PolicyBundleError(f"layer shape {tuple(w.shape)} in the bundle, "
                                        f"{tuple(m.weight.shape)} in the model")
            m.weight.copy_(torch.from_numpy(np.asarray(w, np.float32)))
            m.bias.copy_(torch.from_numpy(np.asarray(b, np.float32)))
