"""Reward models 1 and 2 against hand-computed values at the edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from training.rewards import TERMS, RewardConfig, compute_rewards, heading_term

DEG = math.pi / 180.0


def _one(cfg, *, prev=10.0, now=10.0, h=0.0, v=0.0, goal=False, col=False):
    total, terms = compute_rewards(
        cfg, prev_distance_m=np.array([prev]), distance_m=np.array([now]),
        heading_rad=np.array([h]), speed_m_s=np.array([v]),
        reached_goal=np.array([goal]), collided=np.array([col]),
    )
    return float(total[0]), {k: float(t[0]) for k, t in terms.items()}


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("v", [0.0, 0.5, 1.0])
def test_aligned_band_pays_five_v(model, v):
    cfg = RewardConfig(model=model)
    for h in (0.0, 19.999 * DEG, -19.999 * DEG):
        assert heading_term(np.array([h]), np.array([v]), cfg)[0] == pytest.approx(5.0 * v)


@pytest.mark.parametrize(("model", "k"), [(1, 1.0), (2, 3.0)])
@pytest.mark.parametrize("v", [0.0, 0.5, 1.0])
def test_penalty_at_20_and_180_degrees(model, k, v):
    cfg = RewardConfig(model=model)
    # At exactly 20 deg the penalty branch applies: (45/17)(1/9 - 1/18) = 0.147...
    at20 = heading_term(np.array([20.0 * DEG]), np.array([v]), cfg)[0]
    assert at20 == pytest.approx(-(45 / 17) * (1 / 18) * (1 + k * v))
    assert (45 / 17) * (1 / 18) == pytest.approx(0.147, abs=1e-3)
    # At 180 deg: (45/17)(1 - 1/18) = 2.5.
    at180 = heading_term(np.array([math.pi]), np.array([v]), cfg)[0]
    assert at180 == pytest.approx(-2.5 * (1 + k * v))
    assert heading_term(np.array([-math.pi]), np.array([v]), cfg)[0] == pytest.approx(at180)


def test_model_2_penalises_speed_away_harder():
    h, v = np.array([90 * DEG]), np.array([1.0])
    m1 = heading_term(h, v, RewardConfig(model=1))[0]
    m2 = heading_term(h, v, RewardConfig(model=2))[0]
    base = (45 / 17) * (0.5 - 1 / 18)
    assert m1 == pytest.approx(-base * 2.0)
    assert m2 == pytest.approx(-base * 4.0)


def test_terms_goal_collision_time_and_progress():
    cfg = RewardConfig(model=1)
    total, t = _one(cfg, prev=5.0, now=4.5, h=0.0, v=1.0, goal=True)
    assert t == {"terminal": 2000.0, "time": -1.0, "progress_distance": pytest.approx(20.0),
                 "progress_heading": 5.0}
    assert total == pytest.approx(2000 - 1 + 20 + 5)
    total, t = _one(cfg, prev=5.0, now=5.5, h=math.pi, v=0.5, col=True)
    assert t["terminal"] == -500.0
    assert t["progress_distance"] == pytest.approx(-20.0)
    assert total == pytest.approx(-500 - 1 - 20 - 2.5 * 1.5)
    # goal and collision in one step: a collision
    _, t = _one(cfg, goal=True, col=True)
    assert t["terminal"] == -500.0
    assert set(t) == set(TERMS)


def test_batched_matches_scalar():
    rng = np.random.default_rng(0)
    n = 50
    args = dict(prev_distance_m=rng.uniform(0, 30, n), distance_m=rng.uniform(0, 30, n),
                heading_rad=rng.uniform(-math.pi, math.pi, n),
                speed_m_s=rng.choice([0.0, 0.5, 1.0], n), reached_goal=rng.random(n) < 0.1,
                collided=rng.random(n) < 0.1)
    cfg = RewardConfig(model=2)
    total, _ = compute_rewards(cfg, **args)
    for i in range(n):
        t_i, _ = _one(cfg, prev=args["prev_distance_m"][i], now=args["distance_m"][i],
                      h=args["heading_rad"][i], v=args["speed_m_s"][i],
                      goal=args["reached_goal"][i], col=args["collided"][i])
        assert total[i] == pytest.approx(t_i)


def test_bad_model_rejected():
    with pytest.raises(ValueError, match="1 or 2"):
        RewardConfig(model=3)
