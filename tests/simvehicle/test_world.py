"""World: geometry signed distances, scenario files and their errors, procedural rooms."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simvehicle.world import (
    Box,
    Cylinder,
    Geometry,
    ProceduralConfig,
    Scenario,
    ScenarioError,
    generate_room,
    load_scenario,
    parse_scenario,
)

GOOD = """\
name = "t"
[room]
size_n_m = 20.0
size_e_m = 10.0
[vehicle]
radius_m = 0.3
[[box]]
center_n_m = 10.0
center_e_m = 5.0
size_n_m = 2.0
size_e_m = 1.0
[[cylinder]]
center_n_m = 15.0
center_e_m = 5.0
radius_m = 1.0
[points]
ne_m = [[3.0, 3.0], [17.0, 7.0]]
"""


# ------------------------------------------------------------------ geometry


def test_wall_distance_analytic():
    g = Geometry(30.0, 20.0)
    pts = np.array([[5.0, 10.0], [29.0, 10.0], [15.0, 1.5], [-1.0, 5.0]])
    np.testing.assert_allclose(g.clearance(pts), [5.0, 1.0, 1.5, -1.0])


def test_box_signed_distance_axis_aligned_and_rotated():
    g = Geometry(30.0, 30.0, boxes=(Box(10.0, 10.0, 4.0, 2.0),))
    pts = np.array([[13.0, 10.0], [10.0, 12.0], [13.0, 12.0], [10.0, 10.0], [11.5, 10.0]])
    # right of the +n face by 1; above the +e face by 1; corner diagonal; centre; inside
    np.testing.assert_allclose(
        g.box_distance(pts)[:, 0], [1.0, 1.0, math.hypot(1.0, 1.0), -1.0, -0.5]
    )
    # Rotating the box by 90 deg swaps its extents in the world frame.
    r = Geometry(30.0, 30.0, boxes=(Box(10.0, 10.0, 4.0, 2.0, math.pi / 2),))
    np.testing.assert_allclose(r.box_distance(np.array([[10.0, 13.0], [12.0, 10.0]]))[:, 0],
                               [1.0, 1.0], atol=1e-12)


def test_cylinder_distance():
    g = Geometry(30.0, 30.0, cylinders=(Cylinder(5.0, 5.0, 1.0),))
    np.testing.assert_allclose(g.cylinder_distance(np.array([[5.0, 8.0], [5.0, 5.0]]))[:, 0],
                               [2.0, -1.0])


@settings(max_examples=60, deadline=None)
@given(
    n=st.floats(1.0, 29.0), e=st.floats(1.0, 29.0), yaw=st.floats(-math.pi, math.pi),
)
def test_box_distance_is_rotation_invariant(n, e, yaw):
    """Rotating a box and the query point about the box centre leaves the distance unchanged."""
    c = np.array([15.0, 15.0])
    base = Geometry(30.0, 30.0, boxes=(Box(15.0, 15.0, 3.0, 1.0, 0.0),))
    rot = Geometry(30.0, 30.0, boxes=(Box(15.0, 15.0, 3.0, 1.0, yaw),))
    p = np.array([[n, e]])
    cy, sy = math.cos(yaw), math.sin(yaw)
    q = (p - c) @ np.array([[cy, sy], [-sy, cy]]) + c
    np.testing.assert_allclose(rot.box_distance(q), base.box_distance(p), atol=1e-9)


# ------------------------------------------------------------------ scenarios


def test_builtins_load_with_enough_points():
    empty = load_scenario("empty-room")
    paper = load_scenario("paper-room")
    assert (empty.size_n_m, empty.size_e_m) == (30.0, 30.0)
    assert not empty.boxes and not empty.cylinders
    assert len(paper.boxes) + len(paper.cylinders) >= 3
    assert len(paper.points_ne) >= 12
    need = paper.vehicle_radius_m + paper.point_clearance_m
    assert (paper.geometry.clearance(paper.points_ne_m) >= need).all()


def test_toml_round_trip_and_file_loading(tmp_path):
    paper = load_scenario("paper-room")
    f = tmp_path / "room.toml"
    f.write_text(paper.to_toml())
    again = load_scenario(f)
    assert again == paper
    assert again.source == str(f)


def test_good_file_parses():
    s = parse_scenario(GOOD)
    assert s.size_n_m == 20.0 and len(s.boxes) == 1 and len(s.cylinders) == 1
    assert s.goal_radius_m == 1.0  # default


def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="room.toml")
    return str(info.value)


@pytest.mark.parametrize(
    ("edit", "expect"),
    [
        # unknown key, named with its line
        (lambda t: t.replace("radius_m = 0.3", "radius_m = 0.3\ncolour = 1"),
         ["room.toml:7", "vehicle.colour", "unknown key"]),
        # negative box size
        (lambda t: t.replace("size_n_m = 2.0", "size_n_m = -2.0"),
         ["room.toml:10", "box[0].size_n_m", "positive"]),
        # obstacle outside the room
        (lambda t: t.replace("center_e_m = 5.0\nsize_n_m", "center_e_m = 9.8\nsize_n_m"),
         ["room.toml:7", "box[0]", "outside the room"]),
        # point inside an obstacle
        (lambda t: t.replace("[3.0, 3.0]", "[10.0, 5.0]"),
         ["room.toml:17", "points.ne_m", "inside an obstacle"]),
        # point too close to an obstacle
        (lambda t: t.replace("[3.0, 3.0]", "[12.0, 5.0]"),
         ["points.ne_m", "needs >= 1.30 m"]),
        # not a number
        (lambda t: t.replace("radius_m = 1.0", 'radius_m = "big"'),
         ["room.toml:15", "cylinder[0].radius_m", "not a number"]),
        # missing required key
        (lambda t: t.replace("center_n_m = 15.0\n", ""),
         ["cylinder[0]", "missing center_n_m"]),
        # too few points
        (lambda t: t.replace("[[3.0, 3.0], [17.0, 7.0]]", "[[3.0, 3.0]]"),
         ["points.ne_m", "at least 2"]),
        # broken TOML syntax
        (lambda t: t.replace("[room]", "[room"), ["room.toml", "not valid TOML"]),
        # missing name
        (lambda t: t.replace('name = "t"\n', ""), ["name: missing"]),
    ],
)
def test_bad_files_give_clear_errors(edit, expect):
    msg = _error(edit(GOOD))
    for part in expect:
        assert part in msg, msg


def test_unknown_builtin_is_explained():
    with pytest.raises(ScenarioError, match="not a built-in"):
        load_scenario("no-such-room")


def test_dataclass_validates_too():
    with pytest.raises(ScenarioError, match="room.size_n_m"):
        Scenario(name="x", size_n_m=-1.0, points_ne=((1.0, 1.0), (2.0, 2.0)))


# ------------------------------------------------------------------ procedural


def _free_space_connected(s: Scenario, cell_m: float = 0.25) -> bool:
    """Flood fill of the grid cells the vehicle centre may occupy, from point 0."""
    n = np.arange(cell_m / 2, s.size_n_m, cell_m)
    e = np.arange(cell_m / 2, s.size_e_m, cell_m)
    nn, ee = np.meshgrid(n, e, indexing="ij")
    free = (s.geometry.clearance(np.c_[nn.ravel(), ee.ravel()]) > s.vehicle_radius_m).reshape(
        nn.shape)
    idx = [tuple(np.floor(p / cell_m).astype(int)) for p in s.points_ne_m]
    seen = np.zeros_like(free)
    q = deque([idx[0]])
    seen[idx[0]] = True
    while q:
        i, j = q.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                q.append((a, b))
    return all(seen[k] for k in idx)


def test_procedural_is_seeded_and_valid():
    cfg = ProceduralConfig()
    a, b, c = generate_room(cfg, seed=7), generate_room(cfg, seed=7), generate_room(cfg, seed=8)
    assert a == b
    assert a != c
    assert cfg.num_boxes[0] <= len(a.boxes) <= cfg.num_boxes[1]
    assert cfg.num_cylinders[0] <= len(a.cylinders) <= cfg.num_cylinders[1]
    assert len(a.points_ne) == cfg.num_points
    d = np.hypot(*(a.points_ne_m[:, None] - a.points_ne_m[None]).transpose(2, 0, 1))
    assert d[np.triu_indices(len(d), 1)].min() >= cfg.min_point_spacing_m


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_procedural_passages_and_connectivity(seed):
    cfg = ProceduralConfig(min_passage_m=1.5)
    s = generate_room(cfg, seed=seed)
    geo = s.geometry
    # Sample every obstacle's outline densely and check its gap to the others and to the walls.
    shapes = list(s.boxes) + list(s.cylinders)
    from simvehicle.world.procedural import _outline

    for k, shape in enumerate(shapes):
        pts = _outline(shape)
        assert geo.wall_distance(pts).min() >= cfg.min_passage_m - 1e-6
        others = Geometry(s.size_n_m, s.size_e_m,
                          tuple(x for i, x in enumerate(shapes) if i != k and isinstance(x, Box)),
                          tuple(x for i, x in enumerate(shapes)
                                if i != k and isinstance(x, Cylinder)))
        gaps = np.concatenate([others.box_distance(pts).ravel(),
                               others.cylinder_distance(pts).ravel(), [np.inf]])
        assert gaps.min() >= cfg.min_passage_m - 1e-6
    assert _free_space_connected(s)


def test_procedural_impossible_request_is_explained():
    cfg = ProceduralConfig(num_boxes=(30, 30), box_side_m=(4.0, 5.0), max_tries=200)
    with pytest.raises(ScenarioError, match="could not place"):
        generate_room(cfg, seed=0)


def test_procedural_config_rejects_narrow_passage():
    with pytest.raises(ValueError, match="vehicle diameter"):
        ProceduralConfig(min_passage_m=0.5)


# ------------------------------------------------------------------ plot + CLI


def test_world_show_writes_png(tmp_path, capsys):
    from training.cli import main

    out = tmp_path / "room.png"
    assert main(["world", "show", "paper-room", "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "paper-room" in capsys.readouterr().out


def test_world_show_reports_bad_file(tmp_path, capsys):
    from training.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("size_n_m = 2.0", "size_n_m = -2.0"))
    assert main(["world", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "box[0].size_n_m" in err and f"{bad}:10" in err
