"""Stable-Baselines3 VecEnv directly on the batched simulation (no DummyVecEnv of N envs).

SB3 semantics: ``reset() -> obs``; ``step_wait() -> obs, rewards, dones, infos`` where a
finished slot is reset at once, its last observation is in
``infos[i]["terminal_observation"]`` and a time-limit end has
``infos[i]["TimeLimit.truncated"] = True`` so PPO bootstraps it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim, slot_info
from training.envs.spaces import make_spaces


class IndoorNavVecEnv(VecEnv):
    def __init__(self, config: NavEnvConfig = NavEnvConfig(), num_envs: int = 64,
                 seed: int | None = None) -> None:
        self.sim = BatchedNavSim(config, num_envs)
        obs_space, act_space = make_spaces(self.sim)
        super().__init__(num_envs, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._seed = seed
        self.sim.seed(seed)
        self._guard = None
        self._set_guard()

    def _set_guard(self) -> None:
        """The shield in the loop when the config asks for it (seeded from the env's seed)."""
        if self.sim.config.shield and self._guard is None:
            from autonomy.safety import SafetyConfig
            from training.envs.fast_shield import FastShield

            self._guard = FastShield(SafetyConfig(), self.sim, seed=self._seed or 0,
                                     log_interventions=False)
        elif not self.sim.config.shield:
            self._guard = None

    @property
    def config(self) -> NavEnvConfig:
        return self.sim.config

    def set_scenario(self, spec: str, subgoals: str | None = None,
                     shield: bool | None = None) -> None:
        """Switch rooms (curriculum stage) and, when given, the subgoal mode and the shield
        in the loop; the next ``reset`` starts episodes there."""
        self.sim.set_scenario(spec, subgoals, shield)
        self._set_guard()

    @property
    def interventions(self) -> dict[str, int]:
        """The shield's interventions so far, by name (none without the shield)."""
        return {} if self._guard is None else self._guard.counts

    def reset(self) -> np.ndarray:
        if self._seed is not None:
            self.sim.seed(self._seed)
            self._seed = None
        self.sim.reset_slots(np.arange(self.num_envs))
        if self._guard is not None:
            self._guard.forget(np.arange(self.num_envs))
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self.sim.observe()

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        self._seed = seed
        return [seed] * self.num_envs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        sim = self.sim
        if self._guard is not None:
            acts, setpoints, _ = self._guard.filter(self._actions,
                                                    np.ones(self.num_envs, dtype=bool))
            out = sim.step(acts, setpoints)
        else:
            out = sim.step(self._actions)
        self._actions = None
        done = out.terminated | out.truncated
        obs = out.obs
        infos: list[dict[str, Any]] = []
        ended = np.flatnonzero(done)
        straight = np.hypot(*(sim.start_ne_m - sim.goal_ne_m).T)
        for i in range(self.num_envs):
            infos.append(slot_info(out, i, float(sim.path_length_m[i]), float(straight[i])))
        if ended.size:
            for i in ended:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(out.truncated[i])
            sim.reset_slots(ended)
            if self._guard is not None:
                self._guard.forget(ended)
            obs = obs.copy()
            obs[ended] = sim.observe()[ended]
        return obs, out.reward, done, infos

    def close(self) -> None:
        pass

    # --- SB3 attribute plumbing (one simulation, so every index shares it)
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self, attr_name) if attr_name != "render_mode" else None
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        result = getattr(self, method_name)(*args, **kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def __getstate__(self):
        return self.__dict__.copy()

    def __setstate__(self, state):
        self.__dict__.update(state)


def iter_infos(infos: Iterable[dict]) -> Iterable[dict]:
    """The finished-episode infos of one step."""
    return (i for i in infos if "reason" in i)
