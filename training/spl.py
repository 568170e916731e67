"""SPL (success weighted by path length, Anderson et al. 2018, "On Evaluation of Embodied
Navigation Agents"): ``SPL = mean_i S_i * l_i / max(p_i, l_i)``, where ``S_i`` is 1 for a
reached goal, ``l_i`` the shortest collision-free path from start to goal on the TRUE map
and ``p_i`` the length of the path flown. Every episode counts (a failure adds 0).

``l_i`` comes from :mod:`simvehicle.world.reachability` (a grid A* on the room's free space
for the vehicle's radius, string-pulled to the any-angle length), computed once per room
and start/goal pair. The free grid uses ``RESOLUTION_M`` cells.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from simvehicle.world import Scenario

RESOLUTION_M = 0.1


@lru_cache(maxsize=4)  # a 60 x 60 m grid with its search graph is ~70 MB
def _free_grid(scenario: Scenario):
    from simvehicle.world.reachability import free_grid

    return free_grid(scenario.geometry, scenario.vehicle_radius_m, RESOLUTION_M)


@lru_cache(maxsize=65536)
def _shortest(scenario: Scenario, a: tuple[float, float], b: tuple[float, float]) -> float | None:
    from simvehicle.world.reachability import shortest_path_m

    return shortest_path_m(_free_grid(scenario), np.array(a), np.array(b))


def shortest_path_length_m(scenario: Scenario, start_ne_m, goal_ne_m) -> float | None:
    """Shortest collision-free path (m) between two points of ``scenario`` (None: none)."""
    a = (round(float(start_ne_m[0]), 4), round(float(start_ne_m[1]), 4))
    b = (round(float(goal_ne_m[0]), 4), round(float(goal_ne_m[1]), 4))
    return _shortest(scenario, a, b)
