"""RLlib backend: next-step env semantics, the paper preset's RLlib settings, and a local Ray
run (2 env runners, 2 small iterations) that switches curriculum stage on every runner and
exports a bundle giving RLlib's greedy actions. Needs the `rllib` extra."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

from dataclasses import replace  # noqa: E402

from autonomy.policy import Policy  # noqa: E402
from training.cli import build_parser  # noqa: E402
from training.curriculum import Curriculum, Stage  # noqa: E402
from training.envs.config import NavEnvConfig  # noqa: E402
from training.presets import get_preset  # noqa: E402
from training.rllib_backend import (  # noqa: E402
    RayConfig,
    RLlibNavVectorEnv,
    RLlibTrainer,
    make_rllib_env,
    policy_layers_from_state,
    ppo_config,
)
from training.trainer import METRIC_FIELDS, TrainConfig  # noqa: E402

pytestmark = pytest.mark.rllib
REPO = Path(__file__).resolve().parents[2]

SMALL_PPO = replace(get_preset("fast").ppo, num_envs=8, n_steps=32, minibatch_size=64,
                    n_epochs=2)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------------- no Ray needed
def test_env_autoresets_on_the_next_step():
    env = RLlibNavVectorEnv(NavEnvConfig(scenario="paper-room"), 4, reward_scale=0.01)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (4, env.single_observation_space.shape[0])
    rng = np.random.default_rng(0)
    ended_at: dict[int, int] = {}
    for t in range(400):
        obs, rew, term, trunc, info = env.step(rng.integers(15, size=4))
        assert env.observation_space.contains(obs)
        for i in list(ended_at):  # the step after an end: the reset, nothing else
            if ended_at[i] == t - 1:
                assert rew[i] == 0.0 and not term[i] and not trunc[i]
                assert env.sim.steps[i] == 0  # a fresh episode, not yet stepped
                del ended_at[i]
        for i in np.flatnonzero(term | trunc):
            assert info["reason"][i] in ("goal", "collision", "timeout")
            ended_at[int(i)] = t
        if len(env._outcomes) >= 6:
            break
    got = env.drain()
    assert len(got["outcomes"]) >= 6 and got["scenario"] == "paper-room"
    # Raw returns are recorded (the learner's reward is scaled by 0.01).
    assert all(abs(r) > 10 for reason, r, _ in got["outcomes"] if reason == "collision")
    assert 0 < got["steps"] <= 4 * (t + 1)
    assert env.drain()["outcomes"] == []


def test_env_creator_rejects_unknown_settings():
    with pytest.raises(ValueError, match="unknown env_config keys.*scenaro"):
        make_rllib_env({"scenaro": "paper-room"})
    assert isinstance(make_rllib_env({"num_envs": 2, "reward_scale": 0.5}), RLlibNavVectorEnv)


def test_paper_preset_maps_onto_rllib_ppo():
    preset = get_preset("paper")
    c = ppo_config(preset, {"scenario": "empty-room"}, num_env_runners=5)
    assert c.train_batch_size_per_learner == 10_000
    assert (c.lr, c.lambda_, c.kl_coeff, c.kl_target) == (5e-5, 1.0, 0.2, 0.01)
    assert (c.clip_param, c.vf_clip_param, c.num_epochs, c.minibatch_size) == (0.3, 10.0, 30, 128)
    assert c.use_kl_loss and c.entropy_coeff == 0.0 and c.vf_loss_coeff == 1.0
    assert c.grad_clip is None and c.gamma == 0.99
    model = c.model_config
    assert model["fcnet_hiddens"] == [256, 256] and model["fcnet_activation"] == "tanh"
    assert not model["vf_share_layers"]
    assert c.num_envs_per_env_runner * c.num_env_runners == 50  # the preset's 50 vehicles


def test_cli_takes_backend_flags():
    args = build_parser().parse_args(["train", "--backend", "rllib", "--address", "auto",
                                      "--num-env-runners", "3", "--preset", "paper"])
    assert (args.backend, args.address, args.num_env_runners) == ("rllib", "auto", 3)
    assert args.handler(build_parser().parse_args(["train", "--num-env-runners", "2"])) == 2


def test_state_without_separate_critic_is_refused():
    with pytest.raises(ValueError, match="vf_share_layers=False"):
        policy_layers_from_state({"encoder.encoder.net.mlp.0.weight": np.zeros((2, 2))})


# ---------------------------------------------------------------------------- Ray start-up
# A fresh process with an empty HOME, as on a new machine: `import ray` comes first (as in
# `uavnav train --backend rllib` and in this module), then uavnav starts its local instance.
_START_LOCAL = r"""
import os, sys
case, out = sys.argv[1], sys.argv[2]
if case == "disabled-before-import":
    os.environ["RAY_AUTH_MODE"] = "disabled"
import ray
if case == "disabled-after-import":  # what uavnav itself did before: too late for ray 2.61
    os.environ["RAY_AUTH_MODE"] = "disabled"
from training.rllib_backend import RayConfig, RLlibTrainer
from training.trainer import TrainConfig

with RLlibTrainer(TrainConfig(out_dir=out), RayConfig(num_cpus=1)) as trainer:
    trainer._start_ray()
    print("ray-ok", ray.get(ray.put(41)) + 1, os.environ["RAY_AUTH_MODE"], flush=True)
print("ray-down", ray.is_initialized())
"""


@pytest.mark.parametrize("case", ["default", "disabled-before-import", "disabled-after-import"])
def test_local_ray_starts_after_ray_was_imported(tmp_path, case):
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(HOME=str(home), RAY_USAGE_STATS_ENABLED="0")
    r = subprocess.run([sys.executable, "-c", _START_LOCAL, case, str(tmp_path / "run")],
                       env=env, cwd=REPO, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    words = r.stdout.split()
    assert words[words.index("ray-ok") + 1] == "42", r.stdout
    mode = words[words.index("ray-ok") + 2]
    if case == "disabled-before-import":
        assert mode == "disabled"  # the user's choice, made in time, is kept
    else:
        assert mode in ("token", "disabled")  # whatever this Ray's client started with
    assert "ray-down False" in r.stdout
    # Nothing in HOME: no ~/.ray/auth_token (the token lives in the processes' environment),
    # no ~/ray_results.
    assert sorted(str(p.relative_to(home)) for p in home.rglob("*")) == []


# ---------------------------------------------------------------------------- local Ray run
@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two iterations on a local Ray instance with 2 env runners: empty-room, then paper-room."""
    out = tmp_path_factory.mktemp("rllib")
    cur = Curriculum((Stage("no-obstacles", "empty-room", iterations=1),
                      Stage("obstacles", "paper-room", iterations=1)))
    cfg = TrainConfig(preset="fast", seed=0, out_dir=str(out), curriculum=cur,
                      progress=False, tensorboard=False)
    with RLlibTrainer(cfg, RayConfig(num_env_runners=2, num_cpus=3, ppo=SMALL_PPO)) as trainer:
        result = trainer.run()
        yield trainer, result


def test_run_writes_metrics_csv(run):
    trainer, result = run
    assert result["iterations"] == 2 and result["finished"]
    rows = _rows(trainer.metrics_csv)
    assert list(rows[0]) == METRIC_FIELDS
    assert [r["scenario"] for r in rows] == ["empty-room", "paper-room"]
    assert [r["stage"] for r in rows] == ["no-obstacles", "obstacles"]
    steps = [int(r["steps"]) for r in rows]
    assert steps[0] >= SMALL_PPO.batch_steps and steps[1] >= 2 * SMALL_PPO.batch_steps
    total = sum(int(r["episodes"]) for r in rows)
    assert total > 0  # an untrained policy crashes within 2 x 256 steps
    for r in rows:
        if int(r["episodes"]):
            rates = [float(r[k]) for k in ("goal_rate", "collision_rate", "timeout_rate")]
            assert sum(rates) == pytest.approx(1.0)
        assert np.isfinite(float(r["entropy"])) and float(r["entropy"]) > 0


def test_curriculum_switch_reaches_every_env_runner(run):
    trainer, _ = run
    # Iteration 1 was sampled by both remote runners in empty-room, iteration 2 by both in
    # paper-room (the scenario each runner's env reported when its episodes were collected).
    assert trainer.runner_log == [{1: "empty-room", 2: "empty-room"},
                                  {1: "paper-room", 2: "paper-room"}]
    now = trainer.env_runner_scenarios()
    assert {i: s for i, s in now.items() if i > 0} == {1: "paper-room", 2: "paper-room"}


def test_bundle_gives_rllib_greedy_actions(run):
    trainer, result = run
    import torch

    policy = Policy.load(result["bundle"])
    spec = policy.spec.observation
    rng = np.random.default_rng(0)
    obs = rng.uniform(spec.low(), spec.high(), size=(2000, spec.size())).astype(np.float32)

    def greedy(runner):
        mod = runner.module
        with torch.no_grad():
            out = mod.forward_inference({"obs": torch.from_numpy(obs)})
            dist = mod.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
            return dist.to_deterministic().sample().numpy()

    per_runner = trainer.algo.env_runner_group.foreach_env_runner(greedy,
                                                                  local_env_runner=False)
    assert len(per_runner) == 2
    for actions in per_runner:
        np.testing.assert_array_equal(policy.act(obs), actions)
    assert len(np.unique(per_runner[0])) > 1  # not a degenerate constant policy


def test_bundle_spec_records_rllib(run):
    _, result = run
    spec = json.loads(open(f"{result['bundle']}/spec.json").read())
    t = spec["training"]
    assert t["backend"] == "rllib" and t["num_env_runners"] == 2 and t["iterations"] == 2
    assert t["command"].startswith("uavnav train --backend rllib --preset fast")
    assert spec["network"]["hidden_sizes"] == [128, 128]
    assert spec["lidar"] == {"num_beams": 36, "max_range_m": 10.0}
