"""The simulated indoor world: scenarios, geometry, procedural rooms and buildings,
reachability on the true map, top-view plots."""

from simvehicle.world.building import FAMILIES, BuildingConfig, family_of, generate_building
from simvehicle.world.geometry import Box, Cylinder, Geometry
from simvehicle.world.procedural import ProceduralConfig, generate_room
from simvehicle.world.reachability import (
    FreeGrid,
    components,
    free_grid,
    reachable,
    shortest_path,
    shortest_path_m,
)
from simvehicle.world.scenario import (
    BUILTIN_NAMES,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    safest_point,
)

__all__ = [
    "BUILTIN_NAMES",
    "FAMILIES",
    "Box",
    "BuildingConfig",
    "Cylinder",
    "FreeGrid",
    "Geometry",
    "ProceduralConfig",
    "Scenario",
    "ScenarioError",
    "components",
    "family_of",
    "free_grid",
    "generate_building",
    "generate_room",
    "load_scenario",
    "parse_scenario",
    "reachable",
    "safest_point",
    "shortest_path",
    "shortest_path_m",
]
