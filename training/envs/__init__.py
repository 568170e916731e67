"""Training environments: gymnasium ``uavnav/IndoorNav-v0`` (single and native vector) and a
native Stable-Baselines3 VecEnv, all on one batched simulation core."""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from training.envs.config import NavEnvConfig
    from training.envs.core import BatchedNavSim
    from training.envs.gym_env import IndoorNavEnv, IndoorNavVectorEnv

# Imported on first use, so that `training.envs.scenarios` (the demo, `uavnav fly`) works
# without gymnasium installed.
_LAZY = {"NavEnvConfig": "training.envs.config", "BatchedNavSim": "training.envs.core",
         "IndoorNavEnv": "training.envs.gym_env", "IndoorNavVectorEnv": "training.envs.gym_env"}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


ENV_ID = "uavnav/IndoorNav-v0"

__all__ = ["ENV_ID", "BatchedNavSim", "IndoorNavEnv", "IndoorNavVectorEnv", "NavEnvConfig",
           "register"]


MAVLINK_ENV_ID = "uavnav/IndoorNavMavlink-v0"


def register() -> None:
    """Register ``uavnav/IndoorNav-v0`` and the in-the-loop ``uavnav/IndoorNavMavlink-v0``
    with gymnasium (idempotent). Entry points are strings: nothing heavy is imported here."""
    import gymnasium as gym

    if MAVLINK_ENV_ID not in gym.registry:
        gym.register(id=MAVLINK_ENV_ID, entry_point="training.envs.mavlink_env:MavlinkNavEnv",
                     nondeterministic=True)
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="training.envs.gym_env:IndoorNavEnv",
        vector_entry_point="training.envs.gym_env:IndoorNavVectorEnv",
    )
