"""Resolve a scenario spec (name, path, ``procedural:A-B``) to a pool of scenarios."""

from __future__ import annotations

from functools import lru_cache

from simvehicle.world import ProceduralConfig, Scenario, ScenarioError, generate_room, load_scenario


@lru_cache(maxsize=64)
def resolve_scenarios(spec: str) -> tuple[Scenario, ...]:
    """``"paper-room"`` -> (paper-room,); ``"procedural:100-163"`` -> 64 generated rooms;
    a comma-separated list joins pools, and ``NAME*K`` repeats an entry K times (so it gets
    K times the vehicle slots): ``"paper-room*16,procedural:0-47"``."""
    if "," in spec:
        return tuple(s for part in spec.split(",") for s in resolve_scenarios(part.strip()))
    if "*" in spec:
        name, _, count = spec.rpartition("*")
        try:
            k = int(count)
        except ValueError:
            raise ScenarioError(f"bad repetition in {spec!r}: write NAME*COUNT") from None
        if k < 1:
            raise ScenarioError(f"bad repetition in {spec!r}: COUNT must be >= 1")
        return resolve_scenarios(name) * k
    if spec.startswith("procedural:"):
        body = spec.split(":", 1)[1]
        try:
            if "-" in body:
                lo, hi = (int(x) for x in body.split("-", 1))
            else:
                lo = hi = int(body)
        except ValueError:
            raise ScenarioError(
                f"bad procedural spec {spec!r}: write procedural:SEED or procedural:FIRST-LAST"
            ) from None
        if hi < lo:
            raise ScenarioError(f"bad procedural spec {spec!r}: LAST must be >= FIRST")
        return tuple(generate_room(ProceduralConfig(), seed=s) for s in range(lo, hi + 1))
    return (load_scenario(spec),)
