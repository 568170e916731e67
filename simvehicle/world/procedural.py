"""Seeded procedural generator of random obstacle rooms (generalisation beyond one map).

Every obstacle keeps at least ``min_passage_m`` of free space to every other obstacle and to
the walls, so each obstacle is an island and the free space (for a vehicle narrower than
the passage) is connected: any candidate point can reach any other. Candidate points keep
``vehicle_radius_m + point_clearance_m`` of free space and ``min_point_spacing_m`` between
each other. The same ``(config, seed)`` gives the same room, on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simvehicle.world.geometry import Box, Cylinder, Geometry
from simvehicle.world.scenario import Scenario, ScenarioError

_BOUNDARY_SAMPLES = 96  # points per obstacle outline used to measure gaps


@dataclass(frozen=True)
class ProceduralConfig:
    """Settings of a random room. Sizes in metres; counts are inclusive ranges."""

    size_n_m: float = 30.0
    size_e_m: float = 30.0
    num_boxes: tuple[int, int] = (3, 6)
    num_cylinders: tuple[int, int] = (1, 3)
    box_side_m: tuple[float, float] = (0.6, 5.0)
    cylinder_radius_m: tuple[float, float] = (0.3, 1.2)
    min_passage_m: float = 2.0
    num_points: int = 16
    min_point_spacing_m: float = 4.0
    altitude_m: float = 1.5
    vehicle_radius_m: float = 0.3
    goal_radius_m: float = 1.0
    point_clearance_m: float = 1.0
    max_tries: int = 2000

    def __post_init__(self) -> None:
        if self.min_passage_m <= 2 * self.vehicle_radius_m:
            raise ValueError(
                f"min_passage_m={self.min_passage_m} must exceed the vehicle diameter "
                f"{2 * self.vehicle_radius_m} or the room may be disconnected"
            )
        for name in ("num_boxes", "num_cylinders", "box_side_m", "cylinder_radius_m"):
            lo, hi = getattr(self, name)
            if lo < 0 or hi < lo:
                raise ValueError(f"{name}={(lo, hi)} must be a range (low <= high, low >= 0)")


def _outline(shape: Box | Cylinder) -> np.ndarray:
    """Points on the shape's boundary, (K, 2) [n, e]."""
    if isinstance(shape, Cylinder):
        a = np.linspace(0.0, 2 * math.pi, _BOUNDARY_SAMPLES, endpoint=False)
        return np.c_[shape.center_n_m + shape.radius_m * np.cos(a),
                     shape.center_e_m + shape.radius_m * np.sin(a)]
    corners = shape.corners()
    t = np.linspace(0.0, 1.0, _BOUNDARY_SAMPLES // 4, endpoint=False)[:, None]
    edges = [corners[i] + t * (corners[(i + 1) % 4] - corners[i]) for i in range(4)]
    return np.vstack(edges)


def generate_room(config: ProceduralConfig = ProceduralConfig(), seed: int = 0,
                  name: str | None = None) -> Scenario:
    """A random room drawn from ``config`` with ``seed``. Raises ScenarioError if the
    constraints cannot be met within ``config.max_tries`` draws."""
    rng = np.random.default_rng(seed)
    c = config
    n_boxes = int(rng.integers(c.num_boxes[0], c.num_boxes[1] + 1))
    n_cyl = int(rng.integers(c.num_cylinders[0], c.num_cylinders[1] + 1))
    kinds = ["box"] * n_boxes + ["cylinder"] * n_cyl
    shapes: list[Box | Cylinder] = []
    tries = 0
    for kind in kinds:
        while True:
            tries += 1
            if tries > c.max_tries:
                raise ScenarioError(
                    f"procedural room (seed {seed}): could not place {len(kinds)} obstacles "
                    f"with {c.min_passage_m} m passages in {c.max_tries} tries; use fewer or "
                    "smaller obstacles, a smaller min_passage_m or a larger room"
                )
            cn = rng.uniform(0.0, c.size_n_m)
            ce = rng.uniform(0.0, c.size_e_m)
            if kind == "box":
                shape: Box | Cylinder = Box(
                    cn, ce, rng.uniform(*c.box_side_m), rng.uniform(*c.box_side_m),
                    rng.uniform(-math.pi / 2, math.pi / 2),
                )
            else:
                shape = Cylinder(cn, ce, rng.uniform(*c.cylinder_radius_m))
            outline = _outline(shape)
            room_only = Geometry(c.size_n_m, c.size_e_m)
            if room_only.wall_distance(outline).min() < c.min_passage_m:
                continue
            if shapes:
                others = _geometry(c, shapes)
                gap = np.minimum(
                    others.box_distance(outline).min(initial=np.inf),
                    others.cylinder_distance(outline).min(initial=np.inf),
                )
                if gap < c.min_passage_m:
                    continue
            shapes.append(shape)
            break
    geo = _geometry(c, shapes)
    points = _draw_points(c, geo, rng, seed)
    return Scenario(
        name=name or f"procedural-{seed}",
        description=f"procedural room, seed {seed}",
        size_n_m=c.size_n_m, size_e_m=c.size_e_m,
        boxes=tuple(s for s in shapes if isinstance(s, Box)),
        cylinders=tuple(s for s in shapes if isinstance(s, Cylinder)),
        points_ne=tuple((float(n), float(e)) for n, e in points),
        altitude_m=c.altitude_m, vehicle_radius_m=c.vehicle_radius_m,
        goal_radius_m=c.goal_radius_m, point_clearance_m=c.point_clearance_m,
        source=f"procedural:seed={seed}",
    )


def _geometry(c: ProceduralConfig, shapes: list[Box | Cylinder]) -> Geometry:
    return Geometry(
        c.size_n_m, c.size_e_m,
        tuple(s for s in shapes if isinstance(s, Box)),
        tuple(s for s in shapes if isinstance(s, Cylinder)),
    )


def _draw_points(c: ProceduralConfig, geo: Geometry, rng: np.random.Generator,
                 seed: int) -> np.ndarray:
    need = c.vehicle_radius_m + c.point_clearance_m
    # Draw candidates in batches and keep those that fit (vectorised rejection sampling).
    chosen: list[np.ndarray] = []
    for _ in range(50):
        cand = rng.uniform([0.0, 0.0], [c.size_n_m, c.size_e_m], size=(256, 2))
        cand = cand[geo.clearance(cand) >= need + 1e-6]
        for p in cand:
            if all(np.hypot(*(p - q)) >= c.min_point_spacing_m for q in chosen):
                chosen.append(p)
                if len(chosen) == c.num_points:
                    return np.round(np.array(chosen), 3)
    raise ScenarioError(
        f"procedural room (seed {seed}): only {len(chosen)} of {c.num_points} candidate points "
        f"fit with {c.min_point_spacing_m} m spacing; ask for fewer points or less spacing"
    )
