"""The study's two reward models, term by term, vectorised over a batch of vehicles.

Per step the reward is the sum of four terms (paper.md, "Reward models"):

- ``terminal``: +2000 when the goal is reached, -500 on a collision, else 0. A timeout is a
  truncation, not a failure: it gets no terminal term.
- ``time``: -1 every step.
- ``progress_distance``: 40 x (distance before the step - distance after), metres; positive
  when closing in.
- ``progress_heading`` with ``v`` the commanded forward speed (m/s) of the action taken and
  ``h`` the heading to the goal after the step (rad, ``wrap(bearing - yaw)``):
  ``+5 v`` if ``|h| < 20 deg``, otherwise ``-(45/17)(|h|/pi - 1/18)(1 + k v)`` with
  ``k = 1`` (reward model 1) or ``k = 3`` (reward model 2).

Choices the study leaves open (documented in docs/training.md): ``v`` is the action's
commanded speed, not the measured one, and ``h`` is measured after the step, when the
action's effect is visible.

A multicopter action flies sideways and backwards too (:class:`autonomy.actions.HolonomicActions`):
then ``v`` is the commanded horizontal speed and ``h`` the heading of the commanded velocity
to the goal (:func:`velocity_heading`; the body's heading when hovering). For the paper's
forward-only table both are exactly the study's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TERMS = ("terminal", "time", "progress_distance", "progress_heading")


@dataclass(frozen=True)
class RewardConfig:
    """Reward model parameters. The defaults are the paper's numbers."""

    model: int = 2
    goal_reward: float = 2000.0
    collision_reward: float = -500.0
    time_penalty: float = -1.0
    distance_gain: float = 40.0
    heading_band_rad: float = math.radians(20.0)
    heading_gain: float = 5.0
    heading_penalty_gain: float = 45.0 / 17.0
    heading_penalty_offset: float = 1.0 / 18.0

    def __post_init__(self) -> None:
        if self.model not in (1, 2):
            raise ValueError(f"reward model must be 1 or 2, got {self.model!r}")

    @property
    def speed_factor(self) -> float:
        """``k`` in ``(1 + k v)``: 1 for reward model 1, 3 for reward model 2."""
        return 1.0 if self.model == 1 else 3.0

    def to_json(self) -> dict:
        return {"model": self.model}


def heading_term(heading_rad: np.ndarray, speed_m_s: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """Progress-heading term for each vehicle (see module docstring)."""
    h = np.abs(np.asarray(heading_rad, dtype=np.float64))
    v = np.asarray(speed_m_s, dtype=np.float64)
    aligned = cfg.heading_gain * v
    away = -cfg.heading_penalty_gain * (h / math.pi - cfg.heading_penalty_offset) * (
        1.0 + cfg.speed_factor * v
    )
    return np.where(h < cfg.heading_band_rad, aligned, away)


def velocity_heading(heading_rad: np.ndarray, forward_m_s: np.ndarray, right_m_s: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(speed m/s, heading of the velocity to the goal rad in [-pi, pi]) from the body's
    heading to the goal (rad, + = goal to the right) and a body FRD velocity setpoint: the
    velocity's bearing in the body frame is subtracted; a hover keeps the body's heading."""
    f = np.asarray(forward_m_s, dtype=np.float64)
    r = np.asarray(right_m_s, dtype=np.float64)
    speed = np.hypot(f, r)
    bearing = np.where(speed > 0.0, np.arctan2(r, f), 0.0)
    h = np.asarray(heading_rad, dtype=np.float64) - bearing
    return speed, np.mod(h + math.pi, 2.0 * math.pi) - math.pi


def compute_rewards(
    cfg: RewardConfig,
    *,
    prev_distance_m: np.ndarray,
    distance_m: np.ndarray,
    heading_rad: np.ndarray,
    speed_m_s: np.ndarray,
    reached_goal: np.ndarray,
    collided: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Total reward (N,) and each term (N,) by name (keys in :data:`TERMS`).

    A vehicle that reached the goal and collided in the same step counts as collided.
    """
    collided = np.asarray(collided, dtype=bool)
    goal = np.asarray(reached_goal, dtype=bool) & ~collided
    terminal = np.where(goal, cfg.goal_reward, 0.0) + np.where(collided, cfg.collision_reward, 0.0)
    terms = {
        "terminal": terminal,
        "time": np.full(terminal.shape, cfg.time_penalty),
        "progress_distance": cfg.distance_gain
        * (np.asarray(prev_distance_m, dtype=np.float64) - np.asarray(distance_m, dtype=np.float64)),
        "progress_heading": heading_term(heading_rad, speed_m_s, cfg),
    }
    total = terms["terminal"] + terms["time"] + terms["progress_distance"] + terms["progress_heading"]
    return total, terms
