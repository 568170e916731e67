"""Gymnasium spaces of the navigation task, from the runtime's observation spec."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def make_spaces(sim) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    spec = sim.obs_spec
    obs = gym.spaces.Box(low=spec.low().astype(np.float32), high=spec.high().astype(np.float32),
                         dtype=np.float32)
    return obs, gym.spaces.Discrete(sim.actions.num_actions)
