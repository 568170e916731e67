"""Navigation: online occupancy map, global planner, the policy's subgoal (see navigator)."""

from autonomy.navigation.grid import OccupancyGrid, OccupancyGridConfig
from autonomy.navigation.navigator import (
    STATUS_DIRECT,
    STATUS_PATH,
    STATUS_UNREACHABLE,
    BatchedNavigator,
    NavDecision,
    Navigator,
    NavigatorConfig,
    decode_map,
)
from autonomy.navigation.planner import CostGrid, PlannerConfig, astar, path_length_m

__all__ = [
    "STATUS_DIRECT", "STATUS_PATH", "STATUS_UNREACHABLE", "BatchedNavigator", "CostGrid",
    "NavDecision", "Navigator", "NavigatorConfig", "OccupancyGrid", "OccupancyGridConfig",
    "PlannerConfig", "astar", "decode_map", "path_length_m",
]
