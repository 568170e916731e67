"""The simulated indoor world: scenarios, geometry, procedural rooms, top-view plots."""

from simvehicle.world.geometry import Box, Cylinder, Geometry
from simvehicle.world.procedural import ProceduralConfig, generate_room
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
    "Box",
    "Cylinder",
    "Geometry",
    "ProceduralConfig",
    "Scenario",
    "ScenarioError",
    "generate_room",
    "load_scenario",
    "parse_scenario",
    "safest_point",
]
