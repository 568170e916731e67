"""The navigation layer: online map -> global plan -> the subgoal the policy flies to.

Layering as in mobile robotics (Nav2: global planner, local controller, recoveries): the
map and the planner know the building, the policy is the local controller and sees only
heading/distance to the subgoal (through the unchanged observation) and the scan, and the
safety shield has the last word.

Per decision (``Navigator.update``, vehicle time ``t_s``, estimate pose in local NED
[north, east] m and yaw rad clockwise from north, the newest OBSTACLE_DISTANCE):

1. the scan goes into the occupancy map (:mod:`autonomy.navigation.grid`) and the cost grid
   follows (:mod:`autonomy.navigation.planner`);
2. A* replans when there is no plan, the goal changed, ``replan_period_s`` passed, a cell of
   the remaining path became lethal, or the vehicle is ``off_path_m`` from the path; a
   replan due only to the period keeps the current route unless the new one is cheaper by
   ``switch_gain`` (hysteresis) and while the current one is still planned in cells ahead;
3. the subgoal is the farthest path point within ``lookahead_m`` (along the path) that is in
   line of sight; the goal itself once it is in sight within the lookahead.

No path: first a region a stall blocked is released, then the occupied cells of weak
evidence (log-odds below ``forget_weak_below``: about one hit, e.g. a narrow door seen
shut once) are forgotten, then the map beyond ``clear_radius_m``; each at most every
``clear_period_s``, each followed by a new plan; still none: status ``"unreachable"``, no
subgoal; the caller holds the vehicle and keeps updating the map. Stall:
when the remaining route has not shrunk by ``stall_progress_m`` in ``stall_window_s``, the
cells just ahead of the vehicle towards the subgoal are marked blocked and the route is
replanned around them (``stalls`` counts it) before any other recovery; a block is released
after ``block_ttl_s``. A replan that makes the route longer by more than ``stall_restart_m``
(new walls) restarts that clock.

``BatchedNavigator`` holds one ``Navigator`` per vehicle slot for the batched evaluation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonomy.navigation.grid import OccupancyGrid, OccupancyGridConfig
from autonomy.navigation.planner import CostGrid, PlannerConfig, astar

STATUS_PATH = "path"
STATUS_DIRECT = "direct"
STATUS_UNREACHABLE = "unreachable"


@dataclass(frozen=True)
class NavigatorConfig:
    """lookahead_m: farthest subgoal along the path. replan_period_s: replan at least this
    often (vehicle time). off_path_m: replan when the vehicle is farther from its path.
    goal_margin_m: the map always covers the goal plus this. stall_window_s /
    stall_progress_m: the stall rule (0 window: off). goal_radius_m: a goal on or
    against an obstacle is planned to the nearest free cell within this distance (the
    runtime's and the episode's reach distance). block_radius_m: radius of the region
    a stall blocks, centred ``block_ahead_m`` ahead of the vehicle. clear_radius_m /
    clear_period_s: without a route, the map beyond this radius is forgotten and the route
    planned again, at most once per period (Nav2's "clear costmap" recovery).
    forget_weak_below: before that, without a route, occupied cells with log-odds below
    this are forgotten (at most once per ``clear_period_s``; 0: off). The default is
    ``occupied_above + log_odds_hit`` of the default map (0.5 + 0.85): a cell that one hit
    made occupied, not a wall seen scan after scan (those sit at ``log_odds_max``). The
    staged order keeps the walls and free space a clear would lose: forgetting the far map
    sends the vehicle back to explore rooms it has seen.
    rebuild_period_s: at most this often the cost grid is recomputed in full when it holds
    stale (higher than needed) costs of freed cells.
    coarse_above_cells / coarse_factor / local_m / local_margin_m: maps larger than this
    many cells on a side are planned coarse to fine (see ``Navigator._route``).
    switch_gain: a periodic replan replaces a route that is still open only when the new
    route costs less than (1 - switch_gain) times what the rest of the old one costs on the
    same weights (hysteresis: two routes of about the same cost, e.g. a known door and an
    optimistic unknown wall, do not take turns and swing the vehicle back and forth;
    0 = always take the newest route). block_ttl_s: a stall's block is released after
    this long (vehicle time), so that blocks do not pile up around a vehicle that stalls
    again and again in one place (a door it reaches later from a better side).
    stall_restart_m: a replan whose route is longer than the last decision's by more than
    this restarts the stall clock (the map changed, e.g. a wall was seen across the old
    route: the vehicle did not stall, its way got longer; 0: off).

    The stall window is longer than a turn about (pi / 0.167 rad/s = 18.8 s at the action
    table's highest yaw rate): a vehicle that must turn around at a dead end or into a door
    makes no route progress while it turns."""

    grid: OccupancyGridConfig = field(default_factory=OccupancyGridConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    lookahead_m: float = 4.0
    goal_radius_m: float = 1.0
    replan_period_s: float = 1.0
    off_path_m: float = 1.5
    goal_margin_m: float = 3.0
    stall_window_s: float = 20.0
    stall_progress_m: float = 0.5
    block_radius_m: float = 0.5
    block_ahead_m: float = 1.0
    clear_radius_m: float = 3.0
    clear_period_s: float = 10.0
    forget_weak_below: float = 1.35
    rebuild_period_s: float = 30.0
    coarse_above_cells: int = 160
    coarse_factor: int = 4
    local_m: float = 10.0
    local_margin_m: float = 3.0
    switch_gain: float = 0.15
    block_ttl_s: float = 60.0
    stall_restart_m: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.grid, OccupancyGridConfig):
            raise TypeError("NavigatorConfig.grid must be an OccupancyGridConfig")
        if not isinstance(self.planner, PlannerConfig):
            raise TypeError("NavigatorConfig.planner must be a PlannerConfig")
        for name in ("lookahead_m", "goal_radius_m", "replan_period_s", "off_path_m", "goal_margin_m",
                     "stall_progress_m", "block_radius_m", "block_ahead_m", "clear_radius_m",
                     "clear_period_s", "local_m", "local_margin_m", "rebuild_period_s",
                     "block_ttl_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"NavigatorConfig.{name} must be a positive number, got {v!r}")
        if not (isinstance(self.coarse_factor, int) and self.coarse_factor >= 2
                and isinstance(self.coarse_above_cells, int) and self.coarse_above_cells > 0):
            raise ValueError("NavigatorConfig.coarse_factor must be an int >= 2 and "
                             "coarse_above_cells an int > 0")
        if not (isinstance(self.switch_gain, int | float) and 0 <= self.switch_gain < 1):
            raise ValueError(f"NavigatorConfig.switch_gain must be in [0, 1), got "
                             f"{self.switch_gain!r}")
        for name in ("stall_window_s", "stall_restart_m", "forget_weak_below"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"NavigatorConfig.{name} must be a number >= 0, got {v!r}")


@dataclass(frozen=True)
class NavDecision:
    """status: "path" (following a plan), "direct" (the goal is in sight within the
    lookahead) or "unreachable" (no route on the map: hold). subgoal_ne_m: what the policy
    flies to (None when unreachable). reason: why unreachable."""

    status: str
    subgoal_ne_m: tuple[float, float] | None
    replanned: bool
    route_m: float | None  # remaining route length (m), None when unreachable
    stalled: bool = False
    reason: str = ""


class Navigator:
    """Map, planner and subgoal for one vehicle. ``set_goal`` then ``update`` per decision."""

    def __init__(self, config: NavigatorConfig | None = None) -> None:
        self.config = config if config is not None else NavigatorConfig()
        self.fence_ne_m: tuple[float, float, float, float] | None = None
        self.reset()

    def set_fence(self, fence_ne_m: tuple[float, float, float, float] | None) -> None:
        """Bound the planner to the flight area (n_min, n_max, e_min, e_max) m, local NED:
        a geofence or the building's footprint. Unknown space outside it is not assumed
        free (without it the optimistic planner routes round a building's outer walls).
        Kept across :meth:`reset`; None removes it."""
        if fence_ne_m is not None:
            f = tuple(float(v) for v in fence_ne_m)
            if len(f) != 4 or not all(math.isfinite(v) for v in f) \
                    or not (f[0] < f[1] and f[2] < f[3]):
                raise ValueError(f"fence must be finite (n_min, n_max, e_min, e_max) with "
                                 f"min < max, got {fence_ne_m!r}")
            fence_ne_m = f  # type: ignore[assignment]
        self.fence_ne_m = fence_ne_m
        self.costs.fence_ne_m = fence_ne_m
        self.path_ne_m = None  # plan again within the new bounds

    def reset(self) -> None:
        """Forget the map (a new flight or episode in another place)."""
        self.grid = OccupancyGrid(self.config.grid)
        self.costs = CostGrid(self.grid, self.config.planner)
        self.costs.fence_ne_m = self.fence_ne_m
        self.goal_ne_m: np.ndarray | None = None
        self.path_ne_m: np.ndarray | None = None
        self._idx = 0
        self._plan_t = -math.inf
        self._best: tuple[float, float] | None = None  # (t, remaining route m)
        self.plans = 0
        self.stalls = 0
        self.clears = 0
        self.forgets = 0  # weak-evidence forgets (``forget_weak_below``)
        self.fallbacks = 0  # coarse-to-fine plans that searched the whole map
        self.widened = 0  # windows that held no route (then a wider one was searched)
        self.kept = 0  # periodic replans that kept the old route (``switch_gain``)
        self._route_fine_n: int | None = None  # set by _route
        self._path_fine_n: int | None = None  # of path_ne_m: points planned in cells
        # stall blocks: (vehicle time, centre [north, east] m); metres, not cells, since
        # the map's origin moves when it grows
        self._blocks: list[tuple[float, np.ndarray]] = []
        self._rebuilt_t = -math.inf
        self._cleared_t = -math.inf
        self._forgot_t = -math.inf
        self.unreachable_since_s: float | None = None
        self.last: NavDecision | None = None
        self._why = ""

    def set_goal(self, goal_ne_m) -> None:
        g = np.array(goal_ne_m, dtype=np.float64).reshape(2)  # a copy: the caller may reuse its array
        if not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be finite [north, east] m, got {g.tolist()}")
        self.goal_ne_m = g
        self.path_ne_m = None
        self._best = None
        self._last_route_m = math.inf
        self.unreachable_since_s = None
        self.costs.unblock()
        self._blocks = []

    # ------------------------------------------------------------------ per decision
    def update(self, t_s: float, pos_ne_m, yaw_rad: float, distances_cm, increment_deg: float,
               angle_offset_deg: float, max_distance_cm: float,
               min_distance_cm: float = 0.0, movers: np.ndarray | None = None
               ) -> NavDecision:
        """Map the scan (``movers``: its elements that are tracked people, which the map
        does not keep; :meth:`OccupancyGrid.update`) and decide."""
        if self.goal_ne_m is None:
            raise RuntimeError("Navigator.update before set_goal")
        pos = np.asarray(pos_ne_m, dtype=np.float64).reshape(2)
        self.grid.update(pos, yaw_rad, distances_cm, increment_deg, angle_offset_deg,
                         max_distance_cm, min_distance_cm, movers=movers)
        m = self.config.goal_margin_m
        self.grid.ensure_covers(np.minimum(pos, self.goal_ne_m) - m,
                                np.maximum(pos, self.goal_ne_m) + m)
        self.costs.sync()
        return self.decide(t_s, pos)

    def decide(self, t_s: float, pos: np.ndarray) -> NavDecision:
        """Plan if due and pick the subgoal from the current map (no map update)."""
        cfg = self.config
        replanned = False
        if self._blocks and t_s - self._blocks[0][0] >= cfg.block_ttl_s:
            self._expire_blocks(t_s)
        if self.costs.stale and t_s - self._rebuilt_t >= cfg.rebuild_period_s:
            self._rebuilt_t = t_s
            self.costs.rebuild()
        due = self._replan_due(t_s, pos)
        if due:
            self._plan(t_s, pos, periodic=due == "periodic")
            replanned = True
        if self.path_ne_m is None and (self.costs.stale or self.costs.blocked.any()):
            # stale costs or a stall's block may be what closed the route
            self.costs.blocked[:] = False
            self._blocks = []
            self.costs.rebuild()
            self._plan(t_s, pos)
            replanned = True
        if self.path_ne_m is None and cfg.forget_weak_below > 0 \
                and t_s - self._forgot_t >= cfg.clear_period_s:
            # recovery 1: forget one-hit evidence (a narrow door seen shut); keep the rest
            self._forgot_t = t_s
            if self.grid.forget_weak(cfg.forget_weak_below):
                self.forgets += 1
                self.costs.sync()
                if self.costs.stale:
                    self.costs.rebuild()
                self._plan(t_s, pos)
                replanned = True
        if self.path_ne_m is None and t_s - self._cleared_t >= cfg.clear_period_s:
            # recovery 2: forget the far map (gaps the scan joined, a door seen shut from
            # afar) and plan again optimistically; near obstacles stay
            self._cleared_t = t_s
            self.clears += 1
            self.grid.clear_beyond(pos, cfg.clear_radius_m)
            self.costs.rebuild()
            self._plan(t_s, pos)
            replanned = True
        if self.path_ne_m is None:
            if self.unreachable_since_s is None:
                self.unreachable_since_s = t_s
            self.last = NavDecision(STATUS_UNREACHABLE, None, replanned, None,
                                    reason=self._why)
            return self.last
        self.unreachable_since_s = None
        sub, route, direct = self._subgoal(pos)
        stalled = False
        if cfg.stall_window_s > 0:
            if cfg.stall_restart_m > 0 and replanned and self._best is not None \
                    and route > self._last_route_m + cfg.stall_restart_m:
                self._best = (t_s, route)  # the way got longer: not a stall
            self._last_route_m = route
            if self._best is None or route <= self._best[1] - cfg.stall_progress_m:
                self._best = (t_s, route)
            elif t_s - self._best[0] >= cfg.stall_window_s:
                stalled = True
                self.stalls += 1
                self._block_ahead(pos, sub, t_s)
                self._plan(t_s, pos)
                replanned = True
                self._best = (t_s, route)
                if self.path_ne_m is None:
                    self.costs.unblock()
                    self._blocks = []
                    self._plan(t_s, pos)
                if self.path_ne_m is None:
                    self.last = NavDecision(STATUS_UNREACHABLE, None, True, None, True, self._why)
                    return self.last
                sub, route, direct = self._subgoal(pos)
        self.last = NavDecision(STATUS_DIRECT if direct else STATUS_PATH,
                                (float(sub[0]), float(sub[1])), replanned, route, stalled)
        return self.last

    # ------------------------------------------------------------------ internals
    def _replan_due(self, t_s: float, pos: np.ndarray) -> str:
        """"" (not due), "forced" (no plan, a lethal cell on the rest of it, off the path)
        or "periodic" (``replan_period_s`` passed)."""
        if self.path_ne_m is None:
            return "forced"
        rest = self.path_ne_m[self._idx:]
        if self.costs.lethal(self.grid.cell_of(rest[1:])).any():
            return "forced"
        near = float(np.hypot(*(rest[: 40] - pos).T).min())
        if near > self.config.off_path_m:
            return "forced"
        return "periodic" if t_s - self._plan_t >= self.config.replan_period_s else ""

    def route_cost(self, points_ne_m: np.ndarray, weights: np.ndarray) -> float:
        """What A* would pay along the polyline ``points_ne_m`` (K, 2) m on ``weights``:
        the weights of the cells under samples every half cell, times half a cell (in
        cell units, as A*'s costs); inf where it leaves the map or crosses a lethal cell."""
        p = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
        if len(p) < 2:
            return 0.0
        g = self.grid
        seg = np.hypot(*np.diff(p, axis=0).T)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        step = g.res / 2.0
        s = np.arange(0.0, arc[-1] + step / 2, step)
        pts = np.stack([np.interp(s, arc, p[:, 0]), np.interp(s, arc, p[:, 1])], axis=1)
        cells = g.cell_of(pts)
        ok = g.inside(cells)
        if not ok.all():
            return math.inf
        return float(weights[cells[:, 0], cells[:, 1]].astype(np.float64).sum() * 0.5)

    def _plan(self, t_s: float, pos: np.ndarray, periodic: bool = False) -> None:
        self._plan_t = t_s
        self.plans += 1
        old, old_idx = self.path_ne_m, self._idx
        self._idx = 0
        g = self.grid
        w = self.costs.plan_weights()
        start = g.cell_of(pos)
        goal = g.cell_of(self.goal_ne_m)
        self.path_ne_m = None
        if not (g.inside(start) and g.inside(goal)):
            self._why = "the goal or the vehicle is outside the map's largest extent"
            return
        res = g.res
        rad = self.config.planner.vehicle_radius_m
        if not np.isfinite(w[start[0], start[1]]):
            # the vehicle stands in its own inflation (noise, a tight door): let it out
            w = w.copy() if w is self.costs.weights else w
            r = int(math.ceil((rad + res) / res))
            i0, j0 = max(start[0] - r, 0), max(start[1] - r, 0)
            sub = w[i0:start[0] + r + 1, j0:start[1] + r + 1]
            sub[~np.isfinite(sub)] = 1.0 + self.config.planner.inflation_cost * 4.0
        if not np.isfinite(w[goal[0], goal[1]]):
            goal = self._free_near(w, goal)
            if goal is None:
                self._why = (f"goal ({self.goal_ne_m[0]:.2f}, {self.goal_ne_m[1]:.2f}) m lies "
                             "in or within the vehicle radius of mapped obstacles")
                return
        pts = self._route(w, start, goal)
        if pts is None:
            self._why = "no route on the map: every way to the goal is blocked by mapped obstacles"
            return
        pts[0] = pos
        if np.array_equal(g.cell_of(pts[-1]), g.cell_of(self.goal_ne_m)):
            pts[-1] = self.goal_ne_m
        if periodic and old is not None and self.config.switch_gain > 0 \
                and self._fine_ahead_m(old, old_idx) >= self.config.local_m / 2:
            rest = np.vstack([pos, old[old_idx + 1:]])
            if self.route_cost(pts, w) > (1.0 - self.config.switch_gain) * \
                    self.route_cost(rest, w):
                self.kept += 1  # not enough cheaper: the vehicle stays on its route
                self.path_ne_m, self._idx = old, old_idx
                self._why = ""
                return
        self.path_ne_m = pts
        self._path_fine_n = self._route_fine_n
        self._why = ""

    def _fine_ahead_m(self, path: np.ndarray, idx: int) -> float:
        """Length of ``path`` from point ``idx`` to the end of its cell part (inf when the
        whole route is cells): a kept route must still be planned in cells ahead, not only
        in the coarse blocks that may cut corners."""
        n = self._path_fine_n
        if n is None:
            return math.inf
        if idx >= n - 1:
            return 0.0
        return float(np.hypot(*np.diff(path[idx:n], axis=0).T).sum())

    def _route(self, w: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """Path points (K, 2) m from the start cell to the goal cell, or None.

        Small maps: A* on the cells. Larger ones (more than ``coarse_above_cells`` on a
        side): coarse to fine. A* first on blocks of ``coarse_factor`` x ``coarse_factor``
        cells, each costing its cheapest cell (so a route in the cells is a route in the
        blocks: no blocks route, no route at all); then A* on the cells only inside a window
        around the vehicle and the point ``local_m`` along the block route, to that point;
        the rest of the route is the block route. The subgoal always lies on the cell part.
        If the window has no route the whole map is searched."""
        g = self.grid
        cfg = self.config
        self._route_fine_n = None  # a route of cells only; else how many points are cells
        s, e = (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
        if max(w.shape) <= cfg.coarse_above_cells:
            cells = astar(w, s, e)
            return None if cells is None else g.center_of(cells)
        f = cfg.coarse_factor
        h, wd = w.shape
        ph, pw = -h % f, -wd % f
        wp = np.pad(w, ((0, ph), (0, pw)), constant_values=np.inf) if ph or pw else w
        coarse = _block_min(wp, f)
        cs, ce = (s[0] // f, s[1] // f), (e[0] // f, e[1] // f)
        coarse[cs] = max(float(coarse[cs]), 1.0) if np.isfinite(coarse[cs]) else 1.0
        blocks = astar(coarse, cs, ce)
        if blocks is None:
            return None
        bpts = (blocks.astype(np.float64) + 0.5) * f * g.res + g.origin_ne_m
        bpts[-1] = g.center_of(np.array(e))
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(bpts, axis=0).T))])
        k = int(np.searchsorted(arc, cfg.local_m))
        if k >= len(bpts) - 1:  # the goal is within the local horizon
            k = len(bpts) - 1
            exit_cell = np.array(e)
        else:
            exit_cell = self._free_near(w, g.cell_of(bpts[k]), radius_m=f * g.res)
            if exit_cell is None:
                cells = astar(w, s, e)
                return None if cells is None else g.center_of(cells)
        # the window round the vehicle and the exit point; if it holds no route (the
        # block route cut a corner the cells cannot), once more with a margin of local_m
        # before the whole map is searched
        for margin_m in (cfg.local_margin_m, cfg.local_m):
            m = int(math.ceil(margin_m / g.res))
            lo = np.maximum(np.minimum(start, exit_cell) - m, 0)
            hi = np.minimum(np.maximum(start, exit_cell) + m + 1, (h, wd))
            local = astar(np.ascontiguousarray(w[lo[0]:hi[0], lo[1]:hi[1]]),
                          (s[0] - int(lo[0]), s[1] - int(lo[1])),
                          (int(exit_cell[0] - lo[0]), int(exit_cell[1] - lo[1])))
            if local is not None:
                break
            self.widened += 1
        if local is None:
            self.fallbacks += 1
            cells = astar(w, s, e)
            return None if cells is None else g.center_of(cells)
        fine = g.center_of(local + lo)
        if k < len(bpts) - 1:
            self._route_fine_n = len(fine)
            return np.vstack([fine, bpts[k + 1:]])
        return fine

    def _free_near(self, w: np.ndarray, cell: np.ndarray,
                   radius_m: float | None = None) -> np.ndarray | None:
        """The finite cell nearest to ``cell`` within ``radius_m`` (default: the goal
        radius), or None."""
        r = int(math.floor((radius_m if radius_m is not None else self.config.goal_radius_m)
                           / self.grid.res))
        i0, j0 = max(cell[0] - r, 0), max(cell[1] - r, 0)
        sub = w[i0:cell[0] + r + 1, j0:cell[1] + r + 1]
        ok = np.argwhere(np.isfinite(sub))
        if ok.size == 0:
            return None
        ok = ok + (i0, j0)
        return ok[np.argmin(np.hypot(*(ok - cell).T))]

    def _subgoal(self, pos: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """(subgoal, remaining route m, goal in sight)."""
        p = self.path_ne_m
        assert p is not None
        window = p[self._idx:self._idx + 60]
        self._idx += int(np.argmin(np.hypot(*(window - pos).T)))
        seg = np.hypot(*np.diff(p[self._idx:], axis=0).T)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        route = float(np.hypot(*(p[self._idx] - pos)) + arc[-1])
        look = self.config.lookahead_m
        ahead = np.flatnonzero(arc <= look)[1:] + self._idx
        if ahead.size:
            # every other cell (0.2-0.3 m apart), the farthest first
            cand = ahead[::-1][::2]
            seen = self.costs.line_of_sight(pos, p[cand])
            if seen.any():
                j = int(cand[np.argmax(seen)])
                return p[j], route, j == len(p) - 1
        # nothing in sight (the vehicle is inside the inflation): the next metre of path
        j = min(self._idx + int(math.ceil(1.0 / self.grid.res)), len(p) - 1)
        return p[j], route, False

    def _expire_blocks(self, t_s: float) -> None:
        ttl = self.config.block_ttl_s
        old = [c for t, c in self._blocks if t_s - t >= ttl]
        self._blocks = [(t, c) for t, c in self._blocks if t_s - t < ttl]
        if not self.costs.blocked.any():
            self._blocks = []
            return
        cells = np.concatenate([self._disc(c) for c in old])
        if self._blocks:  # a cell of a younger block stays blocked
            live = np.concatenate([self._disc(c) for _, c in self._blocks])
            keep = np.isin(cells[:, 0] * 1_000_003 + cells[:, 1],
                           live[:, 0] * 1_000_003 + live[:, 1])
            cells = cells[~keep]
        self.costs.release(cells)

    def _disc(self, centre_ne_m: np.ndarray) -> np.ndarray:
        """Cells (K, 2) within ``block_radius_m`` of a centre."""
        g = self.grid
        rad = self.config.block_radius_m
        r = int(math.ceil(rad / g.res))
        c = g.cell_of(centre_ne_m)
        ii, jj = np.mgrid[-r:r + 1, -r:r + 1]
        disk = np.hypot(ii, jj) * g.res <= rad
        return np.stack([ii[disk] + c[0], jj[disk] + c[1]], axis=1)

    def _block_ahead(self, pos: np.ndarray, toward: np.ndarray, t_s: float) -> None:
        cfg = self.config
        d = np.asarray(toward) - pos
        n = float(np.hypot(*d))
        if n < 1e-6:
            return
        centre = pos + d / n * cfg.block_ahead_m
        g = self.grid
        cells = self._disc(centre)
        # never block the vehicle's own cell neighbourhood
        mine = np.hypot(*(g.center_of(cells) - pos).T) > cfg.planner.vehicle_radius_m + g.res
        self.costs.block(cells[mine])
        self._blocks.append((t_s, centre))

    def goal_problem(self, goal_ne_m, goal_radius_m: float) -> str | None:
        """Why ``goal_ne_m`` cannot be reached on what the map shows so far (None: no known
        reason): no cell within ``goal_radius_m`` of it keeps the vehicle radius from the
        obstacles mapped (a goal inside or against an obstacle). Outside the map: None."""
        g = self.grid
        if g.empty:
            return None
        goal = np.asarray(goal_ne_m, dtype=np.float64)
        c = g.cell_of(goal)
        if not g.inside(c):
            return None
        r = int(math.ceil(goal_radius_m / g.res))
        i0, j0 = max(c[0] - r, 0), max(c[1] - r, 0)
        w = self.costs.weights[i0:c[0] + r + 1, j0:c[1] + r + 1]
        ii, jj = np.mgrid[i0:i0 + w.shape[0], j0:j0 + w.shape[1]]
        near = np.hypot(*(g.center_of(np.stack([ii, jj], -1)) - goal).transpose(2, 0, 1)) \
            <= goal_radius_m
        if np.isfinite(w[near]).any():
            return None
        occ = g.occupied()[i0:c[0] + r + 1, j0:c[1] + r + 1]
        if not occ.any():
            return None
        return (f"goal ({goal[0]:.2f}, {goal[1]:.2f}) m lies inside or against an obstacle "
                f"the lidar shows: no point within {goal_radius_m:g} m of it keeps "
                f"{self.config.planner.lethal_m:g} m (the vehicle radius less the map's "
                f"quantisation) from the obstacles mapped")

    # ------------------------------------------------------------------ views
    def path_points(self, points: int = 40) -> list[list[float]] | None:
        """The planned path thinned to about ``points`` points and its end, [north, east]
        rounded to cm, for logs (None without a path)."""
        p = self.path_ne_m
        if p is None:
            return None
        return np.vstack([p[::max(1, len(p) // points)], p[-1:]]).round(2).tolist()

    def snapshot(self, path_points: int = 40) -> dict[str, Any]:
        """The planner's state for a flight log: map (3 states as a base64 string of int8:
        -1 unknown, 0 free, 1 occupied, row = north), origin, resolution, path, goal."""
        import base64

        g = self.grid
        state = np.full(g.shape, -1, dtype=np.int8)
        state[g.free()] = 0
        state[g.occupied()] = 1
        path = self.path_points(path_points)
        return {"origin_ne_m": self.grid.origin_ne_m.tolist(), "resolution_m": g.res,
                "shape": list(g.shape), "cells_b64": base64.b64encode(state.tobytes()).decode(),
                "path_ne_m": path,
                "goal_ne_m": None if self.goal_ne_m is None else self.goal_ne_m.tolist()}


def _block_min(w: np.ndarray, f: int) -> np.ndarray:
    """The minimum of each ``f`` x ``f`` block of ``w`` (sides multiples of ``f``): the
    same values as ``w.reshape(h // f, f, w // f, f).min(axis=(1, 3))``, by ``f`` strided
    element-wise minima per axis (about ten times faster on 300 x 300 cells)."""
    rows = w[0::f]
    for k in range(1, f):
        rows = np.minimum(rows, w[k::f])
    out = rows[:, 0::f]
    for k in range(1, f):
        out = np.minimum(out, rows[:, k::f])
    return out


def decode_map(snapshot: dict[str, Any]) -> np.ndarray:
    """The int8 state grid of :meth:`Navigator.snapshot` (-1 unknown, 0 free, 1 occupied)."""
    import base64

    raw = np.frombuffer(base64.b64decode(snapshot["cells_b64"]), dtype=np.int8)
    return raw.reshape(snapshot["shape"])


class BatchedNavigator:
    """One :class:`Navigator` per vehicle slot: resets take slot arrays, each slot's
    ``navs[i].update`` runs per decision (``training.evaluate`` times each), and the plan and
    stall counts add up over the episodes."""

    def __init__(self, config: NavigatorConfig | None, num_envs: int) -> None:
        self.config = config if config is not None else NavigatorConfig()
        self.navs = [Navigator(self.config) for _ in range(num_envs)]
        self._done_plans = 0
        self._done_stalls = 0

    @property
    def plans(self) -> int:
        """Plans made over all episodes so far."""
        return self._done_plans + sum(nv.plans for nv in self.navs)

    @property
    def stalls(self) -> int:
        return self._done_stalls + sum(nv.stalls for nv in self.navs)

    def reset(self, slots, goals_ne_m: np.ndarray) -> None:
        for i in np.asarray(slots).reshape(-1):
            nav = self.navs[int(i)]
            self._done_plans += nav.plans
            self._done_stalls += nav.stalls
            nav.reset()
            nav.set_goal(goals_ne_m[int(i)])
