"""Reachability on the true map: free grid, components, string-pulled shortest paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simvehicle.world import Box, Cylinder, Geometry, ProceduralConfig, generate_room
from simvehicle.world.reachability import (
    components,
    free_grid,
    reachable,
    shortest_path,
    shortest_path_m,
)

R = 0.3  # vehicle radius (m)


def _tangent_arc_length(p: np.ndarray, centre: np.ndarray, r: float, exit_dir: np.ndarray
                        ) -> float:
    """Length from ``p`` along the tangent to the circle (centre, r) and round it to the
    point where the path leaves in ``exit_dir`` (a unit vector): tangent + arc."""
    d = np.linalg.norm(centre - p)
    tangent = math.sqrt(d * d - r * r)
    heading_in = math.atan2(*(centre - p)[::-1]) + math.asin(r / d)  # grazes the far side
    heading_out = math.atan2(exit_dir[1], exit_dir[0])
    return tangent + r * abs(heading_in - heading_out)


def test_free_grid_cells_follow_the_clearance_at_their_centres():
    geo = Geometry(4.0, 3.0, boxes=(Box(2.0, 1.5, 1.0, 0.4),),
                   cylinders=(Cylinder(3.2, 0.7, 0.3),))
    grid = free_grid(geo, R, 0.1)
    assert grid.shape == (40, 30)
    ii, jj = np.meshgrid(np.arange(40), np.arange(30), indexing="ij")
    centres = (np.c_[ii.ravel(), jj.ravel()] + 0.5) * 0.1
    expected = (geo.clearance(centres) >= R).reshape(40, 30)
    np.testing.assert_array_equal(grid.free, expected)
    np.testing.assert_allclose(grid.to_ne(grid.to_cell(np.array([[0.33, 2.97]]))), [[0.35, 2.95]])


def test_tiled_free_grid_equals_the_direct_one_in_a_cluttered_room():
    sc = generate_room(ProceduralConfig(), seed=3)  # 30 x 30 m: several tiles
    grid = free_grid(sc.geometry, R, 0.1)
    ii, jj = np.meshgrid(np.arange(grid.shape[0]), np.arange(grid.shape[1]), indexing="ij")
    centres = (np.c_[ii.ravel(), jj.ravel()] + 0.5) * 0.1
    direct = (sc.geometry.clearance(centres) >= R).reshape(grid.shape)
    np.testing.assert_array_equal(grid.free, direct)


def test_empty_room_path_is_the_straight_line_within_1_percent():
    grid = free_grid(Geometry(20.0, 20.0), R)
    for a, b in (((2.0, 3.0), (17.0, 11.0)), ((1.0, 18.0), (18.5, 2.2)), ((5.0, 5.0), (5.0, 15.0))):
        length = shortest_path_m(grid, a, b)
        straight = math.dist(a, b)
        assert length == pytest.approx(straight, rel=0.01)
        assert length >= straight - 1e-9


def test_path_round_a_wall_end_matches_the_analytic_length_within_2_percent():
    # A wall across the room from the west wall to e = 12 m; the gap is east of it.
    wall = Box(10.0, 6.0, 0.2, 12.0)
    grid = free_grid(Geometry(20.0, 20.0, boxes=(wall,)), R)
    a, b = np.array([5.0, 3.0]), np.array([15.0, 3.0])
    # Taut string: tangent to the rounded corner at (9.9, 12), 0.2 m along the wall end at
    # e = 12.3, round the corner at (10.1, 12), tangent to b (symmetric halves).
    half = _tangent_arc_length(a, np.array([9.9, 12.0]), R, np.array([1.0, 0.0]))
    analytic = 2 * half + 0.2
    assert analytic == pytest.approx(21.35, abs=0.01)
    length = shortest_path_m(grid, a, b)
    assert length == pytest.approx(analytic, rel=0.02)
    assert length >= analytic - 2 * grid.resolution_m  # grid cannot beat the true optimum much


def test_path_through_a_door_in_a_dividing_wall():
    # A wall across the whole room with a 1.2 m door at e in [9.4, 10.6].
    walls = (Box(10.0, 4.7, 0.2, 9.4), Box(10.0, 15.3, 0.2, 9.4))
    grid = free_grid(Geometry(20.0, 20.0, boxes=walls), R)
    a, b = (4.0, 10.0), (16.0, 10.0)
    assert shortest_path_m(grid, a, b) == pytest.approx(12.0, rel=0.01)  # straight through
    # Off-axis: a broken line through the door's middle (the free gap is only 0.6 m wide).
    a, b = np.array([4.0, 2.0]), np.array([16.0, 18.0])
    via = math.dist(a, (10.0, 10.0)) + math.dist((10.0, 10.0), b)
    assert shortest_path_m(grid, a, b) == pytest.approx(via, rel=0.02)


def test_path_is_collision_free_and_starts_and_ends_at_the_points():
    sc = generate_room(ProceduralConfig(), seed=5)
    grid = free_grid(sc.geometry, R)
    pts = sc.points_ne_m
    path = shortest_path(grid, pts[0], pts[1])
    assert path is not None
    np.testing.assert_allclose(path[0], pts[0])
    np.testing.assert_allclose(path[-1], pts[1])
    seg = np.concatenate([p + np.linspace(0, 1, 200)[:, None] * (q - p)
                          for p, q in zip(path[:-1], path[1:], strict=True)])
    # Every cell the path crosses is free, so its true clearance is >= R less half a cell
    # diagonal.
    assert sc.geometry.clearance(seg).min() >= R - grid.resolution_m / math.sqrt(2) - 1e-9


def test_unreachable_points_give_none_and_false():
    full_wall = Box(10.0, 10.0, 0.2, 20.0)  # splits the room in two
    grid = free_grid(Geometry(20.0, 20.0, boxes=(full_wall,)), R)
    a, b = (5.0, 10.0), (15.0, 10.0)
    assert shortest_path_m(grid, a, b) is None and shortest_path(grid, a, b) is None
    assert not reachable(grid, np.array([a, b]))
    assert reachable(grid, np.array([a, (5.0, 3.0)]))
    labels, count = components(grid)
    assert count == 2 and labels.max() == 2
    assert shortest_path_m(grid, a, (10.0, 10.0)) is None  # inside the wall
    assert shortest_path_m(grid, a, (25.0, 3.0)) is None  # outside the room


def test_a_door_narrower_than_the_vehicle_is_closed_and_a_wider_one_open():
    def grid_with_door(width):
        half = (20.0 - width) / 2
        walls = (Box(10.0, half / 2, 0.2, half), Box(10.0, 20.0 - half / 2, 0.2, half))
        return free_grid(Geometry(20.0, 20.0, boxes=walls), R)

    pts = np.array([[4.0, 10.0], [16.0, 10.0]])
    assert not reachable(grid_with_door(0.55), pts)  # below the 0.6 m diameter
    assert reachable(grid_with_door(0.9), pts)  # the narrowest building door


def test_bad_grid_arguments_are_refused():
    with pytest.raises(ValueError, match="resolution_m"):
        free_grid(Geometry(5.0, 5.0), R, 0.0)
    with pytest.raises(ValueError, match="vehicle_radius_m"):
        free_grid(Geometry(5.0, 5.0), -1.0)


def test_the_16_connected_search_fixes_the_way_round_that_the_chebyshev_a_star_misjudges():
    import pyastar2d

    from simvehicle.world import generate_building
    from simvehicle.world.reachability import _length, _pulled

    sc = generate_building(2)  # concave traps in an open room: many ways round
    grid = free_grid(sc.geometry, R)
    pts = sc.points_ne_m
    gains = []
    for k in range(1, 8):
        a, b = pts[0], pts[k]
        ca, cb = grid.to_cell(np.stack([a, b]))
        cells = pyastar2d.astar_path(grid.weights, tuple(map(int, ca)), tuple(map(int, cb)),
                                     allow_diagonal=True)
        a_star_only = _length(_pulled(grid, cells, a, b))
        length = shortest_path_m(grid, a, b)
        assert math.dist(a, b) - 1e-9 <= length <= a_star_only + 1e-9
        gains.append(a_star_only / length - 1)
    assert max(gains) > 0.03  # the A* alone went a way round more than 3 % longer
