"""Trainer: learnability within a step budget, presets, KL adaptation, resume, bundles."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest

from autonomy.actions import ActionTable
from autonomy.observation import ObservationSpec
from autonomy.policy import RUNTIME_OBSERVATIONS, Policy, PolicyBundleError
from training.bundled import bundled_path
from training.curriculum import Curriculum, Stage
from training.trainer import TrainConfig, Trainer

warnings.filterwarnings("ignore", message=".*mini-batch size.*")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """A short `fast` run on the easy room: 30 iterations of 8,192 steps (245,760 steps)."""
    out = tmp_path_factory.mktemp("fast")
    cur = Curriculum((Stage("easy", "empty-room", iterations=30),))
    trainer = Trainer(TrainConfig(preset="fast", seed=0, out_dir=str(out), curriculum=cur,
                                  progress=False, tensorboard=False, checkpoint_every=100))
    result = trainer.run()
    return trainer, result


def test_learnability_fast_preset_on_empty_room(learned):
    trainer, result = learned
    rows = _rows(trainer.metrics_csv)
    assert len(rows) == 30 and result["finished"]
    first, last = float(rows[0]["goal_rate"]), float(rows[-1]["goal_rate_ma5"])
    assert first < 0.2  # an untrained policy mostly crashes
    assert last >= 0.8, f"goal-rate moving average only {last:.2f} after 245,760 steps"


def test_metrics_csv_has_every_column(learned):
    trainer, _ = learned
    row = _rows(trainer.metrics_csv)[-1]
    for key in ("goal_rate", "collision_rate", "timeout_rate", "mean_return",
                "mean_episode_length", "goal_rate_ma5", "steps_per_s"):
        assert key in row and np.isfinite(float(row[key]))
    rates = [float(row[k]) for k in ("goal_rate", "collision_rate", "timeout_rate")]
    assert sum(rates) == pytest.approx(1.0)


def test_bundle_round_trip_gives_the_models_actions(learned):
    trainer, result = learned
    from stable_baselines3 import PPO

    model = PPO.load(trainer.ckpt / "model.zip", device="cpu")
    policy = Policy.load(result["bundle"])
    torch_policy = Policy.load(result["bundle"], backend="torch")
    spec = policy.spec.observation
    rng = np.random.default_rng(0)
    obs = rng.uniform(spec.low(), spec.high(), size=(2000, spec.size())).astype(np.float32)
    sb3_actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(policy.act(obs), sb3_actions)
    np.testing.assert_array_equal(torch_policy.act(obs), sb3_actions)
    assert policy.act(obs[0]) == sb3_actions[0]


def test_bundle_spec_records_training(learned):
    _, result = learned
    spec = json.loads(open(f"{result['bundle']}/spec.json").read())
    assert spec["decision_period_s"] == 0.5
    assert spec["training"]["preset"] == "fast" and spec["training"]["seed"] == 0
    assert spec["training"]["command"].startswith("uavnav train --preset fast")
    assert spec["lidar"] == {"num_beams": 36, "max_range_m": 10.0, "rays_per_beam": 1}


def test_mismatching_bundle_is_refused(learned, tmp_path):
    _, result = learned
    import shutil

    b = tmp_path / "b"
    shutil.copytree(result["bundle"], b)
    with pytest.raises(PolicyBundleError, match="num_beams"):
        Policy.load(b, expect_observation=ObservationSpec(num_beams=72))
    # the runtime builds versions 1 and 2: a version-1 bundle matches one of them, and a
    # mismatch is named against the bundle's own version
    Policy.load(b, expect_observation=RUNTIME_OBSERVATIONS)
    with pytest.raises(PolicyBundleError, match="num_beams differs: 36 vs expected 72"):
        Policy.load(b, expect_observation=(ObservationSpec(num_beams=72),
                                           ObservationSpec(num_beams=72, version=2)))
    assert Policy.load(bundled_path("holonomic"),
                       expect_observation=RUNTIME_OBSERVATIONS).spec.observation.version == 1
    with pytest.raises(PolicyBundleError, match="action table"):
        Policy.load(b, expect_actions=ActionTable(speeds_m_s=(2.0, 1.0, 0.0)))
    with pytest.raises(PolicyBundleError, match="decision period"):
        Policy.load(b, expect_decision_period_s=0.25)
    w = b / "weights.npz"
    w.write_bytes(w.read_bytes()[:-10])
    with pytest.raises(PolicyBundleError, match="checksum"):
        Policy.load(b)
    with pytest.raises(PolicyBundleError, match="no spec.json"):
        Policy.load(tmp_path)


def test_resume_continues_the_run(tmp_path):
    cur = Curriculum((Stage("a", "empty-room", iterations=2), Stage("b", "paper-room", iterations=2)))
    cfg = dict(preset="fast", out_dir=str(tmp_path), curriculum=cur, progress=False,
               tensorboard=False, checkpoint_every=1)
    first = Trainer(TrainConfig(max_iterations=3, **cfg)).run()
    assert first["iterations"] == 3 and not first["finished"]
    second = Trainer(TrainConfig(**cfg)).run()
    assert second["iterations"] == 4 and second["finished"]
    rows = _rows(tmp_path / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    assert [r["scenario"] for r in rows] == ["empty-room", "empty-room", "paper-room", "paper-room"]


def test_paper_preset_maps_the_rllib_setup(tmp_path):
    trainer = Trainer(TrainConfig(preset="paper", out_dir=str(tmp_path), progress=False))
    p = trainer.preset.ppo
    assert p.batch_steps == 10_000
    assert (p.learning_rate, p.gae_lambda, p.kl_coeff, p.kl_target) == (5e-5, 1.0, 0.2, 0.01)
    assert (p.clip_range, p.vf_clip, p.n_epochs, p.minibatch_size) == (0.3, 10.0, 30, 128)
    assert p.hidden_sizes == (256, 256) and p.ent_coef == 0.0
    assert trainer.preset.curriculum.fixed_iterations == 300
    from training.envs.sb3_vec import IndoorNavVecEnv

    env = IndoorNavVecEnv(trainer._env_config("empty-room"), p.num_envs, seed=0)
    model = trainer._make_model(env)
    arch = model.policy.net_arch
    assert arch == {"pi": [256, 256], "vf": [256, 256]}
    assert model.n_steps * model.n_envs == 10_000 and model.batch_size == 128


def test_kl_coefficient_adapts_like_rllib(tmp_path):
    from training.envs.sb3_vec import IndoorNavVecEnv
    from training.ppo_kl import KLPenaltyPPO

    env = IndoorNavVecEnv(num_envs=8, seed=0)

    def coeff_after(lr):
        m = KLPenaltyPPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=10,
                         learning_rate=lr, kl_coeff=0.2, kl_target=0.01, seed=0, device="cpu")
        m.learn(512)
        return m.kl_coeff, m.last_train_stats["kl"]

    big_coeff, big_kl = coeff_after(3e-2)  # large steps: KL far above target
    small_coeff, small_kl = coeff_after(1e-7)  # tiny steps: KL far below target
    assert big_kl > 0.02 and big_coeff == pytest.approx(0.3)
    assert small_kl < 0.005 and small_coeff == pytest.approx(0.1)


def test_same_seed_same_training(tmp_path):
    cur = Curriculum((Stage("a", "paper-room", iterations=3),))
    runs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        Trainer(TrainConfig(preset="fast", seed=3, out_dir=str(out), curriculum=cur,
                            progress=False, tensorboard=False)).run()
        runs.append([(r["episodes"], r["goal_rate"], r["mean_return"])
                     for r in _rows(out / "metrics.csv")])
        runs[-1].append(np.load(out / "bundle" / "weights.npz")["pi.0.weight"].sum())
    assert runs[0] == runs[1]


def test_run_summary_and_reproduction_table(learned, capsys):
    from training.cli import main
    from training.summary import write_run_summary

    trainer, result = learned
    summary = write_run_summary(trainer, result, eval_episodes=20)
    final = summary["final"]
    assert final["paper_room"]["episodes"] == 20 and final["unseen_procedural"]["episodes"] == 20
    assert (trainer.out / "goal_rate.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["report", str(trainer.out)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert len(table) == 3 and "| fast | 2 | 0 |" in table[2]
    assert f"{100 * final['paper_room']['goal_rate']:.1f} %" in table[2]


def test_a_stage_with_the_shield_in_the_loop_counts_its_interventions(tmp_path):
    cur = Curriculum((Stage("a", "paper-room", iterations=1),
                      Stage("b", "paper-room", iterations=1, shield=True)))
    result = Trainer(TrainConfig(preset="fast", seed=2, out_dir=str(tmp_path), curriculum=cur,
                                 progress=False, tensorboard=False, eval_episodes=0)).run()
    assert result["finished"]
    rows = _rows(tmp_path / "metrics.csv")
    assert rows[0]["shield_interventions_per_step"] == ""  # no shield in stage a
    # an untrained policy flies into paper-room's obstacles: the shield stops it, so stage
    # b's rollouts end in no collision
    assert float(rows[1]["shield_interventions_per_step"]) > 0.0
    assert float(rows[1]["collision_rate"]) == 0.0 < float(rows[0]["collision_rate"])
    spec = json.loads((tmp_path / "bundle" / "spec.json").read_text())
    assert [s["shield"] for s in spec["curriculum"]["stages"]] == [False, True]


def test_the_velocity_preset_trains_a_version_2_bundle_the_runtime_and_eval_take(tmp_path):
    cur = Curriculum((Stage("a", "empty-room", iterations=1),))
    result = Trainer(TrainConfig(preset="holonomic-velocity", seed=1, out_dir=str(tmp_path),
                                 curriculum=cur, progress=False, tensorboard=False,
                                 eval_episodes=0)).run()
    policy = Policy.load(result["bundle"], expect_observation=RUNTIME_OBSERVATIONS)
    assert policy.spec.observation.version == 2 and policy.spec.observation.size() == 40
    from training.envs.config import NavEnvConfig
    from training.evaluate import evaluate

    res = evaluate(policy, NavEnvConfig(scenario="empty-room", max_episode_steps=20),
                   episodes=4, num_envs=4)
    assert res.episodes == 4
