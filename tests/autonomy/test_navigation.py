"""The navigation layer: occupancy map, cost grid + A*, navigator (autonomy.navigation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from autonomy.navigation import (
    STATUS_UNREACHABLE,
    CostGrid,
    Navigator,
    NavigatorConfig,
    OccupancyGrid,
    OccupancyGridConfig,
    PlannerConfig,
    astar,
    decode_map,
)

UNKNOWN = 65535
MAX_CM = 1000.0  # 10 m range: "free" is 1001


def scan(**sectors: int) -> np.ndarray:
    """A 36-sector (10 deg) scan, all unknown except ``s<k>=cm``."""
    d = np.full(36, UNKNOWN, dtype=np.uint16)
    for k, v in sectors.items():
        d[int(k[1:])] = v
    return d


def value_at(grid: OccupancyGrid, n: float, e: float) -> float:
    i, j = grid.cell_of([n, e])
    return float(grid.log_odds[i, j])


# ---------------------------------------------------------------------------- map
def test_a_known_scan_from_a_known_pose_gives_the_known_cells():
    g = OccupancyGrid(OccupancyGridConfig(resolution_m=0.2, join_gap_m=0.0))
    # facing north, sector 0 sees a surface 3.0 m ahead, sector 9 (90 deg right = east) 2.0 m
    g.update([0.1, 0.1], 0.0, scan(s0=300, s9=200), 10.0, 0.0, MAX_CM)
    cfg = g.config
    assert value_at(g, 3.1, 0.1) == pytest.approx(cfg.log_odds_hit)  # the hit
    assert value_at(g, 0.1, 2.1) == pytest.approx(cfg.log_odds_hit)
    for n in np.arange(0.1, 2.8, 0.2):  # crossed: free, once per scan
        assert value_at(g, n, 0.1) == pytest.approx(cfg.log_odds_free)
    for n in (3.5, 5.0, 9.9):  # rays stop at hits: beyond stays unknown
        assert value_at(g, n, 0.1) == 0.0
    # cells no beam crossed stay unknown
    assert value_at(g, -2.0, -2.0) == 0.0 and value_at(g, 1.5, 1.5) == 0.0
    assert g.occupied().sum() == 2
    # a second identical scan: still one update per cell, clamped eventually
    for _ in range(10):
        g.update([0.1, 0.1], 0.0, scan(s0=300, s9=200), 10.0, 0.0, MAX_CM)
    assert value_at(g, 3.1, 0.1) == pytest.approx(cfg.log_odds_max)
    assert value_at(g, 1.1, 0.1) == pytest.approx(cfg.log_odds_min)


def test_elements_of_a_tracked_person_clear_the_way_but_mark_nothing():
    g = OccupancyGrid(OccupancyGridConfig(resolution_m=0.2, join_gap_m=1.5))
    movers = np.zeros(36, dtype=bool)
    movers[0] = True  # sector 0 sees a walking person 3 m ahead; sector 9 a wall
    for _ in range(5):
        g.update([0.1, 0.1], 0.0, scan(s0=300, s9=200), 10.0, 0.0, MAX_CM, movers=movers)
    assert value_at(g, 3.1, 0.1) == 0.0  # not a wall
    assert value_at(g, 1.1, 0.1) < 0.0  # the way to it is still seen free
    assert value_at(g, 0.1, 2.1) > g.config.occupied_above  # the wall is
    with pytest.raises(ValueError, match="one entry per scan element"):
        g.update([0.1, 0.1], 0.0, scan(s0=300), 10.0, 0.0, MAX_CM, movers=movers[:10])


def test_unknown_beams_change_nothing_and_free_beams_clear_to_max_range():
    g = OccupancyGrid()
    g.update([5.0, 5.0], 0.3, np.full(36, UNKNOWN, dtype=np.uint16), 10.0, 0.0, MAX_CM)
    assert not g.log_odds.any()
    g.update([5.0, 5.0], 0.0, scan(s18=1001), 10.0, 0.0, MAX_CM)  # south: nothing in range
    assert value_at(g, -4.7, 5.0) < 0 and value_at(g, 1.0, 5.0) < 0
    assert not g.occupied().any()
    assert value_at(g, -5.5, 5.0) == 0.0  # past the maximum range


def test_yaw_and_sector_angles_follow_the_body_frame():
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=0.0))
    # yaw 90 deg (facing east); sector 9 = 90 deg clockwise from the nose = south
    g.update([0.0, 0.0], math.pi / 2, scan(s9=250), 10.0, 0.0, MAX_CM)
    i, j = np.argwhere(g.occupied())[0]
    assert g.center_of([i, j]) == pytest.approx([-2.5, 0.0], abs=0.15)


def test_the_map_grows_keeps_what_it_knew_and_stays_bounded():
    cfg = OccupancyGridConfig(resolution_m=0.2, initial_size_m=20.0, grow_step_m=10.0,
                              max_size_m=60.0, join_gap_m=0.0)
    g = OccupancyGrid(cfg)
    g.update([0.0, 0.0], 0.0, scan(s0=300), 10.0, 0.0, MAX_CM)
    before = value_at(g, 3.1, 0.1)
    for n in range(0, 200, 5):  # fly 200 m north
        g.update([float(n), 0.0], 0.0, scan(s0=300), 10.0, 0.0, MAX_CM)
    assert max(g.shape) * cfg.resolution_m <= cfg.max_size_m + cfg.resolution_m
    assert g.nbytes <= (cfg.max_size_m / cfg.resolution_m + 1) ** 2 * 4
    h, w = g.shape
    lo = g.origin_ne_m
    hi = lo + np.array([h, w]) * g.res
    assert lo[0] <= 195.0 - 10.0 and hi[0] >= 195.0 + 10.0  # scrolled with the vehicle
    assert g.occupied()[g.cell_of([198.1, 0.1])[0], g.cell_of([198.1, 0.1])[1]]
    # growing within the bound keeps what the map knew, in place
    g2 = OccupancyGrid(cfg)
    g2.update([0.0, 0.0], 0.0, scan(s0=300), 10.0, 0.0, MAX_CM)
    g2.update([0.0, 0.0], math.pi, scan(s0=1001), 10.0, 0.0, MAX_CM)  # look south: grows
    g2.ensure_covers([-30.0, -5.0], [0.0, 5.0])
    assert value_at(g2, 3.1, 0.1) == pytest.approx(before)
    assert not g2.scrolled


def test_adjacent_hits_on_one_wall_are_joined_but_not_across_a_door():
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=1.5))
    # a wall 5.1 m north seen by sectors 35, 0, 1 (-10, 0, +10 deg); ranges 5.1/cos(angle)
    r = [int(510 / math.cos(math.radians(a))) for a in (-10, 0, 10)]
    g.update([0.0, 0.0], 0.0, scan(s35=r[0], s0=r[1], s1=r[2]), 10.0, 0.0, MAX_CM)
    row = [value_at(g, 5.1, e) > g.config.occupied_above for e in np.arange(-0.8, 0.81, 0.2)]
    assert all(row)  # the 0.88 m gaps between beams are filled
    g2 = OccupancyGrid(OccupancyGridConfig(join_gap_m=1.5))
    # the middle sector looks through a door (free): its neighbours are not joined
    g2.update([0.0, 0.0], 0.0, scan(s35=r[0], s0=1001, s1=r[2]), 10.0, 0.0, MAX_CM)
    assert value_at(g2, 5.1, 0.0) <= 0.0 and value_at(g2, 5.1, 0.5) <= 0.0


def test_joined_cells_stay_weak_evidence_and_direct_hits_grow_strong():
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=1.5, join_log_odds_max=1.0))
    r = [int(510 / math.cos(math.radians(a))) for a in (-10, 0, 10)]
    for _ in range(6):  # the same wall, scan after scan
        g.update([0.0, 0.0], 0.0, scan(s35=r[0], s0=r[1], s1=r[2]), 10.0, 0.0, MAX_CM)
    assert value_at(g, 5.1, 0.0) == pytest.approx(g.config.log_odds_max)  # sector 0's hit
    between = value_at(g, 5.1, 0.45)  # between sectors 0 and 1: only joined
    assert g.config.occupied_above < between <= 1.0 + 1e-6
    # two beams through that gap (a door after all) make it not occupied again
    d = int(r[1] / math.cos(math.radians(5))) + 100
    for _ in range(2):
        g.update([0.0, 0.0], math.radians(5), scan(s0=d), 10.0, 0.0, MAX_CM)
    assert value_at(g, 5.1, 0.45) <= g.config.occupied_above


def test_forget_weak_keeps_walls_and_free_space():
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=0.0))
    g.update([0.0, 0.0], 0.0, scan(s0=300, s18=500), 10.0, 0.0, MAX_CM)  # two hits, once
    for _ in range(2):
        g.update([0.0, 0.0], 0.0, scan(s18=500), 10.0, 0.0, MAX_CM)  # south: seen again
    weak, strong = value_at(g, 3.1, 0.0), value_at(g, -4.9, 0.0)
    free = value_at(g, 1.5, 0.0)
    assert weak == pytest.approx(0.85) and strong == pytest.approx(2.0) and free < 0
    assert g.forget_weak(1.35) == 1
    assert value_at(g, 3.1, 0.0) == 0.0  # unknown again
    assert value_at(g, -4.9, 0.0) == strong and value_at(g, 1.5, 0.0) == free
    assert g.became_free.tolist() == [g.cell_of([3.1, 0.0]).tolist()]
    assert g.forget_weak(1.35) == 0


def test_clear_beyond_forgets_the_far_map_only():
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=0.0))
    g.update([0.0, 0.0], 0.0, scan(s0=150, s18=800), 10.0, 0.0, MAX_CM)
    g.clear_beyond([0.0, 0.0], 3.0)
    assert value_at(g, 1.5, 0.0) > 0  # near hit kept
    assert value_at(g, -8.0, 0.0) == 0.0 and value_at(g, -5.0, 0.0) == 0.0


@pytest.mark.parametrize("bad", [dict(resolution_m=0.0), dict(resolution_m=2.0),
                                 dict(log_odds_free=0.1), dict(initial_size_m=500.0),
                                 dict(join_gap_m=-1.0), dict(keep_strong_above=0.3),
                                 dict(keep_strong_above=3.0)])
def test_bad_map_config_names_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad)).split("_")[0]):
        OccupancyGridConfig(**bad)


def test_bad_pose_is_refused():
    with pytest.raises(ValueError, match="finite pose"):
        OccupancyGrid().update([math.nan, 0.0], 0.0, scan(s0=100), 10.0, 0.0, MAX_CM)


# ---------------------------------------------------------------------------- planner
def _grid_with(occupied: np.ndarray, res: float = 0.2) -> OccupancyGrid:
    g = OccupancyGrid(OccupancyGridConfig(resolution_m=res))
    g.log_odds = np.where(occupied, 1.5, -1.0).astype(np.float32)
    return g


def _dijkstra_cost(w: np.ndarray, start, goal) -> float:
    """Cost of the cheapest 8-connected path where a move pays the weight it enters."""
    h, wd = w.shape
    rows, cols, vals = [], [], []
    for i in range(h):
        for j in range(wd):
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di or dj) and 0 <= a < h and 0 <= b < wd and np.isfinite(w[a, b]):
                        rows.append(i * wd + j)
                        cols.append(a * wd + b)
                        vals.append(w[a, b])
    m = csr_matrix((vals, (rows, cols)), shape=(h * wd, h * wd))
    return float(dijkstra(m, indices=start[0] * wd + start[1])[goal[0] * wd + goal[1]])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 0.35))
def test_astar_finds_the_cheapest_path_or_none(seed, density):
    rng = np.random.default_rng(seed)
    w = np.where(rng.random((12, 14)) < density, np.inf,
                 1.0 + rng.integers(0, 3, (12, 14))).astype(np.float32)
    start, goal = (0, 0), (11, 13)
    w[start], w[goal] = 1.0, 1.0
    best = _dijkstra_cost(w, start, goal)
    path = astar(w, start, goal)
    if not np.isfinite(best):
        assert path is None
        return
    assert path is not None
    assert tuple(path[0]) == start and tuple(path[-1]) == goal
    steps = np.abs(np.diff(path, axis=0))
    assert steps.max() <= 1 and (steps.sum(axis=1) > 0).all()  # 8-connected moves
    cost = float(sum(w[i, j] for i, j in path[1:]))
    assert cost == pytest.approx(best)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_many_frees_within_one_region_are_recomputed_exactly(seed):
    """More freed cells than max_local_frees, all in one 12 x 12-cell region of an 80 x 80
    map: recomputed over their bounding box at once, equal to a rebuild, not stale."""
    rng = np.random.default_rng(seed)
    occ = np.zeros((80, 80), bool)
    occ[20:32, 30:42] = rng.random((12, 12)) < 0.5
    g = _grid_with(occ)
    costs = CostGrid(g, PlannerConfig(vehicle_radius_m=0.3, inflation_m=0.8))
    before = g.occupied()
    region = np.zeros(g.shape, bool)
    region[20:32, 30:42] = True
    freed = before & region & (rng.random(g.shape) < 0.7)
    g.log_odds[freed] = -1.0
    g.became_occupied, g.became_free = np.zeros((0, 2), int), np.argwhere(freed)
    assert len(g.became_free) > costs.max_local_frees
    costs.sync()
    assert not costs.stale
    inc = costs.weights.copy()
    costs.rebuild()
    np.testing.assert_allclose(inc, costs.weights)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_inflation_is_respected_and_incremental_updates_equal_a_rebuild(seed):
    rng = np.random.default_rng(seed)
    g = _grid_with(np.zeros((40, 40), bool))
    costs = CostGrid(g, PlannerConfig(vehicle_radius_m=0.3, inflation_m=0.8))
    costs.max_local_frees = 10**6  # every free re-computed locally: must equal a rebuild
    lazy = CostGrid(g, PlannerConfig(vehicle_radius_m=0.3, inflation_m=0.8))
    lazy.max_local_frees = 3  # mass frees keep their old costs: never below a rebuild
    for _ in range(6):  # random flips, synced incrementally
        before = g.occupied()
        flip = rng.random(g.shape) < 0.02
        g.log_odds[flip] = np.where(before[flip], -1.0, 1.5)
        after = g.occupied()
        up, down = np.argwhere(after & ~before), np.argwhere(before & ~after)
        g.became_occupied, g.became_free = up, down
        costs.sync()
        lazy.sync()
    inc = costs.weights.copy()
    assert not costs.stale
    costs.rebuild()
    np.testing.assert_allclose(inc, costs.weights)
    assert (lazy.weights >= costs.weights).all()  # conservative, never optimistic
    if not lazy.stale:
        np.testing.assert_allclose(lazy.weights, costs.weights)
    occ = np.argwhere(g.occupied())
    if occ.size:
        centres = g.center_of(np.argwhere(np.isfinite(costs.weights)))
        d = np.hypot(*(centres[:, None, :] - g.center_of(occ)[None, :, :]).transpose(2, 0, 1))
        # no finite cell within the lethal distance (radius 0.3 m less the quantisation):
        # a cell next to an occupied one (0.2 m) is not lethal, a closer one is
        assert d.min() >= costs.config.lethal_m - 1e-6
        assert costs.config.lethal_m == pytest.approx(0.2)


def test_plan_weights_make_unknown_cells_dearer_than_free():
    g = _grid_with(np.zeros((10, 10), bool))
    g.log_odds[:, 5:] = 0.0  # never seen
    w = CostGrid(g, PlannerConfig(unknown_cost=1.5)).plan_weights()
    assert (w[:, :5] == 1.0).all() and (w[:, 5:] == 1.5).all()


def test_line_of_sight_is_blocked_by_inflated_cells():
    occ = np.zeros((30, 30), bool)
    occ[15, 5:25] = True
    g = _grid_with(occ)
    costs = CostGrid(g)
    a = g.center_of([5, 15])
    assert not costs.line_of_sight(a, g.center_of([[25, 15]]))[0]
    assert costs.line_of_sight(a, g.center_of([[10, 2]]))[0]


@pytest.mark.parametrize("bad", [dict(vehicle_radius_m=0.0), dict(inflation_m=0.1),
                                 dict(unknown_cost=0.5), dict(los_clearance_m=0.1)])
def test_bad_planner_config_is_refused(bad):
    with pytest.raises(ValueError, match="PlannerConfig"):
        PlannerConfig(**bad)


# ---------------------------------------------------------------------------- navigator
def _wall_scan_sequence(nav: Navigator, pos, yaw=0.0, n=5):
    """A ring of surfaces 2 m away in every direction but sector 0 (free)."""
    d = np.full(36, 200, dtype=np.uint16)
    d[0] = 1001
    for k in range(n):
        out = nav.update(float(k), pos, yaw, d, 10.0, 0.0, MAX_CM)
    return out


def test_the_subgoal_leads_around_a_wall_through_the_door():
    nav = Navigator(NavigatorConfig(lookahead_m=3.0))
    occ = np.zeros((150, 150), bool)
    occ[75, :] = True
    occ[75, 110:118] = False  # a 1.6 m door at east 22-23.6 m
    nav.grid.log_odds = np.where(occ, 1.5, -1.0).astype(np.float32)
    nav.costs.rebuild()
    nav.set_goal([25.0, 5.0])
    d = nav.decide(0.0, np.array([5.0, 5.0]))
    assert d.status == "path" and d.route_m > 30.0  # the long way, through the door
    path = nav.path_ne_m
    crossing = path[np.argmin(np.abs(path[:, 0] - 15.1))]
    assert 22.0 <= crossing[1] <= 23.6
    sub = np.array(d.subgoal_ne_m)
    assert sub[1] > 5.0 and np.hypot(*(sub - [5.0, 5.0])) <= 3.0 + 1e-6


def test_an_enclosed_goal_is_unreachable_with_the_reason():
    nav = Navigator(NavigatorConfig(clear_period_s=10.0))
    occ = np.zeros((150, 150), bool)
    occ[95:106, 95] = occ[95:106, 105] = occ[95, 95:106] = occ[105, 95:106] = True

    def observe_box():
        nav.grid.log_odds = np.where(occ, 1.5, -1.0).astype(np.float32)
        nav.costs.rebuild()

    observe_box()
    nav.set_goal([20.0, 20.0])  # inside the closed box (cells 95-105 = 19-21 m)
    # no route: the recovery forgets the far map once and plans optimistically again
    d = nav.decide(0.0, np.array([5.0, 5.0]))
    assert d.status == "path" and nav.clears == 1
    observe_box()  # seen shut again, within the clear period
    d = nav.decide(1.0, np.array([5.0, 5.0]))
    assert d.status == STATUS_UNREACHABLE and d.subgoal_ne_m is None
    assert "no route" in d.reason
    assert nav.unreachable_since_s == 1.0 and nav.clears == 1


def test_a_door_seen_shut_once_is_forgotten_before_the_far_map():
    """A room whose only door holds one-hit cells (a narrow door joined shut from afar):
    the route goes through the door again and the rest of the map stays, walls included."""
    nav = Navigator(NavigatorConfig(clear_period_s=10.0))
    occ = np.zeros((150, 150), bool)
    occ[50, 40:111] = occ[100, 40:111] = occ[50:101, 40] = occ[50:101, 110] = True
    door = np.zeros_like(occ)
    door[100, 70:76] = True  # 1.2 m door in the north wall at east 14-15.2 m
    occ &= ~door
    far = np.zeros_like(occ)
    far[140, 0:150] = True  # a wall far north (28 m), seen often
    lo = np.where(occ | far, 2.0, -1.0).astype(np.float32)
    lo[door] = 0.85
    nav.grid.log_odds = lo
    nav.costs.rebuild()
    nav.set_goal([25.0, 15.0])  # north of the room, south of the far wall
    d = nav.decide(0.0, np.array([15.0, 15.0]))
    assert d.status == "path" and nav.forgets == 1 and nav.clears == 0
    crossing = nav.path_ne_m[np.argmin(np.abs(nav.path_ne_m[:, 0] - 20.1))]
    assert 14.0 <= crossing[1] <= 15.2  # through the door
    assert (nav.grid.log_odds[far] == 2.0).all() and (nav.grid.log_odds[occ] == 2.0).all()
    assert (nav.grid.log_odds[door] == 0.0).all()


def test_a_goal_inside_a_mapped_obstacle_is_named():
    nav = Navigator()
    occ = np.zeros((150, 150), bool)
    occ[90:111, 90:111] = True  # a 4 x 4 m block at 18-22 m
    nav.grid.log_odds = np.where(occ, 1.5, -1.0).astype(np.float32)
    nav.costs.rebuild()
    why = nav.goal_problem([20.0, 20.0], 1.0)
    assert why is not None and "(20.00, 20.00)" in why and "inside or against" in why
    assert nav.goal_problem([10.0, 10.0], 1.0) is None  # free space
    assert nav.goal_problem([500.0, 500.0], 1.0) is None  # not mapped: no known reason


def test_a_stall_blocks_the_cells_ahead_and_replans():
    nav = Navigator(NavigatorConfig(stall_window_s=2.0, stall_progress_m=0.5))
    nav.set_goal([8.0, 0.0])
    pos = np.array([0.0, 0.0])
    stalled = None
    for k in range(0, 12):  # the vehicle does not move
        d = nav.update(float(k) * 0.5, pos, 0.0, np.full(36, 1001, np.uint16), 10.0, 0.0, MAX_CM)
        stalled = stalled or d.stalled
    assert stalled and nav.stalls >= 1
    assert nav.costs.blocked.any()


@pytest.mark.parametrize("restart_m", [0.0, 1.0])
def test_a_route_made_longer_by_a_new_wall_restarts_the_stall_clock(restart_m):
    """The vehicle waits (0.5 s decisions, 2 s stall window); 1 s in, a wall is seen across
    its route and the way round is 6 m longer: that is the map changing, not a stall."""
    nav = Navigator(NavigatorConfig(stall_window_s=2.0, stall_progress_m=0.5,
                                    stall_restart_m=restart_m))
    free = np.full((150, 150), -1.0, dtype=np.float32)  # 30 x 30 m mapped free
    nav.grid.log_odds = free.copy()
    nav.costs.blocked = np.zeros(free.shape, dtype=bool)
    nav.costs.rebuild()
    nav.set_goal([20.0, 15.0])
    pos = np.array([10.0, 15.0])
    stalled_at = []
    for k in range(8):
        t = 0.5 * k
        if k == 2:  # a wall across the route, 6 m each side of it
            wall = free.copy()
            wall[75, 45:106] = 1.5
            nav.grid.log_odds = wall
            nav.costs.rebuild()
        d = nav.decide(t, pos)
        if k == 2:
            assert d.replanned and d.route_m > 15.0
        if d.stalled:
            stalled_at.append(t)
    if restart_m:
        assert stalled_at == [3.0]  # 2 s after the new route was planned
    else:
        assert stalled_at == [2.0]  # 2 s after the start: the wall counted as a stall


def _two_door_nav(config: NavigatorConfig) -> tuple[Navigator, np.ndarray]:
    """A wall across north 15 m of a 30 x 30 m map with doors at east 8-9.6 m and
    20.4-22 m, symmetric about east 15 m; the goal at (25, 15)."""
    nav = Navigator(config)
    occ = np.zeros((150, 150), bool)
    occ[75, :] = True
    occ[75, 40:48] = occ[75, 102:110] = False
    nav.grid.log_odds = np.where(occ, 1.5, -1.0).astype(np.float32)
    nav.costs.rebuild()
    nav.set_goal([25.0, 15.0])
    return nav, occ


def _door_east_m(nav: Navigator) -> float:
    path = nav.path_ne_m
    return float(path[np.argmin(np.abs(path[:, 0] - 15.1))][1])


@pytest.mark.parametrize("gain", [0.0, 0.15])
def test_a_periodic_replan_keeps_a_route_about_as_cheap_and_takes_a_much_cheaper_one(gain):
    nav, occ = _two_door_nav(NavigatorConfig(switch_gain=gain))
    nav.decide(0.0, np.array([12.0, 15.0]))
    first = _door_east_m(nav)
    # the vehicle drifts 0.8 m towards the other door: that route is now a little cheaper
    # (about 10 %: A*'s moves cost the same straight and diagonal, so lateral offsets count
    # only where they exceed the distance to the wall, 3 m here)
    other = 1.0 if first > 15.0 else -1.0
    pos = np.array([12.0, 15.0 - 0.8 * other])
    d = nav.decide(1.0, pos)
    assert d.replanned
    if gain == 0.0:  # no hysteresis: the routes take turns with every drift
        assert (_door_east_m(nav) > 15.0) != (first > 15.0) and nav.kept == 0
    else:
        assert (_door_east_m(nav) > 15.0) == (first > 15.0) and nav.kept == 1
    # a door opens on the straight line: much cheaper, taken at the next periodic replan
    occ[75, 72:78] = False
    nav.grid.log_odds = np.where(occ, 1.5, -1.0).astype(np.float32)
    nav.costs.rebuild()
    nav.decide(2.0, pos)
    assert 14.4 <= _door_east_m(nav) <= 15.6


def test_a_kept_route_must_still_be_planned_in_cells_ahead():
    # 60 x 60 m of free space: planned coarse to fine (cells for 10 m, then 4 x 4 blocks)
    nav = Navigator(NavigatorConfig())
    nav.grid.log_odds = np.full((300, 300), -1.0, dtype=np.float32)
    nav.costs.rebuild()
    nav.set_goal([55.0, 55.0])
    start = np.array([5.0, 5.0])
    nav.decide(0.0, start)
    fine_n = nav._path_fine_n
    assert fine_n is not None and fine_n < len(nav.path_ne_m)
    assert 8.0 <= nav._fine_ahead_m(nav.path_ne_m, 0) <= 12.0
    nav.decide(1.0, start)  # the same route again: kept
    assert nav.kept == 1
    path = nav.path_ne_m
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    ahead = path[int(np.searchsorted(arc, 7.0))]  # 7 m along: under 5 m of cells left
    nav.decide(2.0, ahead)
    assert nav.kept == 1  # replaced by a route planned in cells from here
    assert nav._fine_ahead_m(nav.path_ne_m, nav._idx) >= 8.0


def test_a_window_without_a_route_is_widened_before_the_whole_map_is_searched():
    # 60 x 60 m mapped free but for a thin wall across north 10 m, east 24-36 m, 2 m ahead
    # of the vehicle: thinner than a 4 x 4 block, so the block route goes straight through
    # it and the 3 m window round it holds no way round; a 10 m margin does. (The full
    # radius as lethal distance: with the default 0.2 m the block route already goes round.)
    nav = Navigator(NavigatorConfig(planner=PlannerConfig(surface_quantisation_m=0.0)))
    lo = np.full((300, 300), -1.0, dtype=np.float32)
    lo[50, 120:181] = 1.5
    nav.grid.log_odds = lo
    nav.costs.blocked = np.zeros(lo.shape, dtype=bool)
    nav.costs.rebuild()
    nav.set_goal([55.0, 30.0])
    nav.decide(0.0, np.array([8.0, 30.0]))
    assert nav.widened == 1 and nav.fallbacks == 0
    path = nav.path_ne_m
    assert path is not None
    crossing = np.flatnonzero(np.diff(np.sign(path[:, 0] - 10.1)) != 0)
    assert crossing.size and all(not 23.5 < path[k, 1] < 36.5 for k in crossing)


def test_a_stall_block_is_released_after_its_lifetime():
    nav = Navigator(NavigatorConfig(stall_window_s=2.0, stall_progress_m=0.5, block_ttl_s=1.0))
    nav.set_goal([8.0, 0.0])
    pos = np.array([0.0, 0.0])
    free = np.full(36, 1001, np.uint16)
    t = 0.0
    while not nav.update(t, pos, 0.0, free, 10.0, 0.0, MAX_CM).stalled:
        t += 0.5
        assert t < 10.0, "never stalled"
    assert nav.costs.blocked.any()
    nav.update(t + 0.5, pos, 0.0, free, 10.0, 0.0, MAX_CM)
    assert nav.costs.blocked.any()  # younger than its lifetime
    nav.update(t + 1.0, pos, 0.0, free, 10.0, 0.0, MAX_CM)
    assert not nav.costs.blocked.any()
    fresh = CostGrid(nav.grid, nav.config.planner)
    assert np.array_equal(nav.costs.weights, fresh.weights)  # as if never blocked


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.sampled_from([2, 3, 4]), st.integers(0, 2**31))
def test_block_minimum_equals_the_reshaped_minimum(bh, bw, f, seed):
    from autonomy.navigation.navigator import _block_min

    rng = np.random.default_rng(seed)
    w = (1.0 + rng.random((bh * f, bw * f)) * 6.0).astype(np.float32)
    w[rng.random(w.shape) < 0.3] = np.inf
    want = w.reshape(bh, f, bw, f).min(axis=(1, 3))
    assert np.array_equal(_block_min(w, f), want)


def test_snapshot_round_trips_the_map():
    nav = Navigator()
    nav.set_goal([1.0, 0.5])  # inside the ring of surfaces
    _wall_scan_sequence(nav, np.array([0.0, 0.0]), n=3)
    snap = nav.snapshot()
    state = decode_map(snap)
    assert state.shape == nav.grid.shape
    assert ((state == 1) == nav.grid.occupied()).all()
    assert ((state == 0) == nav.grid.free()).all()
    assert snap["goal_ne_m"] == [1.0, 0.5] and snap["path_ne_m"]


def test_navigator_refuses_a_nan_goal_and_update_before_goal():
    nav = Navigator()
    with pytest.raises(ValueError, match="finite"):
        nav.set_goal([math.nan, 1.0])
    with pytest.raises(RuntimeError, match="set_goal"):
        nav.update(0.0, [0.0, 0.0], 0.0, scan(), 10.0, 0.0, MAX_CM)


# ---------------------------------------------------------------------------- grazing beams
@pytest.mark.parametrize("keep", [1.6, 0.0])
def test_cells_direct_hits_made_strong_survive_beams_that_cross_them(keep):
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=0.0, keep_strong_above=keep))
    for _ in range(3):  # a wall face 3 m ahead, seen scan after scan
        g.update([0.1, 0.1], 0.0, scan(s0=300), 10.0, 0.0, MAX_CM)
    assert value_at(g, 3.1, 0.1) == pytest.approx(g.config.log_odds_max)
    # a beam that grazes the wall crosses its face cell short of its own hit farther on
    g.update([0.1, 0.1], 0.0, scan(s0=500), 10.0, 0.0, MAX_CM)
    if keep:
        assert value_at(g, 3.1, 0.1) == pytest.approx(g.config.log_odds_max)
    else:  # without the rule each such beam wears the wall down
        assert value_at(g, 3.1, 0.1) == pytest.approx(g.config.log_odds_max
                                                      + g.config.log_odds_free)


def test_a_cell_hit_once_is_still_cleared_by_a_beam_through_it():
    g = OccupancyGrid(OccupancyGridConfig(join_gap_m=0.0))
    g.update([0.1, 0.1], 0.0, scan(s0=300), 10.0, 0.0, MAX_CM)
    assert value_at(g, 3.1, 0.1) == pytest.approx(g.config.log_odds_hit)
    for _ in range(2):
        g.update([0.1, 0.1], 0.0, scan(s0=500), 10.0, 0.0, MAX_CM)
    assert value_at(g, 3.1, 0.1) <= g.config.occupied_above


# ---------------------------------------------------------------------------- fence
def _walled_nav(fence) -> Navigator:
    """A 30 x 32 m map (planned in cells, not coarse blocks): a wall across at n = 15 from
    e = 2 to e = 30; beyond e = 30 unknown (outside the building); the gap at e = 0-2 is the
    only way inside 0-30 x 0-30."""
    nav = Navigator()
    lo = np.full((150, 160), -1.0, dtype=np.float32)
    lo[:, 150:] = 0.0  # east of 30 m: never seen
    lo[75, 10:150] = 1.5
    nav.grid.log_odds = lo
    nav.costs.rebuild()
    nav.set_fence(fence)
    nav.set_goal([25.0, 28.0])
    return nav


def test_without_a_fence_the_optimistic_planner_routes_round_the_outside():
    nav = _walled_nav(None)
    d = nav.decide(0.0, np.array([5.0, 28.0]))
    assert d.status == "path"
    crossing = nav.path_ne_m[np.argmin(np.abs(nav.path_ne_m[:, 0] - 15.1))]
    assert crossing[1] > 30.0  # round the wall's east end, outside the building


def test_a_fence_keeps_the_route_inside_the_flight_area():
    nav = _walled_nav((0.0, 30.0, 0.0, 30.0))
    d = nav.decide(0.0, np.array([5.0, 28.0]))
    assert d.status == "path"
    path = nav.path_ne_m
    crossing = path[np.argmin(np.abs(path[:, 0] - 15.1))]
    assert crossing[1] < 2.0  # through the gap at the west end
    assert path[:, 1].max() <= 30.0 - nav.config.planner.vehicle_radius_m + 0.2
    w = nav.costs.plan_weights()
    assert np.isinf(w[:, 150:]).all() and np.isfinite(w[10, 10])
    nav.reset()  # a new episode keeps the fence
    assert nav.costs.fence_ne_m == (0.0, 30.0, 0.0, 30.0)
    with pytest.raises(ValueError, match="fence"):
        nav.set_fence((0.0, -1.0, 0.0, 30.0))


@pytest.mark.parametrize("quantisation_m, through", [(0.1, True), (0.0, False)])
def test_a_0_8_m_door_whose_jamb_cells_lie_inside_it_is_planned_through(quantisation_m,
                                                                        through):
    """A wall across north 7.4-7.6 m with a 0.8 m door at east 5.6-6.4 m, mapped as the lidar
    maps it when the jamb hits fall just inside the opening: occupied cells up to east 5.8 m
    and from 6.2 m, two free cells between (centres 0.2 m from the jamb cells' centres). The
    default lethal distance (0.3 - 0.1 m) leaves the door open and the route goes through
    it; with the full radius its cells are lethal."""
    nav = Navigator(NavigatorConfig(planner=PlannerConfig(surface_quantisation_m=quantisation_m)))
    lo = np.full((75, 60), -1.0, dtype=np.float32)  # 15 x 12 m at 0.2 m, mapped free
    lo[37, :29] = 2.0  # east [0, 5.8)
    lo[37, 31:] = 2.0  # east [6.2, 12)
    nav.grid.log_odds = lo
    nav.costs.blocked = np.zeros(lo.shape, dtype=bool)
    nav.set_fence((0.0, 15.0, 0.0, 12.0))
    nav.costs.rebuild()
    door = nav.costs.weights[37, 29:31]
    assert np.isfinite(door).all() == through
    if not through:
        return
    nav.set_goal([12.0, 6.0])
    d = nav.decide(0.0, np.array([3.0, 4.0]))
    assert d.status == "path"
    path = nav.path_ne_m
    at_wall = path[np.abs(path[:, 0] - 7.5) <= 0.3]
    assert at_wall.size and np.all((at_wall[:, 1] >= 5.8) & (at_wall[:, 1] <= 6.2))
