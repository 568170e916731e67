"""Gymnasium adapters: a single-vehicle ``Env`` and a native batched ``VectorEnv``.

Both run on :class:`training.envs.core.BatchedNavSim`. The vector env uses same-step
autoreset (``metadata["autoreset_mode"] = SAME_STEP``): a finished slot is reset inside
``step``; its last observation is ``info["final_obs"][i]`` and its info
``info["final_info"]``.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim, slot_info
from training.envs.spaces import make_spaces

_CONFIG_KEYS = {f.name for f in fields(NavEnvConfig)}


def _config(kwargs: dict[str, Any]) -> NavEnvConfig:
    if "config" in kwargs:
        cfg = kwargs.pop("config")
        if kwargs:
            raise TypeError(f"pass either config= or keyword settings, not both: {sorted(kwargs)}")
        return cfg
    unknown = set(kwargs) - _CONFIG_KEYS
    if unknown:
        raise TypeError(f"unknown IndoorNav settings {sorted(unknown)}; known: {sorted(_CONFIG_KEYS)}")
    return NavEnvConfig(**kwargs)


class IndoorNavEnv(gym.Env):
    """One vehicle flying the paper's task. Keyword settings are :class:`NavEnvConfig` fields."""

    metadata = {"render_modes": []}

    def __init__(self, **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        self.config = _config(kwargs)
        self.sim = BatchedNavSim(self.config, 1)
        self.observation_space, self.action_space = make_spaces(self.sim)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.rng = self.np_random
        for _, _, phys in self.sim.groups:
            phys.rng = self.np_random
        self.sim.reset_slots(np.array([0]))
        info = {"start_ne_m": self.sim.start_ne_m[0].copy(), "goal_ne_m": self.sim.goal_ne_m[0].copy()}
        return self.sim.observe()[0], info

    def step(self, action):
        out = self.sim.step(np.array([int(action)]))
        straight = float(np.hypot(*(self.sim.start_ne_m[0] - self.sim.goal_ne_m[0])))
        info = slot_info(out, 0, float(self.sim.path_length_m[0]), straight)
        return (out.obs[0], float(out.reward[0]), bool(out.terminated[0]),
                bool(out.truncated[0]), info)


class IndoorNavVectorEnv(VectorEnv):
    """N vehicles in one batched simulation (gymnasium vector API, same-step autoreset)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 16, **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        self.config = _config(kwargs)
        self.num_envs = int(num_envs)
        self.sim = BatchedNavSim(self.config, self.num_envs)
        self.single_observation_space, self.single_action_space = make_spaces(self.sim)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        self.sim.rng = self.np_random
        for _, _, phys in self.sim.groups:
            phys.rng = self.np_random
        self.sim.reset_slots(np.arange(self.num_envs))
        return self.sim.observe(), {}

    def step(self, actions):
        sim = self.sim
        out = sim.step(np.asarray(actions))
        done = out.terminated | out.truncated
        straight = np.hypot(*(sim.start_ne_m - sim.goal_ne_m).T)
        infos: dict[str, Any] = {}
        for i in range(self.num_envs):
            infos = self._add_info(infos, slot_info(out, i, float(sim.path_length_m[i]),
                                                    float(straight[i])), i)
        obs = out.obs
        ended = np.flatnonzero(done)
        if ended.size:
            final_obs = np.empty(self.num_envs, dtype=object)
            final_info = {}
            for i in ended:
                final_obs[i] = obs[i].copy()
                final_info = self._add_info(
                    final_info, slot_info(out, i, float(sim.path_length_m[i]),
                                          float(straight[i])), i)
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done.copy()
            infos["final_info"] = final_info
            infos["_final_info"] = done.copy()
            sim.reset_slots(ended)
            obs = obs.copy()
            obs[ended] = sim.observe()[ended]
        return obs, out.reward.copy(), out.terminated.copy(), out.truncated.copy(), infos
