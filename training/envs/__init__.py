"""Training environments: gymnasium ``uavnav/IndoorNav-v0`` (single and native vector) and a
native Stable-Baselines3 VecEnv, all on one batched simulation core."""

from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.gym_env import IndoorNavEnv, IndoorNavVectorEnv

ENV_ID = "uavnav/IndoorNav-v0"

__all__ = ["ENV_ID", "BatchedNavSim", "IndoorNavEnv", "IndoorNavVectorEnv", "NavEnvConfig",
           "register"]


def register() -> None:
    """Register ``uavnav/IndoorNav-v0`` with gymnasium (idempotent)."""
    import gymnasium as gym

    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="training.envs.gym_env:IndoorNavEnv",
        vector_entry_point="training.envs.gym_env:IndoorNavVectorEnv",
    )
