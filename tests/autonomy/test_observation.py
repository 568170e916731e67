"""The observation function: heading signs and wrap, sector pooling, scaling, spec JSON."""

import json
import math

import numpy as np
import pytest

from autonomy.observation import (
    UINT16_UNKNOWN,
    ObservationSpec,
    build_observation,
    distance_to_goal_m,
    heading_to_goal_rad,
    pool_obstacle_distance,
    sector_beam_index,
)

FREE_CM = 1001  # max_distance_cm + 1 with max_distance_cm = 1000


def _heading(pos, yaw, goal):
    return float(heading_to_goal_rad(np.array([pos]), np.array([yaw]), np.array([goal]))[0])


# ----------------------------------------------------------------------------- heading


def test_heading_sign_for_a_north_facing_vehicle():
    assert _heading([0, 0], 0.0, [10, 0]) == pytest.approx(0.0)  # straight ahead
    assert _heading([0, 0], 0.0, [0, 10]) == pytest.approx(math.pi / 2)  # east = right = +
    assert _heading([0, 0], 0.0, [0, -10]) == pytest.approx(-math.pi / 2)  # west = left = -
    assert abs(_heading([0, 0], 0.0, [-10, 0])) == pytest.approx(math.pi)  # behind


def test_heading_sign_for_an_east_facing_vehicle():
    yaw = math.pi / 2
    assert _heading([5, 5], yaw, [5, 15]) == pytest.approx(0.0)
    assert _heading([5, 5], yaw, [-5, 5]) == pytest.approx(math.pi / 2)  # south is to its right
    assert _heading([5, 5], yaw, [15, 5]) == pytest.approx(-math.pi / 2)


def test_heading_wraps_across_plus_minus_pi():
    # yaw 3.0 rad, goal bearing -3.0 rad: the goal is 0.283 rad to the right, not -6 rad
    goal = [10 * math.cos(-3.0), 10 * math.sin(-3.0)]
    assert _heading([0, 0], 3.0, goal) == pytest.approx(2 * math.pi - 6.0, abs=1e-12)
    assert _heading([0, 0], -3.0, [10 * math.cos(3.0), 10 * math.sin(3.0)]) == pytest.approx(
        6.0 - 2 * math.pi, abs=1e-12
    )


def test_heading_is_batched_in_range_and_consistent():
    rng = np.random.default_rng(3)
    n = 500
    pos = rng.uniform(0, 30, (n, 2))
    goal = rng.uniform(0, 30, (n, 2))
    yaw = rng.uniform(-10, 10, n)  # unwrapped yaw is fine
    h = heading_to_goal_rad(pos, yaw, goal)
    assert h.shape == (n,)
    assert np.all(h >= -math.pi) and np.all(h < math.pi)
    bearing = np.arctan2(goal[:, 1] - pos[:, 1], goal[:, 0] - pos[:, 0])
    np.testing.assert_allclose(np.cos(h), np.cos(bearing - yaw), atol=1e-12)
    np.testing.assert_allclose(np.sin(h), np.sin(bearing - yaw), atol=1e-12)
    d = distance_to_goal_m(pos, goal)
    np.testing.assert_allclose(d, np.linalg.norm(goal - pos, axis=1))


def test_heading_accepts_a_shared_goal_and_rejects_bad_shapes():
    pos = np.array([[0.0, 0.0], [10.0, 10.0]])
    h = heading_to_goal_rad(pos, np.zeros(2), np.array([10.0, 0.0]))
    assert h == pytest.approx([0.0, -math.pi / 2])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        heading_to_goal_rad(np.zeros((2, 3)), np.zeros(2), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="yaw_rad"):
        heading_to_goal_rad(pos, np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="rows"):
        distance_to_goal_m(pos, np.zeros((3, 2)))


# ----------------------------------------------------------------------------- pooling


def _reference_pool(d_cm, inc, offset, max_cm, num_beams, max_range_m):
    """Slow, literal implementation of the documented pooling rule, for comparison."""
    n, s = d_cm.shape
    out = np.zeros((n, num_beams))
    width = 360.0 / num_beams
    centres = [(offset + i * inc) % 360.0 for i in range(s)]
    for j in range(num_beams):
        c = j * width

        def diff(a, c=c):
            return (a - c + 180.0) % 360.0 - 180.0

        members = [i for i in range(s) if abs(diff(centres[i])) <= width / 2 + 1e-6]
        if not members:
            near = min(range(s), key=lambda i: abs(diff(centres[i])))
            if abs(diff(centres[near])) <= abs(inc) / 2 + 1e-6:
                members = [near]
        for row in range(n):
            vals = []
            for i in members:
                v = int(d_cm[row, i])
                if v == UINT16_UNKNOWN:
                    continue
                vals.append(max_range_m if v > max_cm else min(v / 100.0, max_range_m))
            out[row, j] = min(vals) if vals else 0.0
    return out


def test_72_sectors_to_72_beams_is_the_identity_in_metres():
    d = np.arange(72, dtype=np.uint16)[None, :] * 10 + 50
    r = pool_obstacle_distance(d, 5.0, 0.0, 20, 1000, 72, 10.0)
    assert r.shape == (1, 72) and r.dtype == np.float32
    np.testing.assert_allclose(r[0], d[0] / 100.0, rtol=1e-6)


def test_72_sectors_to_36_beams_takes_the_min_over_the_closed_window():
    rng = np.random.default_rng(0)
    d = rng.integers(30, 900, size=(4, 72)).astype(np.uint16)
    r = pool_obstacle_distance(d, 5.0, 0.0, 20, 1000, 36, 10.0)
    for j in range(36):
        # beam j spans [10j - 5, 10j + 5] deg: sectors 2j-1, 2j, 2j+1 (edge sectors count twice)
        expect = d[:, [(2 * j - 1) % 72, 2 * j, 2 * j + 1]].min(axis=1) / 100.0
        np.testing.assert_allclose(r[:, j], expect, rtol=1e-6)


def test_offset_sectors_pool_in_pairs():
    rng = np.random.default_rng(1)
    d = rng.integers(30, 900, size=(3, 72)).astype(np.uint16)
    r = pool_obstacle_distance(d, 5.0, -2.5, 20, 1000, 36, 10.0)
    expect = np.minimum(d[:, 0::2], d[:, 1::2]) / 100.0
    np.testing.assert_allclose(r, expect, rtol=1e-6)


def test_36_used_sectors_of_10_deg_map_one_to_one_and_unused_elements_are_ignored():
    d = np.full((2, 72), UINT16_UNKNOWN, dtype=np.uint16)
    d[:, :36] = np.arange(36) * 20 + 100
    r = pool_obstacle_distance(d, 10.0, 0.0, 20, 1000, 36, 10.0)
    np.testing.assert_allclose(r, np.broadcast_to(d[:, :36] / 100.0, (2, 36)), rtol=1e-6)


def test_counter_clockwise_increment_mirrors_the_scan():
    d = (np.arange(72, dtype=np.uint16) * 10 + 50)[None, :]
    r = pool_obstacle_distance(d, -5.0, 0.0, 20, 1000, 72, 10.0)
    # element i is at -5 i deg, i.e. beam (72 - i) % 72
    expect = d[0, [(-j) % 72 for j in range(72)]] / 100.0
    np.testing.assert_allclose(r[0], expect, rtol=1e-6)


def test_free_unknown_and_range_clipping():
    # offset -2.5 deg: beam j pools exactly sectors 2j and 2j+1
    d = np.full((1, 72), 500, dtype=np.uint16)
    d[0, 0] = FREE_CM  # free next to a 5 m reading
    d[0, 2] = d[0, 3] = FREE_CM  # both free -> max range
    d[0, 10] = UINT16_UNKNOWN  # unknown next to a 5 m reading -> ignored
    d[0, 20] = d[0, 21] = UINT16_UNKNOWN  # only unknown -> treated as blocked
    d[0, 40] = 1000  # 10 m reading, policy range 6 m -> clipped to 6
    d[0, 41] = FREE_CM
    d[0, 70] = 0  # touching
    r = pool_obstacle_distance(d, 5.0, -2.5, 20, 1000, 36, 6.0)[0]
    assert r[0] == pytest.approx(5.0)
    assert r[1] == pytest.approx(6.0)
    assert r[5] == pytest.approx(5.0)
    assert r[10] == 0.0
    assert r[20] == pytest.approx(6.0)
    assert r[35] == 0.0
    others = np.setdiff1d(np.arange(36), [1, 10, 20, 35])
    np.testing.assert_allclose(r[others], 5.0)


def test_all_unknown_scan_reads_blocked_everywhere():
    d = np.full((2, 72), UINT16_UNKNOWN, dtype=np.uint16)
    r = pool_obstacle_distance(d, 5.0, 0.0, 20, 1000, 36, 10.0)
    np.testing.assert_array_equal(r, 0.0)


def test_coarse_sectors_feed_every_beam_and_partial_fov_leaves_blind_beams_blocked():
    d = (np.arange(36, dtype=np.uint16) * 20 + 100)[None, :]
    r = pool_obstacle_distance(d, 10.0, 0.0, 20, 1000, 72, 10.0)  # 10 deg sectors, 5 deg beams
    assert np.all(r > 0.0)
    np.testing.assert_allclose(r[0, 0::2], d[0] / 100.0, rtol=1e-6)
    front = np.full((1, 72), 300, dtype=np.uint16)
    r = pool_obstacle_distance(front[:, :18], 5.0, -42.5, 20, 1000, 36, 10.0)  # 90 deg fov
    assert np.all(r[0, [0, 1, 2, 3, 33, 34, 35]] == pytest.approx(3.0))
    assert np.all(r[0, 6:30] == 0.0)


@pytest.mark.parametrize(
    ("sectors", "inc", "offset", "beams"),
    [(72, 5.0, 0.0, 36), (72, 5.0, 1.7, 36), (72, 5.0, -2.5, 24), (36, 10.0, 3.0, 36),
     (72, 5.0, 0.0, 10), (72, 2.0, -30.0, 36), (20, 18.0, 0.0, 72)],
)
def test_pooling_matches_a_literal_reference(sectors, inc, offset, beams):
    rng = np.random.default_rng(sectors + beams)
    d = rng.integers(0, 1200, size=(5, sectors)).astype(np.uint16)
    d[rng.random(d.shape) < 0.15] = UINT16_UNKNOWN
    d[rng.random(d.shape) < 0.1] = FREE_CM
    r = pool_obstacle_distance(d, inc, offset, 20, 1000, beams, 8.0)
    ref = _reference_pool(d, inc, offset, 1000, beams, 8.0)
    np.testing.assert_allclose(r, ref, rtol=1e-6, atol=1e-6)


def test_sector_map_is_cached_and_read_only():
    a = sector_beam_index(72, 5.0, 0.0, 36)
    assert sector_beam_index(72, 5.0, 0.0, 36) is a
    assert not a.flags.writeable


def test_pooling_rejects_bad_input():
    d = np.zeros((1, 72), dtype=np.uint16)
    with pytest.raises(ValueError, match="integer"):
        pool_obstacle_distance(d.astype(np.float32), 5.0, 0.0, 20, 1000, 36, 10.0)
    with pytest.raises(ValueError, match="increment_deg"):
        pool_obstacle_distance(d, 0.0, 0.0, 20, 1000, 36, 10.0)
    with pytest.raises(ValueError, match="max_distance_cm"):
        pool_obstacle_distance(d, 5.0, 0.0, 20, 65535, 36, 10.0)
    with pytest.raises(ValueError, match="min_distance_cm"):
        pool_obstacle_distance(d, 5.0, 0.0, 2000, 1000, 36, 10.0)
    with pytest.raises(ValueError, match="negative"):
        pool_obstacle_distance(d.astype(np.int32) - 1, 5.0, 0.0, 20, 1000, 36, 10.0)
    with pytest.raises(ValueError, match="one finite number"):
        pool_obstacle_distance(d, np.array([5.0, 5.0]), 0.0, 20, 1000, 36, 10.0)
    with pytest.raises(ValueError, match="num_beams"):
        pool_obstacle_distance(d, 5.0, 0.0, 20, 1000, 0, 10.0)


# ----------------------------------------------------------------------------- observation


def test_observation_layout_and_scaling():
    spec = ObservationSpec(num_beams=36, max_range_m=10.0, distance_scale_m=30.0, distance_clip=2.0)
    d = np.full((3, 72), 500, dtype=np.uint16)
    d[1] = FREE_CM
    pos = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    goal = np.array([[0.0, 15.0], [-30.0, 0.0], [100.0, 0.0]])
    obs = build_observation(spec, pos, np.zeros(3), goal, d, 5.0, 0.0, 20, 1000)
    assert obs.shape == (3, 38) and obs.dtype == np.float32
    assert obs[0, 0] == pytest.approx(0.5)  # +pi/2 / pi: goal to the right
    assert obs[0, 1] == pytest.approx(0.5)  # 15 m / 30 m
    assert abs(obs[1, 0]) == pytest.approx(1.0)
    assert obs[1, 1] == pytest.approx(1.0)
    assert obs[2, 1] == pytest.approx(2.0)  # 100 / 30 clipped to 2
    np.testing.assert_allclose(obs[0, 2:], 0.5, rtol=1e-6)  # 5 m / 10 m
    np.testing.assert_allclose(obs[1, 2:], 1.0)  # free = max range


def test_observation_of_a_single_vehicle():
    spec = ObservationSpec()
    d = np.full(72, 300, dtype=np.uint16)
    one = build_observation(spec, [1.0, 2.0], 0.3, [5.0, 5.0], d, 5.0, 0.0, 20, 1000)
    batch = build_observation(
        spec, np.array([[1.0, 2.0]]), np.array([0.3]), np.array([[5.0, 5.0]]), d[None, :],
        5.0, 0.0, 20, 1000,
    )
    assert one.shape == (1, spec.size())
    np.testing.assert_array_equal(one, batch)


def test_observation_lies_within_low_high():
    spec = ObservationSpec(num_beams=24, max_range_m=6.0)
    rng = np.random.default_rng(9)
    n = 256
    d = rng.integers(0, 65536, size=(n, 72)).astype(np.uint16)
    obs = build_observation(
        spec, rng.uniform(-50, 80, (n, 2)), rng.uniform(-20, 20, n), rng.uniform(0, 30, (n, 2)),
        d, 5.0, 0.0, 20, 1200,
    )
    lo, hi = spec.low(), spec.high()
    assert lo.shape == hi.shape == (spec.size(),) and lo.dtype == np.float32
    assert np.all(obs >= lo) and np.all(obs <= hi)
    assert lo[0] == -1.0 and hi[0] == 1.0 and hi[1] == 2.0


def test_observation_rejects_mismatched_batches_and_non_finite_poses():
    spec = ObservationSpec()
    d = np.zeros((2, 72), dtype=np.uint16)
    with pytest.raises(ValueError, match="N = 3"):
        build_observation(spec, np.zeros((3, 2)), np.zeros(3), np.zeros(2), d, 5.0, 0.0, 20, 1000)
    with pytest.raises(ValueError, match="finite"):
        build_observation(
            spec, np.array([[np.nan, 0.0], [0.0, 0.0]]), np.zeros(2), np.zeros(2), d,
            5.0, 0.0, 20, 1000,
        )


def test_version_2_appends_the_body_frame_velocity():
    spec = ObservationSpec(version=2)
    assert spec.size() == 40
    d = np.full((3, 72), 500, dtype=np.uint16)
    pos, goal = np.zeros((3, 2)), np.array([10.0, 0.0])
    # north-facing flying north; east-facing flying north (= to its left); south-west-facing
    # flying 4 m/s north-east (backwards, beyond the clip)
    yaw = np.array([0.0, math.pi / 2, -3 * math.pi / 4])
    vel = np.array([[1.0, 0.0], [1.0, 0.0], [4.0 / math.sqrt(2), 4.0 / math.sqrt(2)]])
    obs = build_observation(spec, pos, yaw, goal, d, 5.0, 0.0, 20, 1000, vel_ne_m_s=vel)
    v1 = build_observation(ObservationSpec(), pos, yaw, goal, d, 5.0, 0.0, 20, 1000)
    np.testing.assert_array_equal(obs[:, :38], v1)  # version 1's layout first, unchanged
    np.testing.assert_allclose(obs[0, 38:], [0.5, 0.0], atol=1e-7)  # 1 m/s forward / 2 m/s
    np.testing.assert_allclose(obs[1, 38:], [0.0, -0.5], atol=1e-7)  # north is to its left
    np.testing.assert_allclose(obs[2, 38:], [-1.5, 0.0], atol=1e-6)  # -2 clipped to -1.5
    lo, hi = spec.low(), spec.high()
    assert np.all(obs >= lo) and np.all(obs <= hi) and lo[-1] == -1.5 and hi[-1] == 1.5


def test_version_2_needs_a_finite_velocity():
    spec = ObservationSpec(version=2)
    d = np.full((1, 72), 500, dtype=np.uint16)
    with pytest.raises(ValueError, match="vel_ne_m_s"):
        build_observation(spec, np.zeros((1, 2)), np.zeros(1), np.ones(2), d, 5.0, 0.0, 20, 1000)
    with pytest.raises(ValueError, match="finite"):
        build_observation(spec, np.zeros((1, 2)), np.zeros(1), np.ones(2), d, 5.0, 0.0, 20, 1000,
                          vel_ne_m_s=np.array([[np.nan, 0.0]]))


# ----------------------------------------------------------------------------- spec


def test_spec_json_round_trip():
    spec = ObservationSpec(num_beams=72, max_range_m=8.0, distance_scale_m=20.0, distance_clip=1.5)
    back = ObservationSpec.from_json(json.loads(json.dumps(spec.to_json())))
    assert back == spec and back.size() == 74
    assert spec.describe_mismatch(back) is None
    assert "num_beams" in ObservationSpec().describe_mismatch(spec)


def test_version_2_spec_json_round_trip_and_mismatch():
    spec = ObservationSpec(version=2, velocity_scale_m_s=1.5)
    data = json.loads(json.dumps(spec.to_json()))
    assert data["velocity_frame"] == "body FRD: + forward, + right"
    back = ObservationSpec.from_json(data)
    assert back == spec and back.size() == 40
    assert "version" in ObservationSpec().describe_mismatch(spec)
    assert "velocity_scale_m_s" in ObservationSpec(version=2).describe_mismatch(spec)
    lacking = {k: v for k, v in data.items() if k != "velocity_clip"}
    with pytest.raises(ValueError, match="velocity_clip"):
        ObservationSpec.from_json(lacking)
    with pytest.raises(ValueError, match="velocity_frame"):
        ObservationSpec.from_json({**data, "velocity_frame": "local NED"})


def test_spec_json_refuses_other_rules():
    data = ObservationSpec().to_json()
    with pytest.raises(ValueError, match="kind"):
        ObservationSpec.from_json({**data, "kind": "x"})
    with pytest.raises(ValueError, match="version"):
        ObservationSpec.from_json({**data, "version": 7})
    with pytest.raises(ValueError, match="unknown_beam_range_m"):
        ObservationSpec.from_json({**data, "unknown_beam_range_m": 10.0})
    missing = dict(data)
    del missing["num_beams"]
    with pytest.raises(ValueError, match="num_beams"):
        ObservationSpec.from_json(missing)


@pytest.mark.parametrize(
    "kwargs",
    [{"num_beams": 0}, {"num_beams": 2.5}, {"max_range_m": 0.0}, {"distance_scale_m": -1.0},
     {"distance_clip": float("inf")}, {"version": 3}, {"version": 2, "velocity_scale_m_s": 0.0},
     {"version": 2, "velocity_clip": -1.0}],
)
def test_spec_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        ObservationSpec(**kwargs)
