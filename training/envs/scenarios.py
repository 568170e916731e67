"""Scenario specs: one parser for the syntax every environment accepts, and the pool of
scenarios it names.

Syntax: a built-in name or a TOML path; ``procedural:SEED`` or ``procedural:FIRST-LAST``
(generated rooms); ``procedural-building:SEED`` or ``procedural-building:FIRST-LAST``
(generated buildings, :mod:`simvehicle.world.building`); ``door:W`` (the door benchmark,
:mod:`simvehicle.world.door`: one door W m wide); ``NAME*K`` repeats an entry K times (so it gets K times the vehicle
slots); comma-joined lists make one pool: ``"paper-room*16,procedural:0-47"``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

from simvehicle.world import (
    BuildingConfig,
    ProceduralConfig,
    Scenario,
    ScenarioError,
    generate_building,
    generate_room,
    load_scenario,
)
from simvehicle.world.door import door_scenario, parse_door

MAX_PROCEDURAL_SEED = 2**24  # sim control carries seeds as float32: exact below 2^24


class DoorWidth(NamedTuple):
    """A :func:`parse_spec` entry naming the door benchmark room ``door:W``."""

    width_m: float
    points_seed: int = 0


class BuildingSeed(NamedTuple):
    """A :func:`parse_spec` entry naming a procedural building (a plain int names a room)."""

    seed: int


Entry = str | int | BuildingSeed | DoorWidth


def parse_spec(spec: str) -> tuple[Entry, ...]:
    """The entries of a spec in pool order: a name/path (str), a procedural room seed (int)
    or a procedural building seed (:class:`BuildingSeed`)."""
    if "," in spec:
        return tuple(e for part in spec.split(",") for e in parse_spec(part.strip()))
    if "*" in spec:
        name, _, count = spec.rpartition("*")
        try:
            k = int(count)
        except ValueError:
            raise ScenarioError(f"bad repetition in {spec!r}: write NAME*COUNT") from None
        if k < 1:
            raise ScenarioError(f"bad repetition in {spec!r}: COUNT must be >= 1")
        return parse_spec(name) * k
    if spec.startswith("door:"):
        return (DoorWidth(*parse_door(spec)),)
    for prefix in ("procedural:", "procedural-building:"):
        if spec.startswith(prefix):
            seeds = _seed_range(spec, prefix)
            return tuple(BuildingSeed(k) for k in seeds) if "building" in prefix else seeds
    return (spec,)


def _seed_range(spec: str, prefix: str) -> tuple[int, ...]:
    body = spec[len(prefix):]
    try:
        lo, hi = (int(x) for x in body.split("-", 1)) if "-" in body else (int(body),) * 2
    except ValueError:
        raise ScenarioError(
            f"bad {prefix[:-1]} spec {spec!r}: write {prefix}SEED or {prefix}FIRST-LAST"
        ) from None
    if not 0 <= lo <= hi < MAX_PROCEDURAL_SEED:
        raise ScenarioError(f"{prefix[:-1]} seeds in {spec!r} must satisfy 0 <= FIRST <= "
                            "LAST < 2^24")
    return tuple(range(lo, hi + 1))


@lru_cache(maxsize=4096)
def scenario_of(entry: Entry) -> Scenario:
    """The scenario of one :func:`parse_spec` entry (generated rooms are cached)."""
    if isinstance(entry, DoorWidth):
        return door_scenario(entry.width_m, entry.points_seed)
    if isinstance(entry, BuildingSeed):
        return generate_building(entry.seed, BuildingConfig())
    if isinstance(entry, int):
        return generate_room(ProceduralConfig(), seed=entry)
    return load_scenario(entry)


@lru_cache(maxsize=64)
def resolve_scenarios(spec: str) -> tuple[Scenario, ...]:
    """``"paper-room"`` -> (paper-room,); ``"procedural:100-163"`` -> 64 generated rooms."""
    return tuple(scenario_of(e) for e in parse_spec(spec))


def layout_drawing(scenario: Scenario) -> dict:
    """The room as the recorder draws it (``uavnav fly --layout``'s JSON, local NED m:
    ``size_ne_m``, ``boxes`` [[centre N, centre E, size N, size E, yaw deg]], ``cylinders``
    [[centre N, centre E, radius]])."""
    return {"size_ne_m": [scenario.size_n_m, scenario.size_e_m],
            "boxes": [[b.center_n_m, b.center_e_m, b.size_n_m, b.size_e_m,
                       math.degrees(b.yaw_rad)]
                      for b in scenario.boxes],
            "cylinders": [[c.center_n_m, c.center_e_m, c.radius_m] for c in scenario.cylinders]}
