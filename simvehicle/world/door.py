"""The door benchmark: one wall across a room with one door of a chosen width.

``door_scenario(width_m)``: a 15 m (north) x 12 m (east) room; a 0.2 m wall across it at
north 7.5 m, with a door of ``width_m`` centred at east 6 m (the door's clear width: the
distance between its two jambs). Start and goal are drawn on different sides
(``Scenario.point_groups``): 64 candidate points per side, 4-6 m from the wall (north
1.5-3.5 m and 11.5-13.5 m) at east offsets of up to 3 m from the door's axis, drawn from
``points_seed`` (the episode seed picks among them and draws the initial heading).
``door:W`` is points seed 0, the evaluation's; ``door:W:S`` points seed S (the training
preset flies seeds 1-4, so the evaluation's starts and goals are points training never saw).

Real interior doors are 0.8-0.9 m wide (REAL-FLOORS: a vehicle of radius r passes a door
of 2r + 0.3 m slowly and centred); ``door:W`` names this room in every scenario spec.
"""

from __future__ import annotations

import numpy as np

from simvehicle.world.geometry import Box
from simvehicle.world.scenario import Scenario, ScenarioError

DOOR_SIZE_N_M = 15.0
DOOR_SIZE_E_M = 12.0
DOOR_WALL_N_M = 7.5
DOOR_WALL_THICKNESS_M = 0.2
DOOR_CENTRE_E_M = 6.0
DOOR_POINTS_PER_SIDE = 64
MIN_DOOR_WIDTH_M = 0.3
MAX_DOOR_WIDTH_M = 6.0


def door_scenario(width_m: float, points_seed: int = 0) -> Scenario:
    """The door room with a door of ``width_m`` metres, candidate points drawn from
    ``points_seed`` (module docstring)."""
    w = float(width_m)
    if not MIN_DOOR_WIDTH_M <= w <= MAX_DOOR_WIDTH_M:
        raise ScenarioError(f"door width {width_m!r} m must lie in [{MIN_DOOR_WIDTH_M}, "
                            f"{MAX_DOOR_WIDTH_M}] m (e.g. door:0.9)")
    left = DOOR_CENTRE_E_M - w / 2.0
    right = DOOR_SIZE_E_M - (DOOR_CENTRE_E_M + w / 2.0)
    boxes = (
        Box(DOOR_WALL_N_M, left / 2.0, DOOR_WALL_THICKNESS_M, left),
        Box(DOOR_WALL_N_M, DOOR_SIZE_E_M - right / 2.0, DOOR_WALL_THICKNESS_M, right),
    )
    if isinstance(points_seed, bool) or not isinstance(points_seed, int | np.integer) \
            or not 0 <= points_seed < 2**31:
        raise ScenarioError(f"door points seed {points_seed!r} must be an integer in [0, 2^31)")
    rng = np.random.default_rng((7919, int(points_seed)))
    points: list[tuple[float, float]] = []
    groups: list[int] = []
    for side, sign in ((0, -1.0), (1, 1.0)):
        n = DOOR_WALL_N_M + sign * rng.uniform(4.0, 6.0, DOOR_POINTS_PER_SIDE)
        e = DOOR_CENTRE_E_M + rng.uniform(-3.0, 3.0, DOOR_POINTS_PER_SIDE)
        points += [(round(float(a), 3), round(float(b), 3)) for a, b in zip(n, e, strict=True)]
        groups += [side] * DOOR_POINTS_PER_SIDE
    name = f"door:{w:g}" if points_seed == 0 else f"door:{w:g}:{points_seed}"
    return Scenario(
        name=name, size_n_m=DOOR_SIZE_N_M, size_e_m=DOOR_SIZE_E_M, boxes=boxes,
        points_ne=tuple(points), point_groups=tuple(groups),
        description=f"door benchmark: one {w:g} m door in a wall across a "
                    f"{DOOR_SIZE_N_M:g} x {DOOR_SIZE_E_M:g} m room; start and goal 4-6 m "
                    "either side", source=name)


def parse_door(spec: str) -> tuple[float, int]:
    """``door:W`` -> (W m, 0); ``door:W:S`` -> (W, S); a clear error otherwise."""
    parts = spec.split(":")[1:]
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        w = float(parts[0])
        seed = int(parts[1]) if len(parts) == 2 else 0
    except ValueError:
        raise ScenarioError(f"bad door spec {spec!r}: write door:WIDTH_M or door:WIDTH_M:SEED, "
                            "e.g. door:0.9") from None
    if not np.isfinite(w):
        raise ScenarioError(f"bad door spec {spec!r}: the width must be a finite number")
    return w, seed
