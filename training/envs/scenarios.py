"""Scenario specs: one parser for the syntax every environment accepts, and the pool of
scenarios it names.

Syntax: a built-in name or a TOML path; ``procedural:SEED`` or ``procedural:FIRST-LAST``
(generated rooms); ``NAME*K`` repeats an entry K times (so it gets K times the vehicle
slots); comma-joined lists make one pool: ``"paper-room*16,procedural:0-47"``.
"""

from __future__ import annotations

from functools import lru_cache

from simvehicle.world import ProceduralConfig, Scenario, ScenarioError, generate_room, load_scenario

MAX_PROCEDURAL_SEED = 2**24  # sim control carries seeds as float32: exact below 2^24


def parse_spec(spec: str) -> tuple[str | int, ...]:
    """The entries of a spec in pool order: a name/path (str) or a procedural seed (int)."""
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
    if spec.startswith("procedural:"):
        body = spec.split(":", 1)[1]
        try:
            lo, hi = (int(x) for x in body.split("-", 1)) if "-" in body else (int(body),) * 2
        except ValueError:
            raise ScenarioError(
                f"bad procedural spec {spec!r}: write procedural:SEED or procedural:FIRST-LAST"
            ) from None
        if not 0 <= lo <= hi < MAX_PROCEDURAL_SEED:
            raise ScenarioError(f"procedural seeds in {spec!r} must satisfy 0 <= FIRST <= LAST "
                                "< 2^24")
        return tuple(range(lo, hi + 1))
    return (spec,)


@lru_cache(maxsize=4096)
def scenario_of(entry: str | int) -> Scenario:
    """The scenario of one :func:`parse_spec` entry (generated rooms are cached)."""
    if isinstance(entry, int):
        return generate_room(ProceduralConfig(), seed=entry)
    return load_scenario(entry)


@lru_cache(maxsize=64)
def resolve_scenarios(spec: str) -> tuple[Scenario, ...]:
    """``"paper-room"`` -> (paper-room,); ``"procedural:100-163"`` -> 64 generated rooms."""
    return tuple(scenario_of(e) for e in parse_spec(spec))
