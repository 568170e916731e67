"""Route subgoals on the true map, for training a local controller the way it is flown.

With the navigation layer on (:mod:`autonomy.navigation`), the policy does not see the goal:
it sees the subgoal the planner picks, a path point at most ``lookahead_m`` (4 m) ahead
along the route and in line of sight. A policy trained only towards far goals in open rooms
meets that input first in flight. This module gives the training simulation the same kind
of input from the TRUE map (no exploration: the map is known), and a progress measure
along the route instead of the straight line:

* ``RouteMap.cost_to_go`` -- for each goal, the cost of the cheapest route from every cell
  to it (Dijkstra over the 8-connected free cells, scipy.sparse.csgraph), where a metre of
  route costs 1 far from obstacles and up to ``1 + inflation_cost`` close to them, with the
  navigator's own inflation profile (``autonomy.navigation.PlannerConfig.cost_at``): the
  cheapest route keeps off walls and through the middle of doors, as the planner's does.
  Units: metre-equivalents; inf where the vehicle does not fit or cannot reach the goal.
* ``RouteMap.subgoals`` -- the subgoal: among the points within ``lookahead_m`` that the
  vehicle sees over free cells (sampled on ``RAYS`` rays), the one of lowest cost to go;
  the goal itself when it is in sight within the lookahead. On a straight stretch that is
  the route point ``lookahead_m`` ahead, at a bend the last point before the corner, as the
  navigator's line-of-sight pruned lookahead.

Frame and units: room frame, [north, east] m (as :mod:`simvehicle.world`). Free cells are
those whose centre has clearance >= the vehicle radius (``reachability.free_grid``'s rule)
on a ``resolution_m`` grid. Memory: one float32 field per goal point plus the clearance,
free and cost grids (a 45 x 45 m building at 0.2 m: 51 k cells, 16 points: about 4 MB); the
search graph is dropped once the fields asked for are computed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from autonomy.navigation import PlannerConfig
from simvehicle.world import Scenario

RAYS = 48  # directions sampled for the subgoal (7.5 degrees apart)
_CHUNK = 16384  # cell centres per clearance query (bounds the (points, obstacles) arrays)


@dataclass(frozen=True)
class RouteConfig:
    """resolution_m: grid cell. lookahead_m: farthest subgoal (the navigator's default).
    inflation_m / inflation_cost: the cost profile near obstacles (the planner's shape,
    a lower peak: the field's costs also measure progress, see :class:`RouteMap`)."""

    resolution_m: float = 0.2
    lookahead_m: float = 4.0
    inflation_m: float = 1.0
    inflation_cost: float = 2.0

    def __post_init__(self) -> None:
        for name in ("resolution_m", "lookahead_m", "inflation_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RouteConfig.{name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.inflation_cost) and self.inflation_cost >= 0):
            raise ValueError(f"RouteConfig.inflation_cost must be >= 0, got "
                             f"{self.inflation_cost!r}")


class RouteMap:
    """Cost-to-go fields of one room: one per goal asked for, computed on first use."""

    def __init__(self, scenario: Scenario, config: RouteConfig = RouteConfig()) -> None:
        self.scenario = scenario
        self.config = config
        g = scenario.geometry
        res = config.resolution_m
        self.res = res
        self.shape = (max(1, math.ceil(g.size_n_m / res - 1e-9)),
                      max(1, math.ceil(g.size_e_m / res - 1e-9)))
        self._index: dict[tuple[float, float], int] = {}
        self.fields: np.ndarray | None = None  # (goals, I, J) float32, see prepare

    # ------------------------------------------------------------------ grids
    @cached_property
    def clearance_m(self) -> np.ndarray:
        """Clearance (m) of every cell centre, (I, J) float32."""
        ii, jj = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        centres = (np.c_[ii.ravel(), jj.ravel()] + 0.5) * self.res
        out = np.concatenate([self.scenario.geometry.clearance(centres[k:k + _CHUNK])
                              for k in range(0, len(centres), _CHUNK)])
        return out.reshape(self.shape).astype(np.float32)

    @cached_property
    def free(self) -> np.ndarray:
        return self.clearance_m >= self.scenario.vehicle_radius_m

    @cached_property
    def cell_cost(self) -> np.ndarray:
        """Cost of a metre through each cell (>= 1; inf where the vehicle does not fit)."""
        c = self.config
        r = self.scenario.vehicle_radius_m
        profile = PlannerConfig(vehicle_radius_m=r, inflation_m=max(c.inflation_m, r),
                                inflation_cost=c.inflation_cost)
        return profile.cost_at(self.clearance_m + r)

    @cached_property
    def _graph(self) -> csr_matrix:
        """8-connected graph over free cells; an edge costs its length (cells) times the mean
        cost of its two cells. A diagonal needs both side cells free (no corner cutting)."""
        ni, nj = self.shape
        idx = np.arange(ni * nj).reshape(ni, nj)
        free, cost = self.free, self.cell_cost
        rows, cols, w = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            j0, j1 = max(0, -dj), nj - max(0, dj)
            src = (slice(0, ni - di), slice(j0, j1))
            dst = (slice(di, ni), slice(j0 + dj, j1 + dj))
            ok = free[src] & free[dst]
            if di and dj:
                ok &= free[0:ni - di, j0 + dj:j1 + dj] & free[di:ni, j0:j1]
            rows.append(idx[src][ok])
            cols.append(idx[dst][ok])
            w.append(math.hypot(di, dj) * 0.5 * (cost[src][ok] + cost[dst][ok]))
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        n = ni * nj
        return csr_matrix((np.r_[ww, ww], (np.r_[r, c], np.r_[c, r])), shape=(n, n))

    def cell_of(self, pts_ne_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = np.floor(np.asarray(pts_ne_m, dtype=np.float64) / self.res).astype(np.int64)
        return (np.clip(cells[..., 0], 0, self.shape[0] - 1),
                np.clip(cells[..., 1], 0, self.shape[1] - 1))

    # ------------------------------------------------------------------ fields
    def prepare(self, goals_ne_m: np.ndarray) -> np.ndarray:
        """Indices (K,) of these goals' fields (K, 2) [n, e] m, computing the missing ones
        in one Dijkstra call (a room's candidate points at once)."""
        goals = np.asarray(goals_ne_m, dtype=np.float64).reshape(-1, 2)
        keys = [self._key(g) for g in goals]
        todo = [k for k in dict.fromkeys(keys) if k not in self._index]
        if todo:
            ci, cj = self.cell_of(np.array(todo))
            src = ci * self.shape[1] + cj
            ok = self.free[ci, cj]
            new = np.full((len(todo), self.shape[0] * self.shape[1]), np.inf, dtype=np.float32)
            if ok.any():
                # in metres; a goal cell's centre is off the goal by < res: ignored
                dist = dijkstra(self._graph, indices=src[ok], directed=False)
                new[ok] = (np.atleast_2d(dist) * self.res).astype(np.float32)
            base = len(self._index)
            self._index.update({k: base + i for i, k in enumerate(todo)})
            new = new.reshape(len(todo), *self.shape)
            self.fields = new if self.fields is None else np.concatenate([self.fields, new])
            # the search graph (~16 edges a cell, several times the fields' memory) is built
            # again only if another goal is asked for
            self.__dict__.pop("_graph", None)
        return np.array([self._index[k] for k in keys], dtype=np.int64)

    @staticmethod
    def _key(goal_ne_m) -> tuple[float, float]:
        return (round(float(goal_ne_m[0]), 3), round(float(goal_ne_m[1]), 3))

    def cost_to_go(self, which: np.ndarray, pos_ne_m: np.ndarray) -> np.ndarray:
        """Cost to go (K,) m-equivalent from positions (K, 2) to the goals of fields
        ``which`` (K,) (indices from :meth:`prepare`). A position on a cell where the
        vehicle does not fit reads the cheapest of its 8 neighbours plus the step there
        (a vehicle within a cell of a wall), else inf."""
        f = self.fields
        ci, cj = self.cell_of(pos_ne_m)
        which = np.asarray(which, dtype=np.int64)
        out = f[which, ci, cj].astype(np.float64)
        bad = ~np.isfinite(out)
        if bad.any():
            best = np.full(int(bad.sum()), np.inf)
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    ni = np.clip(ci[bad] + di, 0, self.shape[0] - 1)
                    nj = np.clip(cj[bad] + dj, 0, self.shape[1] - 1)
                    best = np.minimum(best, f[which[bad], ni, nj] + self.res * math.hypot(di, dj))
            out[bad] = best
        return out

    def subgoals(self, which: np.ndarray, pos_ne_m: np.ndarray, goals_ne_m: np.ndarray,
                 lookahead_m: np.ndarray | None = None) -> np.ndarray:
        """Subgoals (K, 2) [n, e] m for vehicles at ``pos_ne_m`` (K, 2) flying to
        ``goals_ne_m`` (K, 2), whose fields are ``which`` (K,): the goal when it is within the
        lookahead and in sight, else the seen point of lowest cost to go within the
        lookahead (rays over free cells from the vehicle). No seen point cheaper than where
        the vehicle is (it sits on blocked cells): the goal. ``lookahead_m`` (K,): each
        vehicle's own lookahead (at most the config's), default the config's."""
        pos = np.asarray(pos_ne_m, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals_ne_m, dtype=np.float64).reshape(-1, 2)
        k = pos.shape[0]
        look = self.config.lookahead_m
        rows_look = np.full(k, look) if lookahead_m is None else np.minimum(
            np.asarray(lookahead_m, dtype=np.float64).reshape(k), look)
        step = self.res
        radii = np.arange(1, int(look / step) + 1) * step  # (S,)
        ang = np.arange(RAYS) * (2.0 * math.pi / RAYS)
        dirs = np.c_[np.cos(ang), np.sin(ang)]  # (R, 2) [n, e]
        pts = pos[:, None, None, :] + radii[None, None, :, None] * dirs[None, :, None, :]
        ci, cj = self.cell_of(pts)  # (K, R, S)
        size = np.array(self.shape) * self.res
        inside = ((pts >= 0.0) & (pts <= size)).all(axis=-1)
        seen = np.cumprod(inside & self.free[ci, cj], axis=2).astype(bool)
        seen &= radii[None, None, :] <= rows_look[:, None, None] + 1e-9
        which = np.asarray(which, dtype=np.int64)
        cost = np.where(seen, self.fields[which[:, None, None], ci, cj], np.inf).reshape(k, -1)
        best = np.argmin(cost, axis=1)
        here = self.cost_to_go(which, pos)
        sub = pts.reshape(k, -1, 2)[np.arange(k), best]
        sub = np.where((cost[np.arange(k), best] < here)[:, None], sub, goals)
        # the goal itself when in sight within the lookahead
        to_goal = goals - pos
        dist = np.hypot(*to_goal.T)
        near = dist <= rows_look
        if near.any():
            t = np.linspace(0.0, 1.0, int(look / (0.5 * step)) + 2)
            line = pos[near, None, :] + t[None, :, None] * to_goal[near, None, :]
            li, lj = self.cell_of(line)
            in_sight = self.free[li, lj].all(axis=1)
            rows = np.flatnonzero(near)[in_sight]
            sub[rows] = goals[rows]
        return sub


class RouteMaps:
    """One :class:`RouteMap` per room, kept for the run (rooms are identified by object)."""

    def __init__(self, config: RouteConfig = RouteConfig()) -> None:
        self.config = config
        self._maps: dict[int, tuple[Scenario, RouteMap]] = {}

    def get(self, scenario: Scenario) -> RouteMap:
        hit = self._maps.get(id(scenario))
        if hit is None or hit[0] is not scenario:
            m = RouteMap(scenario, self.config)
            m.prepare(scenario.points_ne_m)
            hit = (scenario, m)
            self._maps[id(scenario)] = hit
        return hit[1]
