"""`uavnav eval --mcap DIR`: the first episodes of a fast evaluation as MCAP recordings."""

from __future__ import annotations

from collections import Counter

import numpy as np

from autonomy.navigation import NavigatorConfig
from autonomy.policy import Policy
from autonomy.safety import SafetyConfig
from tests.autonomy.recording.reading import read_mcap
from training.bundled import bundled_path
from training.envs.config import NavEnvConfig
from training.evaluate import evaluate


def test_the_first_episodes_are_recorded_with_their_outcome(tmp_path, capsys):
    policy = Policy.load(bundled_path("holonomic"))
    res = evaluate(policy, NavEnvConfig(scenario="door:1", max_episode_steps=300), episodes=4,
                   seed=0, num_envs=4, shield=SafetyConfig(decision_period_s=0.5),
                   planner=NavigatorConfig(), record_dir=tmp_path, record_episodes=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode-0.mcap", "episode-1.mcap"]
    for k in range(2):
        schemas, msgs = read_mcap(tmp_path / f"episode-{k}.mcap")
        count = Counter(t for t, _, _ in msgs)
        steps = count["/setpoint"]
        assert steps > 5 and count["/tf"] == count["/scan"] == count["/plan"] == steps
        assert count["/layout"] >= 1 and count["/map"] >= steps // 2 - 1
        events = [d.message for t, _, d in msgs if t == "/events"]
        assert events[0].startswith(f"episode {k} in door:1")
        assert events[-1].split(": ")[1] in ("goal", "collision", "timeout", "unreachable")
        # the poses are the simulation's: consecutive decisions at most 2 m/s x 0.5 s apart
        tf = [d.transforms[1].translation for t, _, d in msgs if t == "/tf"]
        p = np.array([[v.x, v.y] for v in tf])
        assert (np.hypot(*np.diff(p, axis=0).T) <= 1.05 + 1e-9).all()
        assert schemas["/map"] == "foxglove.Grid"
    assert res.episodes == 4
