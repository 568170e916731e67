"""Moving-obstacle perception (autonomy.perception): scan segments and tracks of people.

Scans are real ones: the simulator's lidar (simvehicle.lidar.cast, exact ray casting, then
the OBSTACLE_DISTANCE view the runtime receives) over a room rebuilt at every scan time with
each walker as a vertical cylinder of radius 0.25 m, at 10 Hz. Ground truth is the walkers'
own state. Everything is seeded and deterministic.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from autonomy.perception import (
    MovingObstacleTracker,
    Track,
    TrackerConfig,
    cv_process_noise,
    cv_transition,
    person_candidates,
    scan_points,
    segment_scan,
)
from autonomy.safety import RangeScan
from simvehicle.lidar import LidarConfig, cast, to_obstacle_distance
from simvehicle.world.geometry import Box, Cylinder, Geometry

LIDAR_72 = LidarConfig(num_beams=72, rays_per_beam=4)
LIDAR_36 = LidarConfig(num_beams=36)  # today's policies: one ray per 10 deg sector
DT_S = 0.1
WALKER_RADIUS_M = 0.25
MATCH_M = 0.75  # a track this close to a walker's centre is that walker's

Pose = tuple[tuple[float, float], float]  # ([north, east] m, yaw rad)
Walkers = list[tuple[float, float, float, float]]  # (n, e, v_n, v_e) per walker


# ------------------------------------------------------------------------------ simulation


def make_scan(size: tuple[float, float], boxes: tuple[Box, ...], pillars: tuple[Cylinder, ...],
              walkers: Walkers, pose: Pose, lidar: LidarConfig, t_s: float) -> RangeScan:
    people = tuple(Cylinder(n, e, WALKER_RADIUS_M) for n, e, _, _ in walkers)
    geometry = Geometry(size[0], size[1], boxes, pillars + people)
    ranges = cast(geometry, np.array([pose[0]]), np.array([pose[1]]), lidar)
    od = to_obstacle_distance(ranges, lidar)
    return RangeScan(od.distances_cm[0], od.increment_deg, od.angle_offset_deg,
                     od.max_distance_cm, t_s)


@dataclass
class Frame:
    t_s: float
    walkers: Walkers
    pose: Pose
    scan: RangeScan
    tracks: list[Track]


def simulate(walkers: Callable[[float], Walkers], steps: int, lidar: LidarConfig = LIDAR_72,
             vehicle: Callable[[float], Pose] = lambda t: ((10.0, 10.0), 0.0),
             size: tuple[float, float] = (20.0, 20.0), boxes: tuple[Box, ...] = (),
             pillars: tuple[Cylinder, ...] = (), tracker: MovingObstacleTracker | None = None,
             ) -> tuple[MovingObstacleTracker, list[Frame]]:
    tracker = tracker or MovingObstacleTracker()
    frames = []
    for k in range(steps):
        t = k * DT_S
        w, pose = walkers(t), vehicle(t)
        scan = make_scan(size, boxes, pillars, w, pose, lidar, t)
        frames.append(Frame(t, w, pose, scan, tracker.update(scan, pose[0], pose[1], t)))
    return tracker, frames


def straight(start_ne: tuple[float, float], vel_ne: tuple[float, float]
             ) -> Callable[[float], tuple[float, float, float, float]]:
    return lambda t: (start_ne[0] + vel_ne[0] * t, start_ne[1] + vel_ne[1] * t, *vel_ne)


def nearest(tracks: list[Track], walker: tuple[float, ...], moving_only: bool = False
            ) -> Track | None:
    """The confirmed (moving) track nearest the walker, within MATCH_M."""
    best, best_d = None, MATCH_M
    for tr in tracks:
        if not tr.confirmed or (moving_only and not tr.moving):
            continue
        d = math.hypot(tr.pos_ne_m[0] - walker[0], tr.pos_ne_m[1] - walker[1])
        if d <= best_d:
            best, best_d = tr, d
    return best


def velocity_errors(frames: list[Frame], index: int = 0, seen_s: float = 1.0) -> np.ndarray:
    """Velocity error (m/s) of walker ``index``'s track in each frame where the track has
    been seen for at least ``seen_s``."""
    errs = []
    for f in frames:
        w = f.walkers[index]
        tr = nearest(f.tracks, w)
        if tr is not None and tr.age_s >= seen_s:
            errs.append(math.hypot(tr.vel_ne_m_s[0] - w[2], tr.vel_ne_m_s[1] - w[3]))
    return np.array(errs)


# ------------------------------------------------------------------------------ segments


def hand_scan(ranges_cm: dict[int, int], size: int = 72, increment_deg: float = 5.0,
              t_s: float = 0.0) -> RangeScan:
    """A scan with the given elements (index -> cm), the others free."""
    d = np.full(size, 1001, dtype=np.uint16)
    for i, v in ranges_cm.items():
        d[i] = v
    return RangeScan(d, increment_deg, 0.0, 1000.0, t_s)


def test_scan_points_follow_the_frame_conventions():
    # element 0 straight ahead, element 18 (90 deg) to the right; 65535 and free give none
    scan = hand_scan({0: 200, 18: 300, 30: 65535})
    pts, idx = scan_points(scan, [1.0, 2.0], 0.0)  # facing north: right is east
    assert idx.tolist() == [0, 18]
    np.testing.assert_allclose(pts, [[3.005, 2.0], [1.0, 5.005]], atol=1e-9)
    pts, _ = scan_points(scan, [1.0, 2.0], math.pi / 2)  # facing east: right is south
    np.testing.assert_allclose(pts, [[1.0, 4.005], [-2.005, 2.0]], atol=1e-9)
    assert scan_points(hand_scan({}), [0.0, 0.0], 0.0)[0].shape == (0, 2)


def test_segments_split_at_range_jumps_and_flag_what_is_hidden():
    wall = {i: 400 for i in range(10, 21)}
    scan = hand_scan({**wall, 14: 200, 15: 200})  # something nearer in front of a wall
    segs = segment_scan(scan, [0.0, 0.0], 0.0)
    assert [s.element_indices.tolist() for s in segs] == [
        [10, 11, 12, 13], [14, 15], [16, 17, 18, 19, 20]]
    left, near, right = segs
    assert (left.occluded_start, left.occluded_end) == (False, True)  # hidden behind `near`
    assert (near.occluded_start, near.occluded_end) == (False, False)
    assert (right.occluded_start, right.occluded_end) == (True, False)
    assert near.nearest_range_m == pytest.approx(2.005)
    assert near.width_m == pytest.approx(2 * 2.005 * math.sin(math.radians(2.5)), rel=1e-6)
    # an unknown neighbour hides an end as well
    segs = segment_scan(hand_scan({5: 300, 6: 65535}), [0.0, 0.0], 0.0)
    assert (segs[0].occluded_start, segs[0].occluded_end) == (False, True)


def test_a_segment_across_the_nose_wraps_and_36_sectors_use_36_elements():
    # 36 sectors of 10 deg carried in 72 elements (36..71 unknown): 35 is next to 0
    d = np.full(72, 65535, dtype=np.uint16)
    d[:36] = 1001
    d[[35, 0, 1]] = 300
    segs = segment_scan(RangeScan(d, 10.0, 0.0, 1000.0, 0.0), [0.0, 0.0], 0.0)
    assert len(segs) == 1 and segs[0].element_indices.tolist() == [35, 0, 1]
    assert not segs[0].occluded


@pytest.mark.parametrize("lidar, range_m, bearing_deg", [
    (LIDAR_72, 3.0, 17.0), (LIDAR_72, 7.0, 15.0), (LIDAR_36, 2.5, 23.0)])
def test_a_person_is_a_candidate_centred_on_the_cylinder(lidar, range_m, bearing_deg):
    b = math.radians(bearing_deg)
    person = (3.0 + range_m * math.cos(b), 3.0 + range_m * math.sin(b), 0.0, 0.0)
    scan = make_scan((14.0, 14.0), (), (), [person], ((3.0, 3.0), 0.0), lidar, 0.0)
    cands = person_candidates(segment_scan(scan, [3.0, 3.0], 0.0), [3.0, 3.0])
    whole = [c for c in cands if not c.partial]  # pieces of wall are partly seen
    assert len(whole) == 1
    c = whole[0]
    err = c.centre_ne_m - np.array(person[:2])
    los = np.array([math.cos(c.bearing_rad), math.sin(c.bearing_rad)])
    # nearest range + radius: the centre's range (one ray per sector hits it off-centre)
    assert abs(err @ los) < (0.03 if lidar.rays_per_beam > 1 else 0.1)
    assert abs(err[0] * los[1] - err[1] * los[0]) <= range_m * math.radians(
        360.0 / min(lidar.num_beams, 72)) / 2  # within half an element across
    if range_m >= 7.0:  # far, centred on an element of 5 deg: that element alone sees it
        assert c.segment.element_indices.tolist() == [3] and c.segment.width_m == 0.0


def test_walls_are_not_candidates():
    scan = make_scan((12.0, 12.0), (), (), [], ((4.0, 5.0), 0.3), LIDAR_72, 0.0)
    segs = segment_scan(scan, [4.0, 5.0], 0.3)
    assert segs and person_candidates(segs, [4.0, 5.0]) == []


# ------------------------------------------------------------------------------ walkers


@pytest.mark.parametrize("speed_m_s", [1.0, 1.2, 1.4])
def test_a_walker_crossing_in_front_is_one_moving_track_with_its_velocity(speed_m_s):
    walker = straight((13.0, 4.0), (0.0, speed_m_s))  # 3 m ahead, crossing left to right
    steps = int(12.0 / speed_m_s / DT_S)
    _, frames = simulate(lambda t: [walker(t)], steps)
    ids = Counter()
    for f in frames:
        moving = [tr for tr in f.tracks if tr.moving]
        assert len(moving) <= 1
        for tr in moving:
            assert math.dist(tr.pos_ne_m, f.walkers[0][:2]) < MATCH_M
            ids[tr.id] += 1
    assert len(ids) == 1
    errs = velocity_errors(frames)
    assert errs.size >= steps - 20
    assert np.median(errs) <= 0.2
    on = [nearest(f.tracks, f.walkers[0]) for f in frames[15:]]
    assert np.mean([tr is not None and tr.moving for tr in on]) >= 0.9


@pytest.mark.parametrize("name, walker", [
    ("head-on", straight((19.0, 11.0), (-1.2, 0.0))),  # towards the flying vehicle
    ("overtaking", straight((1.0, 9.0), (1.4, 0.0))),  # from behind, past it, away ahead
])
def test_head_on_and_overtaking_walkers_are_tracked(name, walker):
    vehicle = lambda t: ((4.0 + 0.5 * t, 10.0), 0.0)  # noqa: E731 - flying north at 0.5 m/s
    _, frames = simulate(lambda t: [walker(t)], 110, vehicle=vehicle)
    visible = [f for f in frames
               if 0.8 < math.dist(f.pose[0], f.walkers[0][:2]) < 9.0 and f.t_s >= 1.5]
    errs = velocity_errors(visible)
    assert errs.size >= 0.8 * len(visible), name
    assert np.median(errs) <= 0.25, name
    assert np.mean([nearest(f.tracks, f.walkers[0], moving_only=True) is not None
                    for f in visible]) >= 0.85, name
    assert all(math.dist(tr.pos_ne_m, f.walkers[0][:2]) < MATCH_M
               for f in frames for tr in f.tracks if tr.moving), name


def test_two_walkers_passing_each_other_keep_their_ids():
    a = straight((13.0, 4.0), (0.0, 1.2))  # nearer, left to right
    b = straight((14.0, 16.0), (0.0, -1.2))  # 1 m farther, right to left: passes behind a
    _, frames = simulate(lambda t: [a(t), b(t)], 100)
    for k in (0, 1):
        ids = [tr.id for f in frames if (tr := nearest(f.tracks, f.walkers[k])) is not None]
        before = Counter(ids[: len(ids) // 3]).most_common(1)[0][0]
        after = Counter(ids[-len(ids) // 3:]).most_common(1)[0][0]
        assert before == after, f"walker {k} changed track"
        assert ids.count(before) >= 0.8 * len(ids)
    ids_a = Counter(tr.id for f in frames if (tr := nearest(f.tracks, f.walkers[0])))
    ids_b = Counter(tr.id for f in frames if (tr := nearest(f.tracks, f.walkers[1])))
    assert ids_a.most_common(1)[0][0] != ids_b.most_common(1)[0][0]


def seen_by_scan(f: Frame, index: int = 0) -> bool:
    """Some return of the frame's scan lies on walker ``index`` (within 0.1 m of it)."""
    pts, _ = scan_points(f.scan, *f.pose)
    w = f.walkers[index]
    return bool(np.any(np.hypot(pts[:, 0] - w[0], pts[:, 1] - w[1]) <= WALKER_RADIUS_M + 0.1))


def test_a_walker_that_stops_stays_tracked_goes_static_and_is_deleted_out_of_view():
    # 3 m ahead: walks 3 s, stands 4 s, walks on behind a screen and out of range
    def walker(t: float) -> Walkers:
        if t < 3.0:
            return [(13.0, 6.0 + t, 0.0, 1.0)]
        if t < 7.0:
            return [(13.0, 9.0, 0.0, 0.0)]
        return [(13.0, min(9.0 + (t - 7.0), 19.0), 0.0, 1.0 if t < 17.0 else 0.0)]

    screen = (Box(11.5, 14.0, 0.2, 4.0),)  # 1.5 m ahead, from 4 m to 8 m right
    tracker, frames = simulate(walker, 200, vehicle=lambda t: ((10.0, 8.0), 0.0), boxes=screen)
    at = {round(f.t_s, 1): f for f in frames}
    walking = nearest(at[2.5].tracks, at[2.5].walkers[0])
    assert walking is not None and walking.moving
    for t in np.arange(3.0, 7.0, DT_S):  # the same track throughout the stop
        f = at[round(t, 1)]
        tr = nearest(f.tracks, f.walkers[0])
        assert tr is not None and tr.id == walking.id
        if t >= 5.0:  # at most 2 s after it stopped: not moving
            assert not tr.moving and tr.speed_m_s < 0.3
    again = nearest(at[10.0].tracks, at[10.0].walkers[0], moving_only=True)
    assert again is not None and again.id == walking.id
    hidden_from = max(f.t_s for f in frames if seen_by_scan(f)) + DT_S
    assert 13.0 < hidden_from < 17.0
    gone = [f.t_s for f in frames if not any(tr.id == walking.id for tr in f.tracks)]
    assert gone and hidden_from < gone[0] <= hidden_from + tracker.config.delete_after_s + 0.5
    # what is left is static: the screen's end (a track, never moving), nothing by the walker
    assert not any(tr.moving or math.dist(tr.pos_ne_m, frames[-1].walkers[0][:2]) < 3.0
                   for tr in tracker.tracks)


def test_a_walker_merged_into_a_wall_does_not_update_its_track():
    # walks north to the far wall (8 m off) and stands against it: its returns join the wall's
    walker = lambda t: [(min(11.0 + t, 15.73), 10.5, 1.0 if t < 4.73 else 0.0, 0.0)]  # noqa: E731
    tracker, frames = simulate(walker, 100, vehicle=lambda t: ((8.0, 10.0), 0.0),
                               size=(16.0, 20.0))
    seen = [f for f in frames if nearest(f.tracks, f.walkers[0]) is not None]
    assert seen and seen[0].t_s < 1.5
    last_seen = max(tr.last_seen_s for f in frames for tr in f.tracks)
    assert last_seen < 5.5  # nothing updated once it stands against the wall
    assert tracker.tracks == []  # and nothing is left on the wall


# ------------------------------------------------------------------------------ statics

ROOM = (20.0, 14.0)
DOOR_WALL = (Box(4.775, 6.0, 9.55, 0.2), Box(15.225, 6.0, 9.55, 0.2))  # 0.9 m door at n=10
PILLAR_BOXES = (Box(10.0, 10.5, 0.4, 0.4), Box(5.0, 11.5, 0.6, 0.3, 0.5))
PILLAR_CYLINDERS = (Cylinder(14.0, 9.0, 0.3), Cylinder(16.0, 3.0, 0.15), Cylinder(7.0, 3.5, 0.2))
PILLAR_CENTRES = [(b.center_n_m, b.center_e_m) for b in PILLAR_BOXES] + [
    (c.center_n_m, c.center_e_m) for c in PILLAR_CYLINDERS]


JAMBS = [(9.55, 6.0), (10.45, 6.0)]


def fly_by(east_m: float, speed_m_s: float, yaw_rate_rad_s: float
           ) -> tuple[Callable[[float], Pose], int]:
    """Fly north (speed > 0) or south along ``east_m`` between n = 1.5 and 18.5, then hover
    (and turn) for 3 s."""
    start = 1.5 if speed_m_s > 0 else 18.5
    duration = 17.0 / abs(speed_m_s)
    return (lambda t: ((start + speed_m_s * min(t, duration), east_m), yaw_rate_rad_s * t),
            int(duration / DT_S) + 30)


@pytest.mark.parametrize("lidar, east_m, speed_m_s, yaw_rate", [
    (LIDAR_72, 7.0, 1.0, 0.0),  # 0.9 m past the door wall
    (LIDAR_72, 8.0, 2.0, 0.0),
    (LIDAR_72, 4.0, 1.0, 0.3),  # the other side, turning
    (LIDAR_72, 8.5, -1.5, 0.0),
    (LIDAR_72, 6.8, -0.7, -0.5),
    (LIDAR_36, 7.0, 1.0, 0.0),
    (LIDAR_36, 4.0, -1.5, 0.0),
    (LIDAR_36, 8.0, 1.0, 0.3),
])
def test_flying_past_walls_a_door_and_pillars_gives_no_moving_track(
        lidar, east_m, speed_m_s, yaw_rate):
    vehicle, steps = fly_by(east_m, speed_m_s, yaw_rate)
    _, frames = simulate(lambda t: [], steps, lidar, vehicle, ROOM, DOOR_WALL + PILLAR_BOXES,
                         PILLAR_CYLINDERS)
    assert not any(tr.moving for f in frames for tr in f.tracks)
    # no track is left on a wall: the static tracks left are on pillars or a door jamb
    for tr in frames[-1].tracks:
        assert min(math.dist(tr.pos_ne_m, c) for c in PILLAR_CENTRES + JAMBS) < 0.6, tr


def test_mover_elements_mark_the_walker_and_none_of_the_wall():
    walker = straight((15.0, 6.0), (0.0, 1.2))  # 5 m ahead, 5 m in front of the north wall
    tracker = MovingObstacleTracker()
    marked_frames = 0
    for k in range(60):
        t = k * DT_S
        w = [walker(t)]
        scan = make_scan((20.0, 20.0), (), (), w, ((10.0, 10.0), 0.0), LIDAR_72, t)
        pts, idx = scan_points(scan, [10.0, 10.0], 0.0)
        # an element's point is its sector's nearest return placed on the sector's centre
        # line: up to half a sector (0.22 m at 5 m) beside the person's surface
        on_walker = idx[np.hypot(*(pts - w[0][:2]).T) <= 0.5]
        if k >= 20:  # the next scan, before it updates the tracker: predicted association
            fresh = tracker.mover_elements(scan, [10.0, 10.0], 0.0)
            assert set(np.flatnonzero(fresh)) == set(on_walker)
        tracker.update(scan, [10.0, 10.0], 0.0, t)
        mask = tracker.mover_elements(scan, [10.0, 10.0], 0.0)
        assert mask.shape == (72,) and mask.dtype == bool
        far = idx[np.hypot(*(pts - w[0][:2]).T) > 0.6]
        assert not mask[far].any()  # never the wall's
        if tracker.moving_tracks():
            assert set(np.flatnonzero(mask)) == set(on_walker)
            marked_frames += 1
    assert marked_frames >= 45


# ------------------------------------------------------------------------------ many walkers


def bouncing_walkers(seed: int, count: int, size: tuple[float, float], steps: int,
                     avoid_ne: tuple[float, float]) -> list[np.ndarray]:
    """Straight-line walkers at 0.8-1.5 m/s bouncing off the room walls (0.5 m in); per
    step an array (count, 4) of [n, e, v_n, v_e]."""
    rng = np.random.default_rng(seed)
    pos = []
    while len(pos) < count:
        p = rng.uniform([1.0, 1.0], [size[0] - 1.0, size[1] - 1.0])
        if math.dist(p, avoid_ne) > 1.5:
            pos.append(p)
    pos = np.array(pos)
    heading = rng.uniform(0.0, 2 * math.pi, count)
    vel = rng.uniform(0.8, 1.5, count)[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)
    out = []
    for _ in range(steps):
        out.append(np.hstack([pos, vel]))
        pos = pos + vel * DT_S
        for axis in (0, 1):
            low, high = pos[:, axis] < 0.5, pos[:, axis] > size[axis] - 0.5
            vel[low | high, axis] *= -1.0
            pos[low, axis] = 1.0 - pos[low, axis]
            pos[high, axis] = 2 * (size[axis] - 0.5) - pos[high, axis]
    return out


def precision_recall(lidar: LidarConfig, seed: int, radius_m: float = 6.0
                     ) -> tuple[float, float, float]:
    """(precision, recall, median velocity error) of moving tracks over 30 s with 4 walkers.

    Precision: moving tracks matched one-to-one to a walker within MATCH_M, over all moving
    tracks. Recall: over the walkers within ``radius_m`` that the scan has seen (a return
    within 0.1 m of the walker's surface) in each of the last 10 scans, those matched."""
    size, pose = (20.0, 20.0), ((10.0, 10.0), 0.0)
    truth = bouncing_walkers(seed, 4, size, 300, pose[0])
    tracker = MovingObstacleTracker()
    seen_hist, tp, fp, eligible, hits, verr = [], 0, 0, 0, 0, []
    for k, w in enumerate(truth):
        scan = make_scan(size, (), (), [tuple(x) for x in w], pose, lidar, k * DT_S)
        moving = [tr for tr in tracker.update(scan, pose[0], pose[1], k * DT_S) if tr.moving]
        pts, _ = scan_points(scan, pose[0], pose[1])
        dist = np.hypot(*(pts[:, None, :] - w[None, :, :2]).transpose(2, 0, 1))
        seen_hist.append((dist <= WALKER_RADIUS_M + 0.1).any(axis=0))
        matched = {}
        if moving:
            d = np.array([[math.dist(tr.pos_ne_m, x[:2]) for x in w] for tr in moving])
            rows, cols = linear_sum_assignment(d)
            matched = {j: moving[i] for i, j in zip(rows, cols, strict=True) if d[i, j] <= MATCH_M}
        tp, fp = tp + len(matched), fp + len(moving) - len(matched)
        if k < 10:
            continue
        steady = np.all(seen_hist[-10:], axis=0) & (np.hypot(*(w[:, :2] - pose[0]).T) <= radius_m)
        for j in np.flatnonzero(steady):
            eligible += 1
            if j in matched:
                hits += 1
                verr.append(math.dist(matched[j].vel_ne_m_s, w[j, 2:]))
    assert eligible >= 50 and tp + fp > 0
    return tp / (tp + fp), hits / eligible, float(np.median(verr))


@pytest.mark.parametrize("seed", [0, 1])
def test_moving_tracks_of_many_walkers_have_high_precision_and_recall(seed):
    precision, recall, verr = precision_recall(LIDAR_72, seed)
    assert precision >= 0.9
    assert recall >= 0.8
    assert verr <= 0.2


# ------------------------------------------------------------------------------ 36 sectors


@pytest.mark.parametrize("lateral_m", [2.5, 3.0, 3.5])
def test_a_36_sector_scan_tracks_a_walker_within_4_m(lateral_m):
    # one ray per 10 deg sector: a person beyond ~2.9 m falls between rays at times, and its
    # bearing is known to a sector, so the velocity bound is looser than with 72 sectors of
    # 4 rays (0.2 m/s): 0.3 m/s. Measured medians crossing at 1.2 m/s, 2.5 / 3.0 / 3.5 m
    # ahead: 0.17 / 0.19 / 0.17 m/s (90th percentiles 0.32 / 0.37 / 0.28 m/s).
    walker = straight((10.0 + lateral_m, 6.0), (0.0, 1.2))
    _, frames = simulate(lambda t: [walker(t)], 67, LIDAR_36)
    errs = velocity_errors(frames)
    assert errs.size >= 40
    assert np.median(errs) <= 0.3
    near = [f for f in frames[15:] if math.dist(f.pose[0], f.walkers[0][:2]) <= 4.0]
    assert np.mean([nearest(f.tracks, f.walkers[0]) is not None for f in near]) >= 0.9
    assert not any(tr.moving and math.dist(tr.pos_ne_m, f.walkers[0][:2]) > MATCH_M
                   for f in frames for tr in f.tracks)


# ------------------------------------------------------------------------------ the filter


def test_the_filter_has_the_documented_shapes_and_prediction():
    walker = straight((13.0, 4.0), (0.0, 1.2))
    tracker, _ = simulate(lambda t: [walker(t)], 30)
    (state,) = [s for s in tracker._states if s.confirmed]
    kf = state.kf
    assert isinstance(kf, KalmanFilter)
    assert (kf.x.shape, kf.P.shape, kf.H.shape, kf.R.shape) == ((4, 1), (4, 4), (2, 4), (2, 2))
    (track,) = tracker.moving_tracks()
    assert track.cov.shape == (4, 4) and track.pos_ne_m.shape == (2,)
    np.testing.assert_allclose(track.cov, track.cov.T)
    assert np.all(np.linalg.eigvalsh(track.cov) > 0)
    with pytest.raises(ValueError):
        track.pos_ne_m[0] = 0.0  # snapshots are read-only
    # predict() is the filter's own prediction, for one horizon and for several
    x, p = kf.get_prediction(F=cv_transition(1.5), Q=cv_process_noise(1.5, 0.5))
    pos, cov = tracker.predict(track, 1.5)
    np.testing.assert_allclose(pos, x[:2, 0])
    np.testing.assert_allclose(cov, p[:2, :2])
    many_pos, many_cov = tracker.predict(track, np.array([0.0, 0.5, 1.5]))
    assert many_pos.shape == (3, 2) and many_cov.shape == (3, 2, 2)
    np.testing.assert_allclose(many_pos[0], track.pos_ne_m)
    np.testing.assert_allclose(many_cov[2], cov)


def test_the_filter_is_not_overconfident():
    # the measurement errors are quantisation, not gaussian: the check is one-sided, the
    # mean normalised estimation error squared stays below the 2-dof mean (2) with margin
    nees = []
    for speed in (1.0, 1.4):
        walker = straight((13.0, 4.0), (0.0, speed))
        _, frames = simulate(lambda t, w=walker: [w(t)], 80)
        for f in frames:
            tr = nearest(f.tracks, f.walkers[0])
            if tr is not None and tr.age_s >= 1.0:
                e = np.array(f.walkers[0][:2]) - tr.pos_ne_m
                nees.append(e @ np.linalg.solve(tr.cov[:2, :2], e))
    assert len(nees) > 100 and np.mean(nees) < 3.0


# ------------------------------------------------------------------------------ bad input


def test_bad_input_is_refused_with_a_clear_error_and_changes_nothing():
    tracker = MovingObstacleTracker()
    walker = straight((13.0, 4.0), (0.0, 1.2))
    for k in range(10):
        scan = make_scan((20.0, 20.0), (), (), [walker(k * DT_S)], ((10.0, 10.0), 0.0),
                         LIDAR_72, k * DT_S)
        tracker.update(scan, [10.0, 10.0], 0.0, k * DT_S)
    before = [(tr.id, tr.hits, tr.pos_ne_m.tolist()) for tr in tracker.tracks]
    good = RangeScan(scan.distances_cm, 5.0, 0.0, 1000.0, 1.0)
    cases = [
        ((good, [math.nan, 10.0], 0.0, 1.0), "finite"),
        ((good, [10.0, 10.0, 0.0], 0.0, 1.0), "shape"),
        ((good, [10.0, 10.0], math.inf, 1.0), "yaw_rad"),
        ((good, [10.0, 10.0], "north", 1.0), "yaw_rad"),
        ((good, [10.0, 10.0], 0.0, 0.5), "backwards"),
        ((good, [10.0, 10.0], 0.0, math.nan), "t_s"),
        ((RangeScan(scan.distances_cm.reshape(8, 9), 5.0, 0.0, 1000.0, 1.0), [10.0, 10.0], 0.0,
          1.0), "1-D"),
        ((RangeScan(scan.distances_cm, -5.0, 0.0, 1000.0, 1.0), [10.0, 10.0], 0.0, 1.0),
         "increment"),
        ((RangeScan(scan.distances_cm, 5.0, 0.0, math.nan, 1.0), [10.0, 10.0], 0.0, 1.0),
         "max_distance"),
        ((object(), [10.0, 10.0], 0.0, 1.0), "RangeScan"),
    ]
    for args, words in cases:
        with pytest.raises(ValueError, match=words):
            tracker.update(*args)
    assert [(tr.id, tr.hits, tr.pos_ne_m.tolist()) for tr in tracker.tracks] == before
    with pytest.raises(ValueError, match="finite"):
        tracker.mover_elements(good, [10.0, math.nan], 0.0)
    with pytest.raises(ValueError, match="shape"):
        segment_scan(good, np.zeros((1, 2)), 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        tracker.predict(tracker.tracks[0], -1.0)
    for bad in ({"gate_probability": 1.0}, {"confirm_hits": 0}, {"accel_psd_m2_s3": -1.0},
                {"max_width_m": math.nan}, {"moving_on_updates": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrackerConfig(**bad)
    with pytest.raises(ValueError, match="TrackerConfig"):
        MovingObstacleTracker({"gate_probability": 0.99})
    tracker.reset()
    assert tracker.tracks == [] and tracker.update(good, [10.0, 10.0], 0.0, 0.0) != []
