"""Planar lidar: exact casts against analytic cases, geometric properties, MAVLink views."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.lidar import (
    MAV_FRAME_BODY_FRD,
    SIGNAL_QUALITY_GOOD,
    SIGNAL_QUALITY_INVALID,
    UINT16_UNKNOWN,
    LidarConfig,
    ObstacleDistance,
    beam_angles_rad,
    cast,
    distance_sensor_cones,
    distance_sensor_signal_quality,
    obstacle_distance_sectors,
    to_distance_sensors,
    to_obstacle_distance,
)
from simvehicle.world.geometry import Box, Cylinder, Geometry
from simvehicle.world.scenario import load_scenario

EMPTY = Geometry(30.0, 30.0)
CFG = LidarConfig()
PROPS = settings(max_examples=60, deadline=None)  # derandomized: tests/conftest.py


def cast1(geometry, n, e, yaw, config=CFG, rng=None):
    """Scan of one lidar, shape (num_beams,)."""
    return cast(geometry, np.array([[n, e]]), np.array([yaw]), config, rng)[0]


def sphere_trace(geometry, pos, yaw, config, iters=4000):
    """Independent reference: march each ray by the signed-distance field until it hits."""
    angles = yaw[:, None] + beam_angles_rad(config.num_beams)[None, :]
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1).reshape(-1, 2)
    p0 = np.repeat(pos, config.num_beams, axis=0)
    t = np.zeros(len(p0))
    hit = np.zeros(len(p0), dtype=bool)
    for _ in range(iters):
        c = geometry.clearance(p0 + t[:, None] * d)
        hit |= c < 1e-11
        t = np.where(hit, t, t + c)
        if np.all(hit | (t > config.max_range_m)):
            break
    return np.where(hit & (t <= config.max_range_m), t, np.inf).reshape(len(pos), -1)


# ---------------------------------------------------------------------------------------
# Beam layout
# ---------------------------------------------------------------------------------------


def test_beam_angles_start_ahead_and_run_clockwise():
    a = beam_angles_rad(36)
    assert a.shape == (36,)
    assert a[0] == 0.0
    assert a[9] == pytest.approx(math.pi / 2)  # quarter turn clockwise = right
    assert np.all(np.diff(a) > 0) and a[-1] < 2 * math.pi
    np.testing.assert_allclose(np.diff(a), 2 * math.pi / 36)


def test_beam_to_the_right_sees_the_wall_on_the_right():
    # Near the east wall, facing north: the east wall is on the right (beam 9).
    r = cast1(EMPTY, 15.0, 28.0, 0.0)
    assert r[9] == pytest.approx(2.0)
    assert np.isinf(r[27])  # the west wall, 28 m away on the left
    # Facing east, the same wall is straight ahead; facing west it is behind.
    assert cast1(EMPTY, 15.0, 28.0, math.pi / 2)[0] == pytest.approx(2.0)
    assert cast1(EMPTY, 15.0, 28.0, -math.pi / 2)[18] == pytest.approx(2.0)


# ---------------------------------------------------------------------------------------
# Analytic distances
# ---------------------------------------------------------------------------------------


def test_empty_room_wall_distances():
    r = cast1(EMPTY, 5.0, 20.0, 0.0)
    assert np.isinf(r[0])  # north wall 25 m away, beyond the 10 m max range
    assert r[9] == 10.0  # east wall exactly at max range: still a return
    assert r[18] == pytest.approx(5.0)  # south wall
    assert np.isinf(r[27])  # west wall at 20 m
    # 8 beams of 45 deg: from (5, 5), beam 5 (225 deg, south-west) meets the corner (0, 0).
    r8 = cast1(EMPTY, 5.0, 5.0, 0.0, LidarConfig(num_beams=8))
    assert r8[5] == pytest.approx(5.0 * math.sqrt(2.0), abs=1e-12)
    assert r8[6] == pytest.approx(5.0) and r8[4] == pytest.approx(5.0)


def test_yawed_vehicle_wall_distances():
    # Yaw 30 deg: body angle a looks along world angle 30 + a.
    r = cast1(EMPTY, 5.0, 22.0, math.radians(30.0))
    assert r[15] == pytest.approx(5.0)  # body 150 deg -> world 180 deg, south wall
    assert r[6] == pytest.approx(8.0)  # body 60 deg -> world 90 deg, east wall
    assert r[12] == pytest.approx(5.0 / math.cos(math.radians(30.0)))  # world 150 deg
    assert np.isinf(r[0])  # world 30 deg: north wall 25 / cos 30 m away


def test_axis_aligned_box():
    g = Geometry(30.0, 30.0, boxes=(Box(15.0, 15.0, 2.0, 4.0),))
    assert cast1(g, 10.0, 15.0, 0.0)[0] == pytest.approx(4.0)  # south face at n = 14
    assert cast1(g, 15.0, 10.0, math.pi / 2)[0] == pytest.approx(3.0)  # west face at e = 13
    # Offset ray through the box's side region still meets the south face.
    assert cast1(g, 10.0, 16.5, 0.0)[0] == pytest.approx(4.0)
    assert np.isinf(cast1(g, 10.0, 17.5, 0.0)[0])  # passes east of the box (walls > 10 m)


def test_rotated_box_face_and_corner():
    # Square 2 x 2 rotated 45 deg: its corner points south at n = 15 - sqrt(2).
    g = Geometry(30.0, 30.0, boxes=(Box(15.0, 15.0, 2.0, 2.0, math.radians(45.0)),))
    assert cast1(g, 10.0, 15.0, 0.0)[0] == pytest.approx(5.0 - math.sqrt(2.0), abs=1e-12)
    # A 4 x 1 box yawed 30 deg: looking along its long axis from 5 m away reads 5 - 2.
    yaw = math.radians(30.0)
    box = Box(15.0, 15.0, 4.0, 1.0, yaw)
    g = Geometry(30.0, 30.0, boxes=(box,))
    n0, e0 = 15.0 - 5.0 * math.cos(yaw), 15.0 - 5.0 * math.sin(yaw)
    assert cast1(g, n0, e0, yaw)[0] == pytest.approx(3.0, abs=1e-12)
    # Looking across it (perpendicular to the long axis) reads 5 - 0.5.
    n1, e1 = 15.0 + 5.0 * math.sin(yaw), 15.0 - 5.0 * math.cos(yaw)
    assert cast1(g, n1, e1, yaw + math.pi / 2)[0] == pytest.approx(4.5, abs=1e-12)


def test_cylinder_center_and_offset_rays():
    g = Geometry(30.0, 30.0, cylinders=(Cylinder(15.0, 15.0, 1.0),))
    assert cast1(g, 10.0, 15.0, 0.0)[0] == pytest.approx(4.0)
    assert cast1(g, 10.0, 15.5, 0.0)[0] == pytest.approx(5.0 - math.sqrt(0.75), abs=1e-12)
    assert np.isinf(cast1(g, 10.0, 16.01, 0.0)[0])  # misses the pillar
    # A pillar behind the lidar is not seen ahead: beam 0 reads the north wall.
    r = cast1(g, 21.0, 15.0, 0.0)
    assert r[0] == pytest.approx(9.0)
    assert r[18] == pytest.approx(5.0)


def test_lidar_inside_solid_reads_zero():
    g = Geometry(
        30.0, 30.0, boxes=(Box(10.0, 10.0, 2.0, 2.0, 0.3),), cylinders=(Cylinder(20.0, 20.0, 1.0),)
    )
    pos = np.array([[10.2, 9.9], [20.3, 19.6], [-1.0, 5.0], [15.0, 31.0], [15.0, 15.0]])
    r = cast(g, pos, np.zeros(5), CFG)
    assert np.all(r[:4] == 0.0)
    assert np.all(r[4] > 0.0)


def test_matches_sphere_tracing_reference_in_paper_room():
    scenario = load_scenario("paper-room")
    g = scenario.geometry
    rng = np.random.default_rng(7)
    pos = rng.uniform(0.2, 29.8, size=(400, 2))
    pos = pos[g.clearance(pos) > 0.05][:150]
    yaw = rng.uniform(-math.pi, math.pi, size=len(pos))
    r = cast(g, pos, yaw, CFG)
    ref = sphere_trace(g, pos, yaw, CFG)
    np.testing.assert_array_equal(np.isinf(r), np.isinf(ref))
    both = np.isfinite(r)
    np.testing.assert_allclose(r[both], ref[both], atol=1e-8)
    assert 0.3 < both.mean() < 1.0  # the reference case exercises hits and misses


def test_batch_equals_one_by_one_and_returns_fresh_arrays():
    g = load_scenario("paper-room").geometry
    rng = np.random.default_rng(3)
    pos = rng.uniform(1.0, 29.0, size=(5, 2))
    yaw = rng.uniform(-math.pi, math.pi, size=5)
    batch = cast(g, pos, yaw, CFG)
    for i in range(5):
        np.testing.assert_array_equal(batch[i], cast1(g, *pos[i], yaw[i]))
    again = cast(g, pos, yaw, CFG)
    again[:] = -1.0
    assert np.all(batch != -1.0)  # results do not alias internal scratch space
    one = cast(g, pos[:1], yaw[:1], CFG)  # (1, B): a transposed (B, 1) is "contiguous" too
    first = one.copy()
    cast(g, pos[1:2], yaw[1:2], CFG)
    np.testing.assert_array_equal(one, first)


@pytest.mark.parametrize("seed", [5000, 5003, 5004])  # rooms, pillars (cylinders), hall
def test_obstacles_cast_all_at_once_read_what_one_by_one_reads(seed, monkeypatch):
    """Small batches cast every box / cylinder in one stacked operation, large ones one
    obstacle at a time: the ranges agree bit for bit, inside an obstacle too."""
    import simvehicle.lidar as lidar
    from simvehicle.world.building import generate_building

    sc = generate_building(seed)
    g = sc.geometry
    rng = np.random.default_rng(seed)
    pos = rng.uniform([0.0, 0.0], [sc.size_n_m, sc.size_e_m], size=(6, 2))
    if g.num_cylinders:
        pos[0] = g.cyl_center[0]  # inside a pillar
    if g.num_boxes:
        pos[1] = g.box_center[0]  # inside a wall
    yaw = rng.uniform(-math.pi, math.pi, size=6)
    cfg = LidarConfig(num_beams=72, max_range_m=10.0)
    monkeypatch.setattr(lidar, "_STACK_MAX_ELEMENTS", 0)
    loop = cast(g, pos, yaw, cfg)
    monkeypatch.setattr(lidar, "_STACK_MAX_ELEMENTS", 10**9)
    stacked = cast(g, pos, yaw, cfg)
    np.testing.assert_array_equal(loop, stacked)
    if g.num_cylinders:
        assert (stacked[0] == 0.0).all()
    if g.num_boxes:
        assert (stacked[1] == 0.0).all()
    assert np.isfinite(stacked[2:]).any()


# ---------------------------------------------------------------------------------------
# Properties
# ---------------------------------------------------------------------------------------

PAPER = load_scenario("paper-room").geometry


@PROPS
@given(
    n=st.floats(0.0, 30.0),
    e=st.floats(0.0, 30.0),
    yaw=st.floats(-10.0, 10.0),
    beams=st.integers(1, 400),
    max_range=st.floats(0.5, 40.0),
)
def test_ranges_stay_within_zero_and_max_range(n, e, yaw, beams, max_range):
    config = LidarConfig(num_beams=beams, max_range_m=max_range)
    r = cast1(PAPER, n, e, yaw, config)
    assert r.shape == (beams,) and r.dtype == np.float64
    finite = r[np.isfinite(r)]
    assert np.all(np.isinf(r) | np.isfinite(r))  # no nan without dropouts
    assert np.all(finite >= 0.0) and np.all(finite <= max_range)


@PROPS
@given(
    wall=st.integers(0, 3),
    d=st.floats(0.01, 10.0),
    along=st.floats(0.5, 29.5),
    beams=st.sampled_from([4, 8, 36, 72, 360]),
)
def test_vehicle_facing_a_wall_at_distance_d_reads_d(wall, d, along, beams):
    # wall 0 north, 1 east, 2 south, 3 west; yaw faces it.
    n, e = [(30.0 - d, along), (along, 30.0 - d), (d, along), (along, d)][wall]
    yaw = wall * math.pi / 2
    r = cast1(EMPTY, n, e, yaw, LidarConfig(num_beams=beams))
    assert r[0] == pytest.approx(d, rel=1e-12, abs=1e-12)


def assert_scans_close(a, b, max_range_m):
    """Equal within 1e-9 m, where "no return" (inf) counts as max range, so a return that
    rounding puts on either side of the max range does not fail the comparison."""
    np.testing.assert_allclose(np.minimum(a, max_range_m), np.minimum(b, max_range_m), atol=1e-9)


def _rotate_quarter(geometry: Geometry, k: int):
    """The square room turned k quarter turns clockwise about its centre."""
    c = geometry.size_n_m / 2.0

    def rot(n, e):
        for _ in range(k):
            n, e = c - (e - c), c + (n - c)
        return n, e

    boxes = tuple(
        Box(*rot(b.center_n_m, b.center_e_m), b.size_n_m, b.size_e_m, b.yaw_rad + k * math.pi / 2)
        for b in geometry.boxes
    )
    cyls = tuple(Cylinder(*rot(cy.center_n_m, cy.center_e_m), cy.radius_m) for cy in geometry.cylinders)
    return Geometry(geometry.size_n_m, geometry.size_e_m, boxes, cyls), rot


@PROPS
@given(
    n=st.floats(0.5, 29.5),
    e=st.floats(0.5, 29.5),
    yaw=st.floats(-math.pi, math.pi),
    k=st.integers(1, 3),
)
def test_rotating_vehicle_and_world_together_leaves_scan_unchanged(n, e, yaw, k):
    # A lidar on the line through a box edge has a beam running exactly along that edge
    # when the yaw is a multiple of 10 deg: hit or miss is then decided by rounding, which
    # the rotation changes (measure-zero grazing case, e.g. n=12, e=18, yaw=0, k=1).
    for b in PAPER.boxes:
        c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
        along = (n - b.center_n_m) * c + (e - b.center_e_m) * s
        across = (e - b.center_e_m) * c - (n - b.center_n_m) * s
        assume(abs(abs(along) - b.size_n_m / 2) > 1e-6 and abs(abs(across) - b.size_e_m / 2) > 1e-6)
    turned, rot = _rotate_quarter(PAPER, k)
    before = cast1(PAPER, n, e, yaw)
    after = cast1(turned, *rot(n, e), yaw + k * math.pi / 2)
    assert_scans_close(before, after, CFG.max_range_m)
    assert np.isfinite(before).sum() >= 9  # a 10 m lidar in a 30 m room sees some walls


OBSTACLES_ONLY = (
    (Box(50.0, 50.0, 2.0, 3.0, 0.4), Box(46.0, 53.0, 1.0, 4.0, -1.1), Box(54.0, 45.0, 1.5, 1.5)),
    (Cylinder(53.0, 53.0, 1.0), Cylinder(45.0, 47.0, 0.5)),
)


@PROPS
@given(
    dn=st.floats(-6.0, 6.0),
    de=st.floats(-6.0, 6.0),
    shift_n=st.floats(-15.0, 15.0),
    shift_e=st.floats(-15.0, 15.0),
    yaw=st.floats(-math.pi, math.pi),
)
def test_translating_vehicle_and_obstacles_leaves_scan_unchanged(dn, de, shift_n, shift_e, yaw):
    # A 100 m room: the walls stay out of the 10 m range of any pose used here.
    boxes, cyls = OBSTACLES_ONLY
    g0 = Geometry(100.0, 100.0, boxes, cyls)
    g1 = Geometry(
        100.0,
        100.0,
        tuple(Box(b.center_n_m + shift_n, b.center_e_m + shift_e, b.size_n_m, b.size_e_m, b.yaw_rad) for b in boxes),
        tuple(Cylinder(c.center_n_m + shift_n, c.center_e_m + shift_e, c.radius_m) for c in cyls),
    )
    before = cast1(g0, 50.0 + dn, 50.0 + de, yaw)
    after = cast1(g1, 50.0 + dn + shift_n, 50.0 + de + shift_e, yaw)
    assert_scans_close(before, after, CFG.max_range_m)
    assert np.isfinite(before).any()


@PROPS
@given(n=st.floats(0.0, 30.0), e=st.floats(0.0, 30.0), yaw=st.floats(-math.pi, math.pi))
def test_no_beam_reads_closer_than_the_clearance(n, e, yaw):
    clearance = PAPER.clearance(np.array([[n, e]]))[0]
    r = cast1(PAPER, n, e, yaw, LidarConfig(num_beams=90, max_range_m=45.0))
    if clearance >= 0.0:
        assert r.min() >= clearance - 1e-9
    else:
        assert r.min() == 0.0  # inside solid


@PROPS
@given(
    dist=st.floats(0.05, 6.0),
    bearing=st.floats(-math.pi, math.pi),
    radius=st.floats(0.3, 2.0),
    yaw=st.floats(-math.pi, math.pi),
    beams=st.sampled_from([8, 16, 36, 72]),
)
def test_scan_min_equals_clearance_within_beam_spacing_for_a_circle(dist, bearing, radius, yaw, beams):
    # One pillar in the middle of a big room; the lidar at clearance `dist` from it.
    g = Geometry(100.0, 100.0, cylinders=(Cylinder(50.0, 50.0, radius),))
    D = radius + dist  # lidar-to-centre distance
    n, e = 50.0 - D * math.cos(bearing), 50.0 - D * math.sin(bearing)
    half = math.pi / beams  # worst angular offset between the nearest beam and the centre
    if D * math.sin(half) >= radius:
        return  # that beam could pass beside the pillar: no bound from this argument
    bound = D * math.cos(half) - math.sqrt(radius**2 - (D * math.sin(half)) ** 2)
    r = cast1(g, n, e, yaw, LidarConfig(num_beams=beams))
    assert dist - 1e-9 <= r.min() <= bound + 1e-9


# ---------------------------------------------------------------------------------------
# Noise and dropouts
# ---------------------------------------------------------------------------------------

NOISY = LidarConfig(noise_std_m=0.05, dropout_prob=0.2)


def _noisy_scans(seed, n=1000):
    pos = np.tile([[5.0, 20.0]], (n, 1))
    return cast(EMPTY, pos, np.zeros(n), NOISY, np.random.default_rng(seed))


def test_noise_and_dropouts_are_seeded():
    a, b, c = _noisy_scans(11), _noisy_scans(11), _noisy_scans(12)
    np.testing.assert_array_equal(a, b)  # nan == nan under assert_array_equal
    assert not np.array_equal(np.isnan(a), np.isnan(c))


def test_noise_and_dropout_statistics():
    r = _noisy_scans(5)
    assert abs(np.isnan(r).mean() - 0.2) < 0.01  # 36000 beams
    south = r[:, 18][~np.isnan(r[:, 18])]  # true range 5 m
    assert abs(south.mean() - 5.0) < 0.01
    assert 0.04 < south.std() < 0.06
    finite = r[np.isfinite(r)]
    assert np.all((finite >= 0.0) & (finite <= NOISY.max_range_m))


def test_noise_near_max_range_never_exceeds_it():
    # East wall exactly at max range: noise pushes about half of the returns beyond it.
    pos = np.tile([[5.0, 20.0]], (500, 1))
    r = cast(EMPTY, pos, np.zeros(500), LidarConfig(noise_std_m=0.1), np.random.default_rng(0))
    east = r[:, 9]
    assert 0.35 < np.isinf(east).mean() < 0.65
    assert np.all(east[np.isfinite(east)] <= 10.0)


def test_random_config_without_rng_is_refused():
    with pytest.raises(ValueError, match="rng=np.random.default_rng"):
        cast1(EMPTY, 5.0, 5.0, 0.0, NOISY)


# ---------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_beams": 0}, "num_beams"),
        ({"max_range_m": 0.05}, "max_range_m"),
        ({"min_range_m": -1.0}, "min_range_m"),
        ({"noise_std_m": -0.1}, "noise_std_m"),
        ({"dropout_prob": 1.5}, "dropout_prob"),
        ({"max_range_m": 700.0}, "655.33"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LidarConfig(**kwargs)


def test_config_type_errors():
    with pytest.raises(TypeError, match="num_beams must be an int"):
        LidarConfig(num_beams=36.0)
    with pytest.raises(TypeError, match="config must be a LidarConfig"):
        cast(EMPTY, np.zeros((1, 2)), np.zeros(1), {"num_beams": 36})


def test_pose_shape_errors_say_what_to_pass():
    with pytest.raises(ValueError, match=r"pos_ned_m\[:, :2\]"):
        cast(EMPTY, np.zeros((3, 3)), np.zeros(3), CFG)
    with pytest.raises(ValueError, match="yaw_rad must have shape"):
        cast(EMPTY, np.zeros((3, 2)), np.zeros(2), CFG)
    with pytest.raises(ValueError, match="finite"):
        cast(EMPTY, np.array([[np.nan, 1.0]]), np.zeros(1), CFG)
    # A scalar yaw is broadcast to every vehicle.
    r = cast(EMPTY, np.array([[5.0, 20.0], [5.0, 20.0]]), 0.0, CFG)
    assert r.shape == (2, 36) and r[1, 9] == 10.0


# ---------------------------------------------------------------------------------------
# OBSTACLE_DISTANCE view
# ---------------------------------------------------------------------------------------


def test_obstacle_distance_quantisation_and_markers():
    r = np.full((1, 36), np.inf)
    r[0, :7] = [2.3, 2.349, 10.0, 0.05, 0.0, np.nan, 9.9999]
    od = to_obstacle_distance(r, CFG)
    assert isinstance(od, ObstacleDistance)
    assert od.distances_cm.dtype == np.uint16 and od.distances_cm.shape == (1, 72)
    # cm truncation, min clip to 10 cm, unknown for dropouts, max + 1 for "free".
    assert od.distances_cm[0, :7].tolist() == [230, 234, 1000, 10, 10, UINT16_UNKNOWN, 999]
    assert np.all(od.distances_cm[0, 7:36] == 1001)
    assert np.all(od.distances_cm[0, 36:] == UINT16_UNKNOWN)  # unused elements
    assert (od.increment_deg, od.angle_offset_deg) == (10.0, 0.0)
    assert (od.min_distance_cm, od.max_distance_cm) == (10, 1000)
    assert od.num_sectors == 36


def test_obstacle_distance_of_a_cast_scan_in_the_empty_room():
    od = to_obstacle_distance(cast(EMPTY, np.array([[5.0, 20.0]]), np.zeros(1), CFG), CFG)
    row = od.distances_cm[0]
    assert (row[0], row[9], row[18], row[27]) == (1001, 1000, 500, 1001)


def test_obstacle_distance_sector_layout_for_many_beams():
    # 144 beams of 2.5 deg: element i covers [5 i - 2.5, 5 i + 2.5) deg.
    sectors = obstacle_distance_sectors(144)
    assert sectors[0] == 0 and sectors[143] == 0  # -2.5 deg wraps into element 0
    assert sectors[1] == 1 and sectors[2] == 1  # 2.5 deg is on a boundary -> element 1
    assert np.all(np.bincount(sectors, minlength=72) == 2)
    config = LidarConfig(num_beams=144)
    r = np.full((2, 144), np.inf)
    r[0, 143] = 3.0  # seen only in element 0
    r[0, 1], r[0, 2] = 7.0, 4.0  # element 1 takes the min
    r[1, :] = np.nan
    r[1, 3] = np.inf  # element 2: one free beam and one dropout -> free
    od = to_obstacle_distance(r, config)
    assert od.increment_deg == 5.0 and od.num_sectors == 72
    assert od.distances_cm[0, 0] == 300 and od.distances_cm[0, 1] == 400
    assert od.distances_cm[1, 2] == 1001
    assert od.distances_cm[1, 1] == UINT16_UNKNOWN  # all of its beams dropped out


@settings(max_examples=40, deadline=None)
@given(beams=st.integers(73, 400))
def test_every_beam_falls_in_the_element_that_contains_its_angle(beams):
    sectors = obstacle_distance_sectors(beams)
    assert sectors.shape == (beams,)
    beam_deg = 360.0 * np.arange(beams) / beams
    offset = (beam_deg - 5.0 * sectors + 180.0) % 360.0 - 180.0
    assert np.all((offset >= -2.5 - 1e-9) & (offset < 2.5 + 1e-9))
    assert np.all(np.bincount(sectors, minlength=72) >= 1)  # no empty element


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), beams=st.integers(73, 360))
def test_element_is_min_of_its_beam_codes(seed, beams):
    rng = np.random.default_rng(seed)
    config = LidarConfig(num_beams=beams)
    r = rng.uniform(0.0, 10.0, size=(3, beams))
    r[rng.random(r.shape) < 0.3] = np.inf
    r[rng.random(r.shape) < 0.3] = np.nan
    od = to_obstacle_distance(r, config)
    codes = np.full(r.shape, 1001)
    codes[np.isnan(r)] = UINT16_UNKNOWN
    hits = np.isfinite(r)
    codes[hits] = np.clip(np.floor(r[hits] * 100.0 + 1e-6), 10, 1000)
    sectors = obstacle_distance_sectors(beams)
    expected = np.stack([codes[:, sectors == i].min(axis=1) for i in range(72)], axis=1)
    np.testing.assert_array_equal(od.distances_cm, expected)


def test_few_beams_non_integer_increment():
    config = LidarConfig(num_beams=7)
    od = to_obstacle_distance(np.full((1, 7), 5.0), config)
    assert od.increment_deg == pytest.approx(360.0 / 7)
    assert od.num_sectors == 7
    assert np.all(od.distances_cm[0, :7] == 500) and np.all(od.distances_cm[0, 7:] == UINT16_UNKNOWN)
    assert od.message_fields()["increment"] == 51


def test_obstacle_distance_message_round_trips_through_pymavlink():
    scan = cast(PAPER, np.array([[3.0, 3.0], [15.0, 10.0]]), np.array([0.3, -2.0]), CFG)
    od = to_obstacle_distance(scan, CFG)
    fields = od.message_fields(1)
    assert fields["frame"] == MAV_FRAME_BODY_FRD == mavlink2.MAV_FRAME_BODY_FRD
    msg = mavlink2.MAVLink_obstacle_distance_message(time_usec=123, **fields)
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    decoded = codec.parse_buffer(msg.pack(codec))[0]
    assert list(decoded.distances) == od.distances_cm[1].tolist()
    assert decoded.increment_f == pytest.approx(10.0) and decoded.increment == 10
    assert (decoded.min_distance, decoded.max_distance) == (10, 1000)


def test_ranges_from_another_config_are_refused():
    r = cast(EMPTY, np.array([[5.0, 20.0]]), np.zeros(1), LidarConfig(max_range_m=30.0))
    with pytest.raises(ValueError, match="different LidarConfig"):
        to_obstacle_distance(r, CFG)
    with pytest.raises(ValueError, match=r"shape \(N, 36\)"):
        to_obstacle_distance(np.zeros((1, 72)), CFG)


# ---------------------------------------------------------------------------------------
# DISTANCE_SENSOR view
# ---------------------------------------------------------------------------------------

LONG = LidarConfig(max_range_m=30.0)


def test_distance_sensor_orientations_follow_px4_yaw_rotations():
    # At (5, 20) facing north: walls 25 m ahead, 10 m right (east), 5 m behind, 20 m left.
    # Narrow 10 deg cones: each sensor sees only the beam on its axis.
    scan = cast(EMPTY, np.array([[5.0, 20.0]]), np.zeros(1), LONG)
    d = to_distance_sensors(scan, LONG, orientations=[0, 2, 4, 6], fov_deg=10.0)
    assert d.dtype == np.uint16 and d.shape == (1, 4)
    # MAV_SENSOR_ROTATION_NONE forward, YAW_90 right, YAW_180 back, YAW_270 left.
    assert d[0].tolist() == [2500, 1000, 500, 2000]
    # Turned to face east, YAW_90 (right) now looks south.
    scan = cast(EMPTY, np.array([[5.0, 20.0]]), np.array([math.pi / 2]), LONG)
    assert to_distance_sensors(scan, LONG, orientations=[2], fov_deg=10.0)[0, 0] == 500


def test_distance_sensor_cone_is_the_min_of_its_beams():
    scan = cast(EMPTY, np.array([[5.0, 20.0]]), np.zeros(1), LONG)
    d = to_distance_sensors(scan, LONG)  # eight 45 deg cones
    # YAW_45 sees beams 30..60 deg; the 60 deg beam meets the east wall at 10 / sin 60.
    assert d[0, 1] == math.floor(1000.0 / math.sin(math.radians(60.0)))
    cones = distance_sensor_cones(36)
    assert cones.shape == (8, 36)
    assert np.flatnonzero(cones[0]).tolist() == [0, 1, 2, 34, 35]
    assert np.flatnonzero(cones[1]).tolist() == [3, 4, 5, 6]
    od = to_obstacle_distance(scan, LONG)
    assert d.min() == od.distances_cm[0, :36].min()  # the 8 cones tile the circle


def test_distance_sensor_free_and_dropped_out_cones():
    r = np.full((1, 36), np.inf)
    r[0, 9] = 4.0  # right
    r[0, [16, 17, 18, 19, 20]] = np.nan  # the whole rear cone dropped out
    r[0, 0] = np.nan  # one beam of the forward cone dropped out, the rest free
    d = to_distance_sensors(r, CFG)
    assert d[0, 2] == 400
    assert d[0, 4] == 1001 and d[0, 0] == 1001  # free, and dropped out: max + 1
    assert np.all(d != UINT16_UNKNOWN)
    q = distance_sensor_signal_quality(r, CFG)
    assert q.dtype == np.uint8
    assert q[0, 4] == SIGNAL_QUALITY_INVALID
    assert np.all(np.delete(q[0], 4) == SIGNAL_QUALITY_GOOD)


def test_distance_sensor_message_round_trips_through_pymavlink():
    scan = cast(EMPTY, np.array([[5.0, 20.0]]), np.zeros(1), CFG)
    d = to_distance_sensors(scan, CFG, orientations=[2])
    msg = mavlink2.MAVLink_distance_sensor_message(
        time_boot_ms=1, min_distance=CFG.min_distance_cm, max_distance=CFG.max_distance_cm,
        current_distance=int(d[0, 0]), type=0, id=0,
        orientation=mavlink2.MAV_SENSOR_ROTATION_YAW_90, covariance=0,
    )
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    decoded = codec.parse_buffer(msg.pack(codec))[0]
    assert decoded.current_distance == 1000 and decoded.orientation == 2


def test_distance_sensor_bad_arguments():
    r = np.full((1, 36), np.inf)
    with pytest.raises(ValueError, match="0..7"):
        to_distance_sensors(r, CFG, orientations=[25])
    with pytest.raises(ValueError, match="too narrow"):
        to_distance_sensors(r, CFG, fov_deg=5.0)
    with pytest.raises(ValueError, match="fov_deg"):
        to_distance_sensors(r, CFG, fov_deg=0.0)


def test_rays_per_beam_report_the_nearest_in_each_sector_and_see_thin_obstacles():
    """A 0.3 m pillar 3 m ahead, between two of 36 beams' centre rays: one ray per beam
    misses it, three per beam see it in the beam whose sector holds it."""
    import math

    from simvehicle.world.geometry import Cylinder, Geometry

    bearing = math.radians(5.0)  # half way between beam 0 and beam 1
    geo = Geometry(20.0, 20.0, (), (Cylinder(10.0 + 3.0 * math.cos(bearing),
                                             10.0 + 3.0 * math.sin(bearing), 0.15),))
    pos, yaw = np.array([[10.0, 10.0]]), np.zeros(1)
    sparse = cast(geo, pos, yaw, LidarConfig(rays_per_beam=1))[0]
    dense = cast(geo, pos, yaw, LidarConfig(rays_per_beam=3))[0]
    assert sparse[0] > 5.0 and sparse[1] > 5.0  # the walls, 10 m away
    assert dense[:2].min() == pytest.approx(2.85, abs=0.05) and dense.shape == (36,)
    assert (dense <= sparse + 1e-9).all()  # never farther than the centre ray
    with pytest.raises(ValueError, match="rays_per_beam"):
        LidarConfig(rays_per_beam=0)
