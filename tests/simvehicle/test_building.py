"""Procedural buildings: families, connectivity on the true map, determinism, errors."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from simvehicle.world import (
    FAMILIES,
    BuildingConfig,
    ScenarioError,
    family_of,
    free_grid,
    generate_building,
    parse_scenario,
    reachable,
    shortest_path_m,
)

SEEDS = range(25)  # five of each family


@pytest.fixture(scope="module")
def buildings():
    return {seed: generate_building(seed) for seed in SEEDS}


def test_family_follows_the_seed_and_the_config_can_fix_it():
    assert [family_of(s) for s in range(5)] == list(FAMILIES)
    assert family_of(12) == FAMILIES[2]
    cfg = BuildingConfig(family="hall")
    assert family_of(3, cfg) == "hall"
    assert "(hall)" in generate_building(3, cfg).description


def test_every_building_is_connected_for_the_vehicle(buildings):
    for seed, sc in buildings.items():
        grid = free_grid(sc.geometry, sc.vehicle_radius_m, 0.1)
        assert reachable(grid, sc.points_ne_m), seed
        assert len(sc.points_ne) == 16
        assert family_of(seed) in sc.description


def test_sizes_and_obstacles_per_family(buildings):
    for seed, sc in buildings.items():
        family = family_of(seed)
        assert 20.0 <= min(sc.size_n_m, sc.size_e_m)
        assert max(sc.size_n_m, sc.size_e_m) <= 60.0, seed
        if family == "pillars":
            assert len(sc.cylinders) >= 15 and not sc.boxes
            assert all(0.15 <= c.radius_m <= 0.5 for c in sc.cylinders)
        else:
            assert len(sc.boxes) >= 8 and not sc.cylinders, seed
        if family in ("rooms", "corridor", "traps"):
            thin = [min(b.size_n_m, b.size_e_m) for b in sc.boxes]
            assert max(thin) == pytest.approx(0.2, abs=1e-3), seed


def test_pillar_passages_are_at_least_0_9_m(buildings):
    for seed, sc in buildings.items():
        if family_of(seed) != "pillars":
            continue
        c = np.array([[p.center_n_m, p.center_e_m] for p in sc.cylinders])
        r = np.array([p.radius_m for p in sc.cylinders])
        gap = np.hypot(*(c[:, None] - c[None]).transpose(2, 0, 1)) - r[:, None] - r[None]
        np.fill_diagonal(gap, np.inf)
        assert gap.min() >= 0.9 - 1e-3, seed
        walls = np.minimum(np.minimum(c[:, 0], sc.size_n_m - c[:, 0]),
                           np.minimum(c[:, 1], sc.size_e_m - c[:, 1])) - r
        assert walls.min() >= 0.9, seed


def test_points_keep_clearance_and_spacing_and_spread_over_the_building(buildings):
    for seed, sc in buildings.items():
        pts = sc.points_ne_m
        assert sc.geometry.clearance(pts).min() >= 1.3
        d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 4.0 - 1e-9
        extent = pts.max(axis=0) - pts.min(axis=0)
        assert extent[0] >= 0.6 * sc.size_n_m and extent[1] >= 0.6 * sc.size_e_m, seed


def test_walls_make_paths_longer_than_straight_lines_in_room_buildings(buildings):
    sc = buildings[0]  # rooms family
    grid = free_grid(sc.geometry, sc.vehicle_radius_m)
    pts = sc.points_ne_m
    ratios = []
    for k in range(1, 6):
        length = shortest_path_m(grid, pts[0], pts[k])
        assert length is not None
        ratios.append(length / math.dist(pts[0], pts[k]))
    assert min(ratios) >= 1.0 - 1e-3 and max(ratios) > 1.05


def test_same_seed_same_building_and_toml_round_trip(buildings):
    for seed in (0, 1, 2, 3, 4):
        again = generate_building(seed)
        assert again == buildings[seed]
        assert parse_scenario(again.to_toml()) == again
    assert generate_building(5) != buildings[0]  # same family, other seed


def test_generation_stays_fast():
    import time

    t0 = time.perf_counter()
    generate_building(5)  # a 52 x 52 m building of rooms, the slowest of seeds 0-24
    assert time.perf_counter() - t0 < 3.0  # ~0.5 s; loose for a loaded machine


@pytest.mark.parametrize("kwargs, match", [
    ({"family": "castle"}, "family"),
    ({"door_width_m": (0.5, 1.0)}, "vehicle diameter"),
    ({"size_m": (30.0, 20.0)}, "size_m"),
    ({"size_m": (5.0, 20.0)}, "10..200"),
    ({"num_points": 1}, "num_points"),
    ({"extra_door_prob": 1.5}, "extra_door_prob"),
    ({"resolution_m": 0.5}, "resolution_m"),
    ({"room_side_m": (2.0, 3.0)}, "room_side_m"),
])
def test_bad_config_is_refused_with_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BuildingConfig(**kwargs)


def test_impossible_points_raise_scenario_error_naming_the_seed():
    cfg = replace(BuildingConfig(), num_points=400, max_tries=2, size_m=(20.0, 20.0))
    with pytest.raises(ScenarioError, match=r"seed 7.*candidate points"):
        generate_building(7, cfg)
    with pytest.raises(ValueError, match="seed"):
        generate_building(-1)


def test_world_show_draws_a_building(tmp_path, capsys):
    from training.cli import main

    out = tmp_path / "b.png"
    assert main(["world", "show", "procedural-building:7", "--png", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert "building-7" in capsys.readouterr().out


def test_sim_control_loads_a_building():
    from pymavlink.dialects.v20 import common as mavlink2

    from tests.simvehicle.autopilot.conftest import make_pair

    pair = make_pair(sim_control=True)
    pair.command(mavlink2.MAV_CMD_USER_2, -2, 7, 0)
    assert pair.last_ack(mavlink2.MAV_CMD_USER_2).result == mavlink2.MAV_RESULT_ACCEPTED
    assert pair.ap.scenario == generate_building(7)


def test_a_disconnected_layout_is_redrawn_then_refused(monkeypatch):
    import simvehicle.world.building as building
    from simvehicle.world import Box

    draws = []

    def split_in_two(rng, c):  # a wall across the whole building: never connected
        draws.append(1)
        return building._Layout(30.0, 30.0, [Box(15.0, 15.0, 0.2, 30.0 - 2e-6)], [],
                                [(0.0, 15.0, 0.0, 30.0), (15.0, 30.0, 0.0, 30.0)])

    monkeypatch.setitem(building._DRAW, "rooms", split_in_two)
    with pytest.raises(ScenarioError, match=r"seed 0.*not connected"):
        generate_building(0, BuildingConfig(max_tries=3))
    assert len(draws) == 3
