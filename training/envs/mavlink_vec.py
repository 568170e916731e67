"""Stable-Baselines3 VecEnv over K in-the-loop vehicles, stepped concurrently on one event loop.

Each slot is a :class:`training.envs.mavlink_env.MavlinkNavEnv` flying its own
``uavnav sim --sim-control`` (started on free ports, or one of ``urls``) in lockstep
(``pause_between_steps``: a step flies exactly one decision period, then the vehicle freezes,
so PPO may take as long as it likes between steps and during its update). All K links live
on one asyncio loop in one background thread: ``step_wait`` runs the K step coroutines with
``asyncio.gather`` (each slot that ends its episode resets inside its own coroutine, while
the others fly), so a vector step costs about one decision period of the slowest vehicle.

SB3 semantics as in :mod:`training.envs.sb3_vec`: a finished slot is reset at once, its last
observation is ``infos[i]["terminal_observation"]``, a time-limit end has
``infos[i]["TimeLimit.truncated"] = True``.

What a real link does, and what the env does about it:

* a step whose vehicle did not answer (no ack of the lockstep run after the link's resends,
  or the vehicle clock did not reach the step's end within ``step_timeout_s``) is *lost*:
  the slot's episode ends truncated (``TimeLimit.truncated``, reward 0, the terminal
  observation the one before the step, so PPO bootstraps from the value there rather than
  reward a step nobody saw), ``info["lost_step"]`` says why, and the episode is not counted
  as an outcome (no ``reason``); ``lost_steps`` counts them;
* a step that took longer than ``late_step_wall_s`` wall seconds (a resent command), or, in
  free-running mode, started after its deadline, is *late*: counted in ``late_steps``; in
  lockstep its reward is exact (the vehicle waited);
* a slot whose simulator process exited, or whose reset after a lost step fails too, is
  restarted: the env is closed (its simulator stopped), a new simulator is started on new
  free ports (or the same URL reconnected) and the slot starts a new episode; each restart
  is logged on ``uavnav.train`` (WARNING) and counted in ``restarts``; more than
  ``max_restarts`` in one run raise :class:`InstanceFailure`.

Resources: the loop thread, the K envs and the simulators they started belong to this
object; ``close()`` releases them.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from training.envs.config import NavEnvConfig
from training.envs.mavlink_env import (
    LINK_FAILURES,
    MavlinkEnvConfig,
    MavlinkNavEnv,
    _LoopThread,
)

log = logging.getLogger("uavnav.train")


class InstanceFailure(RuntimeError):
    """A simulator instance could not be brought back (or failed too often)."""


@dataclass(frozen=True)
class MavlinkVecConfig:
    """K in-the-loop vehicles.

    instances: K. urls: connect to these running simulators (one per instance) instead of
      starting K; empty = start them (``training.simproc``, free ports).
    link: settings every slot shares (``url``, ``sim_seed`` and ``sim_log`` are set per
      slot: seed ``link.sim_seed + i``, log ``sim_log_dir/sim-I-R.log`` when given).
    late_step_wall_s: a step slower than this (wall s) counts as late; the link resends an
      unanswered command after 0.5 s, so the default catches every resent lockstep run.
    max_restarts: restarts allowed in one run, all instances together.
    """

    instances: int = 2
    urls: tuple[str, ...] = ()
    link: MavlinkEnvConfig = MavlinkEnvConfig(speed_factor=20.0, pause_between_steps=True)
    late_step_wall_s: float = 0.4
    max_restarts: int = 20
    sim_log_dir: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.instances, bool) or not isinstance(self.instances, int) \
                or self.instances < 1:
            raise ValueError(f"MavlinkVecConfig.instances must be an int >= 1, got "
                             f"{self.instances!r}")
        if self.urls and len(self.urls) != self.instances:
            raise ValueError(f"{len(self.urls)} simulator URLs for {self.instances} instances: "
                             "give one URL per instance, or none to start them")
        if len(set(self.urls)) != len(self.urls):
            raise ValueError("the simulator URLs must differ (one vehicle per instance)")
        if not self.link.pause_between_steps:
            raise ValueError("training in the loop needs pause_between_steps=True: the "
                             "vehicles must wait while PPO updates")
        if not (math.isfinite(self.late_step_wall_s) and self.late_step_wall_s > 0):
            raise ValueError("MavlinkVecConfig.late_step_wall_s must be > 0")


class MavlinkVecEnv(VecEnv):
    """K vehicles over MAVLink as one SB3 VecEnv (module docstring)."""

    def __init__(self, config: NavEnvConfig, vec: MavlinkVecConfig = MavlinkVecConfig(),
                 seed: int | None = None) -> None:
        self.config = config
        self.vec = vec
        self.steps = self.late_steps = self.lost_steps = self.restarts = 0
        self._starts = [0] * vec.instances  # simulators started per slot (log names)
        self._seed = seed
        self._base_seed = 0 if seed is None else int(seed)
        self._seeded = False
        self._loop = _LoopThread()
        self.envs: list[MavlinkNavEnv | None] = [None] * vec.instances
        self._actions: np.ndarray | None = None
        try:  # K simulators start side by side (each connect runs on the shared loop)
            with concurrent.futures.ThreadPoolExecutor(vec.instances) as pool:
                futures = [pool.submit(self._make_slot, i) for i in range(vec.instances)]
                concurrent.futures.wait(futures)
            for i, fut in enumerate(futures):
                if fut.exception() is None:
                    self.envs[i] = fut.result()
            for fut in futures:
                if fut.exception() is not None:
                    raise fut.exception()
        except BaseException:
            self.close()
            raise
        first = self.envs[0]
        assert first is not None
        super().__init__(vec.instances, first.observation_space, first.action_space)
        self.obs_spec = first.obs_spec
        self._last_obs = np.zeros((self.num_envs, *self.observation_space.shape), np.float32)

    # ------------------------------------------------------------------ slots
    def _slot_link(self, i: int) -> MavlinkEnvConfig:
        v = self.vec
        log_path = None
        if v.sim_log_dir is not None:
            log_path = f"{v.sim_log_dir}/sim-{i}-{self._starts[i]}.log"
        return replace(v.link, url=v.urls[i] if v.urls else None,
                       sim_seed=v.link.sim_seed + i, sim_log=log_path)

    def _make_slot(self, i: int) -> MavlinkNavEnv:
        link = self._slot_link(i)
        self._starts[i] += 1
        env = MavlinkNavEnv(self.config, link, loop_thread=self._loop)
        try:  # frozen until its first reset: a vehicle nobody flies costs no CPU
            self._loop.call(env._freeze(True), 10.0)
        except LINK_FAILURES as exc:
            log.warning("instance %d: could not freeze it after connecting: %s", i, exc)
        return env

    def describe(self, i: int) -> str:
        """Where slot ``i``'s vehicle is (URL, and the simulator's pid when started here)."""
        env = self.envs[i]
        if env is None:
            return f"instance {i} (down)"
        sim = env._sim
        where = sim.url if sim is not None else self.vec.urls[i]
        if sim is not None and sim.proc is not None:
            return f"instance {i} ({where}, simulator pid {sim.proc.pid})"
        return f"instance {i} ({where})"

    def _restart(self, i: int, why: str) -> None:
        """Close slot ``i`` and bring up a fresh vehicle there (new simulator on new ports,
        or the same URL again); raises InstanceFailure past ``max_restarts``."""
        self.restarts += 1
        if self.restarts > self.vec.max_restarts:
            raise InstanceFailure(f"{self.describe(i)}: {why}; {self.restarts - 1} restarts "
                                  f"in this run already (max_restarts {self.vec.max_restarts})")
        log.warning("%s: %s; restarting it (restart %d of this run)", self.describe(i), why,
                    self.restarts)
        old, self.envs[i] = self.envs[i], None
        if old is not None:
            old.close()
        last: BaseException | None = None
        for _attempt in range(3):
            try:
                env = self._make_slot(i)
                self.envs[i] = env
                log.warning("%s: back up", self.describe(i))
                return
            except LINK_FAILURES as exc:
                last = exc
                log.warning("instance %d: restart failed: %s", i, exc)
        raise InstanceFailure(f"instance {i} could not be restarted: {last}")

    def _seed_slot(self, i: int) -> None:
        """Seed slot ``i``'s episode draws: ``seed + i``, shifted by 1000 per restart."""
        env = self.envs[i]
        assert env is not None
        gym.Env.reset(env, seed=self._base_seed + i + 1000 * (self._starts[i] - 1))

    async def _a_reset_slot(self, i: int) -> tuple[np.ndarray, dict]:
        env = self.envs[i]
        assert env is not None
        room, a, b, yaw = env._draw_episode(None)
        t = await env._a_reset_retrying(room, a, b, yaw)
        return env._start_episode(room, a, b, t)

    def _reset_slot_sync(self, i: int) -> np.ndarray:
        """Reset slot ``i`` from this thread, restarting it while that fails."""
        while True:
            try:
                obs, _ = self._loop.call(self._a_reset_slot(i), self._reset_wait_s())
                return obs
            except LINK_FAILURES as exc:
                self._restart(i, f"reset failed: {exc}")
                self._seed_slot(i)

    def _reset_wait_s(self) -> float:
        return 3 * (self.vec.link.ready_timeout_s + 10.0) + 5.0

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """New episodes in every slot; the draws are seeded at the first reset and after
        ``seed()`` (slot ``i``: seed + i), later resets go on with the slots' generators."""
        if self._seed is not None or not self._seeded:
            if self._seed is not None:
                self._base_seed = int(self._seed)
            self._seed = None
            self._seeded = True
            for i in range(self.num_envs):
                self._seed_slot(i)

        async def all_slots():
            return await asyncio.gather(*(self._a_reset_slot(i) for i in range(self.num_envs)),
                                        return_exceptions=True)

        results = self._loop.call(all_slots(), self._reset_wait_s())
        for i, res in enumerate(results):
            if isinstance(res, BaseException):
                if not isinstance(res, LINK_FAILURES):
                    raise res
                self._restart(i, f"reset failed: {res}")
                self._seed_slot(i)
                self._last_obs[i] = self._reset_slot_sync(i)
            else:
                self._last_obs[i] = res[0]
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._last_obs.copy()

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    async def _a_slot_step(self, i: int, action: int) -> dict[str, Any]:
        """One slot's step (and its reset when the episode ended); failures are returned,
        not raised, so one dead vehicle does not cancel the others' steps."""
        env = self.envs[i]
        assert env is not None
        out: dict[str, Any] = {}
        sim = env._sim
        if sim is not None and not sim.running:
            out["failed"] = f"the simulator exited (status {sim.proc.returncode})"
            out["dead"] = True
            return out
        loop = asyncio.get_running_loop()
        fwd, right, rate = env.actions.to_frd(int(action))
        if env._hold:  # the env's planner has no route: hold, as MavlinkNavEnv.step does
            fwd, right, rate = 0.0, 0.0, 0.0
        t0 = loop.time()
        wait_s = env.link_config.step_timeout_s + 10.0
        try:
            res = await asyncio.wait_for(env._a_step(fwd, rate, right), wait_s)
        except TimeoutError:
            out["failed"] = f"no answer within {wait_s:.1f} wall s"
            return out
        except LINK_FAILURES as exc:
            out["failed"] = str(exc)
            return out
        out["late"] = bool(res["late"]) or loop.time() - t0 > self.vec.late_step_wall_s
        out["step"] = env._finish_step((fwd, right), res)
        _, _, terminated, truncated, _ = out["step"]
        if terminated or truncated:
            try:
                out["reset_obs"] = (await self._a_reset_slot(i))[0]
            except LINK_FAILURES as exc:
                out["reset_failed"] = str(exc)
        return out

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None

        async def all_slots():
            return await asyncio.gather(*(self._a_slot_step(i, int(actions[i]))
                                          for i in range(self.num_envs)))

        wait_s = self.vec.link.step_timeout_s + 10.0 + self._reset_wait_s() + 5.0
        results = self._loop.call(all_slots(), wait_s)
        obs = np.empty_like(self._last_obs)
        rewards = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, bool)
        infos: list[dict[str, Any]] = []
        for i, out in enumerate(results):
            self.steps += 1
            if "failed" in out:
                infos.append(self._lost_step(i, out))
                dones[i] = True
                obs[i] = self._recover(i, out["failed"], restart=out.get("dead", False))
                continue
            o, r, terminated, truncated, info = out["step"]
            self.late_steps += int(out["late"])
            info["late"] = out["late"]
            rewards[i] = r
            obs[i] = o
            if terminated or truncated:
                dones[i] = True
                info["terminal_observation"] = np.asarray(o, np.float32).copy()
                info["TimeLimit.truncated"] = bool(truncated and not terminated)
                if "reset_obs" in out:
                    obs[i] = out["reset_obs"]
                else:
                    obs[i] = self._recover(i, out["reset_failed"], restart=False)
            infos.append(info)
        self._last_obs = obs.copy()
        return obs, rewards, dones, infos

    def _lost_step(self, i: int, out: dict[str, Any]) -> dict[str, Any]:
        self.lost_steps += 1
        log.warning("%s: step lost (%s); its episode is truncated", self.describe(i),
                    out["failed"])
        return {"lost_step": out["failed"], "TimeLimit.truncated": True,
                "terminal_observation": self._last_obs[i].copy()}

    def _recover(self, i: int, why: str, restart: bool) -> np.ndarray:
        """Observation of a new episode in slot ``i`` after a failure: reset it again (the
        reset is idempotent), restarting the vehicle when it is dead or the reset fails."""
        env = self.envs[i]
        if env is not None and env._sim is not None and not env._sim.running:
            restart = True
            why = f"{why}; the simulator exited (status {env._sim.proc.returncode})"
        for _attempt in range(0 if restart else 2):
            try:
                obs, _ = self._loop.call(self._a_reset_slot(i), self._reset_wait_s())
                return obs
            except LINK_FAILURES as exc:
                why = f"{why}; then the reset failed: {exc}"
        self._restart(i, why)
        self._seed_slot(i)
        return self._reset_slot_sync(i)

    def counters(self) -> dict[str, int]:
        """Steps, late steps, lost steps and restarts since this env was made."""
        return {"steps": self.steps, "late_steps": self.late_steps,
                "lost_steps": self.lost_steps, "restarts": self.restarts}

    def set_scenario(self, spec: str) -> None:
        """Switch rooms (curriculum stage) from the next reset on, restarts included."""
        self.config = replace(self.config, scenario=spec)
        for env in self.envs:
            if env is not None:
                env.set_scenario(spec)

    def close(self) -> None:
        for i, env in enumerate(self.envs):
            if env is not None:
                env.close()
                self.envs[i] = None
        self._loop.stop()

    # --- SB3 attribute plumbing
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._indices(indices)]
        return [getattr(self.envs[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for i in self._indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self.envs[i], method_name)(*args, **kwargs)
                for i in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs
