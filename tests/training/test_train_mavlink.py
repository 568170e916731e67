"""`uavnav train --mode mavlink`: PPO in the loop on K = 2 real simulators over loopback UDP.

Short runs (16 steps per vehicle per iteration): they check the plumbing (bundle, metrics,
checkpoint / resume, Ctrl-C, a killed simulator), not learning.
"""

from __future__ import annotations

import csv
import json
import logging
import threading
import time
import warnings

import numpy as np
import pytest

from autonomy.policy import Policy, probe_observations
from training.bundled import default_bundle_path
from training.cli import main
from training.curriculum import Curriculum, Stage
from training.envs.sb3_vec import IndoorNavVecEnv
from training.trainer import METRIC_FIELDS, TrainConfig
from training.trainer_mavlink import MAVLINK_FIELDS, MavlinkTrainer, MavlinkTrainSettings

pytestmark = pytest.mark.timeout(120)
warnings.filterwarnings("ignore", message=".*mini-batch size.*")

N_STEPS = 16
SPEED = 10.0  # a machine short of CPU keeps up with two simulators at 10 more often than at 20
ROOM = Curriculum((Stage("loop", "paper-room", iterations=10),))


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _config(out, max_iterations) -> TrainConfig:
    return TrainConfig(preset="fast", seed=3, out_dir=str(out), max_iterations=max_iterations,
                       curriculum=ROOM, progress=False, tensorboard=False)


def _settings(**kw) -> MavlinkTrainSettings:
    return MavlinkTrainSettings(**{"instances": 2, "n_steps": N_STEPS, "speed_factor": SPEED,
                                   "init_bundle": str(default_bundle_path()), **kw})


class _InterruptAfter(MavlinkTrainer):
    """Ctrl-C (KeyboardInterrupt in the main thread) once the env has flown ``steps``: raised
    by the env's step_wait in the main thread, so the step it lands in does not depend on
    how a loaded machine schedules a watcher thread."""

    def __init__(self, *a, steps: int, **kw) -> None:
        super().__init__(*a, **kw)
        self.interrupt_steps = steps

    def _make_env(self, scenario, seed):
        base, env = super()._make_env(scenario, seed)
        step_wait = base.step_wait

        def interrupted_step_wait():
            out = step_wait()
            if base.steps >= self.interrupt_steps:
                raise KeyboardInterrupt
            return out

        base.step_wait = interrupted_step_wait
        return base, env


def test_interrupted_run_resumes_and_writes_bundle_and_metrics(tmp_path):
    out = tmp_path / "run"
    # Ctrl-C in the second iteration's rollout: the checkpoint holds iteration 1
    first = _InterruptAfter(_config(out, 3), _settings(), steps=2 * N_STEPS * 1 + 6)
    with pytest.raises(KeyboardInterrupt):
        first.run()
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    assert state["iteration"] == 1 and state["mode"] == "mavlink"
    assert len(_rows(out / "metrics.csv")) == 1
    # the same command again resumes there and goes on to iteration 2
    result = MavlinkTrainer(_config(out, 2), _settings()).run()
    assert result["iterations"] == 2
    rows = _rows(out / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert list(rows[0]) == METRIC_FIELDS + MAVLINK_FIELDS
    for r in rows:
        assert int(r["steps"]) == int(r["iteration"]) * 2 * N_STEPS
        assert float(r["env_steps_per_s"]) > 0
        assert 0.0 <= float(r["late_step_rate"]) <= 1.0
        assert int(r["restarts"]) >= 0  # > 0 only where a loaded machine failed a reset
    policy = Policy.load(result["bundle"])  # a bundle the runtime loads
    spec = json.loads((out / "bundle" / "spec.json").read_text())
    assert spec["training"]["mode"] == "mavlink" and spec["training"]["instances"] == 2
    assert "--mode mavlink" in spec["training"]["command"]
    assert policy.spec.observation.num_beams == 36
    # a fast-mode run directory is not mistaken for this one, nor the other way round
    from training.trainer import Trainer

    with pytest.raises(ValueError, match="--mode mavlink"):
        Trainer(_config(out, 3)).run()


class _KillOne(MavlinkTrainer):
    """Kills instance 1's simulator (SIGKILL) once the env has flown ``steps``."""

    kill_at = 10

    def _make_env(self, scenario, seed):
        base, env = super()._make_env(scenario, seed)
        self.killed = []

        def watch():
            while base.steps < self.kill_at:
                time.sleep(0.01)
            proc = base.envs[1]._sim.proc
            proc.kill()
            self.killed.append(proc.pid)

        threading.Thread(target=watch, daemon=True).start()
        return base, env


def test_a_killed_simulator_is_restarted_and_the_run_finishes(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="uavnav.train")
    trainer = _KillOne(_config(tmp_path / "run", 2), _settings())
    result = trainer.run()
    assert trainer.killed, "the simulator was not killed"
    assert result["iterations"] == 2
    rows = _rows(trainer.metrics_csv)
    restarts = [r for r in caplog.records if "restarting it" in r.getMessage()]
    # one restart for the kill (a machine short of CPU can cost more: failed resets)
    assert sum(int(r["restarts"]) for r in rows) == len(restarts) >= 1
    assert any(f"simulator pid {trainer.killed[0]}" in r.getMessage() for r in restarts)
    assert "back up" in caplog.text
    Policy.load(result["bundle"])


def test_init_loads_the_bundles_networks():
    """--init: the model's greedy actions and values are the bundle's (no simulator)."""
    trainer = MavlinkTrainer(_config("unused", 1), _settings())
    env = IndoorNavVecEnv(trainer._env_config("paper-room"), 2, seed=0)
    model = trainer._make_model(env)
    bundle = Policy.load(default_bundle_path())
    obs = probe_observations(bundle.spec.observation, 200, seed=1)
    import torch

    with torch.no_grad():
        t = torch.as_tensor(obs)
        logits = model.policy.get_distribution(t).distribution.logits
        values = model.policy.predict_values(t).numpy()[:, 0]
    assert np.array_equal(logits.argmax(1).numpy(), bundle.logits(obs).argmax(1))
    with np.load(default_bundle_path() / "weights.npz") as z:
        h = np.tanh(obs @ z["vf.0.weight"].T + z["vf.0.bias"])
        h = np.tanh(h @ z["vf.1.weight"].T + z["vf.1.bias"])
        want = (h @ z["vf.2.weight"].T + z["vf.2.bias"])[:, 0]
    assert np.allclose(values, want, atol=1e-4)


@pytest.mark.parametrize("argv, message", [
    (["--mode", "mavlink", "--instances", "3", "--connect", "udpin://0.0.0.0:14540",
      "udpin://0.0.0.0:14541"], "2 URLs for --instances 3"),
    (["--mode", "mavlink", "--init", "default", "--preset", "paper"],
     "preset 'paper' trains [256, 256]"),
    (["--mode", "mavlink", "--init", "no-such-bundle"], "no spec.json"),
    (["--mode", "mavlink", "--connect", "tcp://nowhere"], "tcp"),
    (["--instances", "2"], "need --mode mavlink"),
    (["--scenario", "paper-room"], "need --mode mavlink"),
    (["--mode", "mavlink", "--scenario", "no-such-room"], "no-such-room"),
    (["--mode", "mavlink", "--backend", "rllib"], "Stable-Baselines3"),
])
def test_cli_refuses_bad_arguments_before_starting_anything(tmp_path, capsys, argv, message):
    code = main(["train", "--out", str(tmp_path / "run"), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert not (tmp_path / "run").exists()
