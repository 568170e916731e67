"""Global planning on the online map: an inflated cost grid, grid A*, line-of-sight pruning.

Costs (``CostGrid``, one float32 weight per map cell, what the A* pays to enter a cell):

* a cell within ``lethal_m`` (the vehicle radius less the map's quantisation of a surface)
  of an occupied cell's centre is lethal (``inf``);
* between that and ``inflation_m`` the cost decays from ``1 + inflation_cost`` to 1
  (quadratically), so routes keep off walls where they can, as Nav2's inflation layer does;
* free cells cost 1, unknown cells ``unknown_cost`` (1.5): unknown space is optimistic,
  so the plan explores, but a route through mapped free space is preferred to a shortcut
  through a gap the sparse scan has not closed yet;
* ``blocked`` cells (marked by a stall, see :mod:`autonomy.navigation.navigator`) are lethal.

The weights are kept up to date incrementally from the map's ``became_occupied`` /
``became_free`` cells (a stamp of the inflation kernel per new occupied cell, a local
re-computation around a few freed ones, or over the bounding box of many freed at once
when it covers at most a quarter of the map), so an update costs what changed, not the
map's size. When many cells are freed at once all over the map their old costs stay
(higher: safe, never optimistic) and ``stale`` is set until the next :meth:`rebuild`.

A* is ``pyastar2d`` (a C++ grid A*, 8-connected, a move pays the weight of the cell it
enters; chosen over scikit-image's MCP and scipy's csgraph because it searches from start to
goal only and measured fastest on 300 x 300 grids, see docs/navigation.md). Its path is a
chain of cells; ``prune`` keeps the farthest cell along it that is in line of sight
(no cell closer than ``los_clearance_m`` to an occupied cell on the straight segment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pyastar2d
from scipy import ndimage

from autonomy.navigation.grid import OccupancyGrid


@dataclass(frozen=True)
class PlannerConfig:
    """vehicle_radius_m: the vehicle's radius. surface_quantisation_m: how far beyond a
    surface the map may put it: a hit marks the cell it falls in, whose centre lies up to
    half a cell (0.1 m at 0.2 m cells) past the surface along the wall, so a door's jamb
    hits landing in the cells just inside the opening make it look that much narrower on
    each side. The lethal distance from an occupied cell's centre is ``lethal_m =
    vehicle_radius_m - surface_quantisation_m`` (0.2 m): with the full radius a 0.8 m door
    (2 r + 0.2) whose jamb cells lie inside the opening has occupied centres 0.6 m apart and
    no free cell 0.3 m from both, and the planner routes round the wall instead (the door
    benchmark: 0 % of goals through 0.8 m doors; 93 % with 0.2 m). The braking shield keeps
    the real distance from the real scan. inflation_m / inflation_cost: soft cost zone and
    its peak extra cost per cell. los_clearance_m: a straight shortcut must keep this from
    occupied cells (>= radius). unknown_cost: weight of a never-seen cell (>= 1; 1 = fully
    optimistic)."""

    vehicle_radius_m: float = 0.3
    inflation_m: float = 1.0
    inflation_cost: float = 6.0
    los_clearance_m: float = 0.4
    unknown_cost: float = 1.5
    surface_quantisation_m: float = 0.1

    @property
    def lethal_m(self) -> float:
        """Lethal distance (m) of a cell centre from an occupied cell's centre."""
        return self.vehicle_radius_m - self.surface_quantisation_m

    def __post_init__(self) -> None:
        for name in ("vehicle_radius_m", "inflation_m", "los_clearance_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"PlannerConfig.{name} must be a positive number, got {v!r}")
        q = self.surface_quantisation_m
        if not (isinstance(q, int | float) and math.isfinite(q) and 0 <= q < self.vehicle_radius_m):
            raise ValueError(f"PlannerConfig.surface_quantisation_m must be in [0, "
                             f"vehicle_radius_m = {self.vehicle_radius_m}), got {q!r}")
        if not (math.isfinite(self.unknown_cost) and self.unknown_cost >= 1):
            raise ValueError(f"PlannerConfig.unknown_cost must be >= 1, got {self.unknown_cost!r}")
        if not (math.isfinite(self.inflation_cost) and self.inflation_cost >= 0):
            raise ValueError(f"PlannerConfig.inflation_cost must be >= 0, got "
                             f"{self.inflation_cost!r}")
        if self.inflation_m < self.vehicle_radius_m:
            raise ValueError(f"PlannerConfig.inflation_m ({self.inflation_m}) must be >= "
                             f"vehicle_radius_m ({self.vehicle_radius_m})")
        if self.los_clearance_m < self.vehicle_radius_m:
            raise ValueError(f"PlannerConfig.los_clearance_m ({self.los_clearance_m}) must "
                             f"be >= vehicle_radius_m ({self.vehicle_radius_m})")

    def cost_at(self, distance_m: np.ndarray) -> np.ndarray:
        """Weight of a cell whose centre is ``distance_m`` from the nearest occupied centre."""
        d = np.asarray(distance_m, dtype=np.float64)
        lethal = self.lethal_m
        span = max(self.inflation_m - lethal, 1e-9)
        f = np.clip((self.inflation_m - d) / span, 0.0, 1.0)
        cost = 1.0 + self.inflation_cost * f * f
        # a centre at the lethal distance (to 1 um: a neighbour cell at 0.2 m) is not lethal
        return np.where(d < lethal - 1e-6, np.inf, cost).astype(np.float32)


class CostGrid:
    """Planner weights over an :class:`OccupancyGrid`, kept in step with it by ``sync``."""

    def __init__(self, grid: OccupancyGrid, config: PlannerConfig | None = None) -> None:
        self.grid = grid
        self.config = config if config is not None else PlannerConfig()
        self.weights = np.ones(grid.shape, dtype=np.float32)
        self.blocked = np.zeros(grid.shape, dtype=bool)
        self._origin = grid.origin_ne_m.copy()
        self.max_local_frees = 8
        self.stale = False  # some freed cells still carry their old costs
        # (n_min, n_max, e_min, e_max) m: the flight area (a geofence, a building's
        # footprint); the planner never routes outside it. None: unbounded
        self.fence_ne_m: tuple[float, float, float, float] | None = None
        self._fence_mask: tuple[tuple, np.ndarray] | None = None
        self.rebuild()

    @cached_property
    def _kernel(self) -> tuple[int, np.ndarray]:
        r = int(math.ceil(self.config.inflation_m / self.grid.res))
        ii, jj = np.mgrid[-r:r + 1, -r:r + 1]
        return r, self.config.cost_at(np.hypot(ii, jj) * self.grid.res)

    @cached_property
    def los_limit(self) -> float:
        """Largest weight a line-of-sight cell may have (cost at ``los_clearance_m``)."""
        c = self.config
        return float(c.cost_at(np.array(c.los_clearance_m))) + 1e-4

    def rebuild(self) -> None:
        """Recompute every weight from the map (a distance transform of the whole grid)."""
        self.stale = False
        self.weights = self._weights_of(self.grid.occupied())
        self._apply_blocked()

    def _weights_of(self, occ: np.ndarray) -> np.ndarray:
        if not occ.any():
            return np.ones(occ.shape, dtype=np.float32)
        d = ndimage.distance_transform_edt(~occ) * self.grid.res
        return self.config.cost_at(d)

    def _apply_blocked(self) -> None:
        if self.blocked.any():
            self.weights[self.blocked] = np.inf

    def _follow_growth(self) -> None:
        """The map was padded: pad the weights and blocked cells the same way."""
        g = self.grid
        if self.weights.size == 0:
            self.weights = np.ones(g.shape, dtype=np.float32)
            self.blocked = np.zeros(g.shape, dtype=bool)
            self._origin = g.origin_ne_m.copy()
            return
        shift = np.rint((self._origin - g.origin_ne_m) / g.res).astype(int)
        h, w = g.shape
        oh, ow = self.weights.shape
        pad = ((shift[0], h - oh - shift[0]), (shift[1], w - ow - shift[1]))
        self.weights = np.pad(self.weights, pad, constant_values=1.0)
        self.blocked = np.pad(self.blocked, pad, constant_values=False)
        self._origin = g.origin_ne_m.copy()

    def sync(self) -> None:
        """Bring the weights up to date with the map's last update."""
        g = self.grid
        if g.scrolled:  # cells were dropped: start again from the map
            g.scrolled = False
            self._origin = g.origin_ne_m.copy()
            self.blocked = np.zeros(g.shape, dtype=bool)
            self.rebuild()
            return
        # origins are whole cells apart: any difference is a growth
        if self.weights.shape != g.shape or \
                float(np.abs(self._origin - g.origin_ne_m).max()) > 1e-6 * g.res:
            self._follow_growth()
        r, kernel = self._kernel
        h, w = g.shape
        for i, j in g.became_occupied:
            i0, i1, j0, j1 = max(i - r, 0), min(i + r + 1, h), max(j - r, 0), min(j + r + 1, w)
            k = kernel[i0 - i + r:i1 - i + r, j0 - j + r:j1 - j + r]
            np.maximum(self.weights[i0:i1, j0:j1], k, out=self.weights[i0:i1, j0:j1])
        if g.became_free.size:
            freed = g.became_free
            if len(freed) > self.max_local_frees:
                lo, hi = freed.min(axis=0) - r, freed.max(axis=0) + r + 1
                if np.prod(np.minimum(hi, (h, w)) - np.maximum(lo, 0)) * 4 <= h * w:
                    # many cells freed at once, within one scan's reach: re-compute their
                    # bounding box (plus the kernel radius) in one go
                    self._recompute(g.occupied(), lo, hi)
                    return
                # spread over the map: keep their (higher, safe) costs until the next
                # rebuild, which the navigator asks for before it gives a goal up
                self.stale = True
                return
            # re-compute around the freed cells, tile by tile
            tile = 4 * r + 1
            keys = np.unique(freed // tile, axis=0)
            occ_all = g.occupied()
            for key in keys:
                lo = key * tile - r
                hi = key * tile + tile + r
                self._recompute(occ_all, lo, hi)

    def _recompute(self, occ_all: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """Weights of cells [lo, hi) from the occupied cells up to the kernel radius beyond."""
        r, _ = self._kernel
        h, w = self.grid.shape
        p0, p1 = np.maximum(lo - r, 0), np.minimum(hi + r, (h, w))
        patch = self._weights_of(occ_all[p0[0]:p1[0], p0[1]:p1[1]])
        a0, a1 = np.maximum(lo, 0), np.minimum(hi, (h, w))
        if np.any(a1 <= a0):
            return
        self.weights[a0[0]:a1[0], a0[1]:a1[1]] = \
            patch[a0[0] - p0[0]:a1[0] - p0[0], a0[1] - p0[1]:a1[1] - p0[1]]
        view = self.weights[a0[0]:a1[0], a0[1]:a1[1]]
        view[self.blocked[a0[0]:a1[0], a0[1]:a1[1]]] = np.inf

    def block(self, cells: np.ndarray) -> None:
        """Mark cells (K, 2) [i, j] lethal until :meth:`unblock` (a stall's memory)."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        c = c[self.grid.inside(c)]
        self.blocked[c[:, 0], c[:, 1]] = True
        self.weights[c[:, 0], c[:, 1]] = np.inf

    def release(self, cells: np.ndarray) -> None:
        """Unmark blocked cells (K, 2) [i, j] and recompute the weights around them."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        c = c[self.grid.inside(c)]
        if c.size == 0:
            return
        self.blocked[c[:, 0], c[:, 1]] = False
        self._recompute(self.grid.occupied(), c.min(axis=0), c.max(axis=0) + 1)

    def unblock(self) -> None:
        if self.blocked.any():
            self.blocked[:] = False
            self.rebuild()

    # ------------------------------------------------------------------ queries
    def plan_weights(self) -> np.ndarray:
        """What A* pays per cell: the inflated weights, at least ``unknown_cost`` on cells
        the map does not know."""
        u = self.config.unknown_cost
        w = self.weights
        if u > 1.0:
            lo = self.grid.log_odds
            cfg = self.grid.config
            unknown = (lo >= cfg.free_below) & (lo <= cfg.occupied_above)
            w = np.where(unknown, np.maximum(w, np.float32(u)), w)
        if self.fence_ne_m is not None:
            outside = self.outside_fence()
            if outside.any():
                w = w.copy() if w is self.weights else w
                w[outside] = np.inf
        return w

    def outside_fence(self) -> np.ndarray:
        """(I, J) bool: cells whose centre lies outside ``fence_ne_m`` shrunk by the vehicle
        radius (all False without a fence)."""
        g = self.grid
        if self.fence_ne_m is None or g.empty:
            return np.zeros(g.shape, dtype=bool)
        key = (self.fence_ne_m, tuple(g.origin_ne_m), g.shape)
        if self._fence_mask is not None and self._fence_mask[0] == key:
            return self._fence_mask[1]  # the map has not moved or grown since
        n_min, n_max, e_min, e_max = self.fence_ne_m
        r = self.config.vehicle_radius_m
        h, w = g.shape
        n = g.origin_ne_m[0] + (np.arange(h) + 0.5) * g.res
        e = g.origin_ne_m[1] + (np.arange(w) + 0.5) * g.res
        out_n = (n < n_min + r) | (n > n_max - r)
        out_e = (e < e_min + r) | (e > e_max - r)
        mask = out_n[:, None] | out_e[None, :]
        self._fence_mask = (key, mask)
        return mask

    def lethal(self, cells: np.ndarray) -> np.ndarray:
        c = np.asarray(cells)
        ok = self.grid.inside(c)
        out = np.ones(c.shape[:-1], dtype=bool)
        out[ok] = ~np.isfinite(self.weights[c[ok][:, 0], c[ok][:, 1]])
        return out

    def line_of_sight(self, a_ne_m: np.ndarray, b_ne_m: np.ndarray) -> np.ndarray:
        """For segments a -> b (a (2,) or (C, 2); b (C, 2)): True where every cell the segment
        crosses (sampled at res / 2) is inside the map with weight <= the LOS limit."""
        b = np.asarray(b_ne_m, dtype=np.float64).reshape(-1, 2)
        a = np.broadcast_to(np.asarray(a_ne_m, dtype=np.float64), b.shape)
        length = np.hypot(*(b - a).T)
        n = int(math.ceil(float(length.max(initial=0.0)) / (self.grid.res / 2.0))) + 1
        s = np.linspace(0.0, 1.0, max(n, 2))
        pts = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
        cells = self.grid.cell_of(pts)
        ok = self.grid.inside(cells)
        wv = np.full(ok.shape, np.inf, dtype=np.float32)
        wv[ok] = self.weights[cells[ok][:, 0], cells[ok][:, 1]]
        return np.all(wv <= self.los_limit, axis=1)


def astar(weights: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
          ) -> np.ndarray | None:
    """8-connected A* over ``weights`` (>= 1, inf = blocked): (K, 2) cells start..goal or
    None when no path exists. A start or goal on a blocked cell is the caller's to fix."""
    path = pyastar2d.astar_path(weights, start, goal, allow_diagonal=True)
    if path is None or len(path) == 0:
        return None
    return np.asarray(path, dtype=np.int64)


def path_length_m(points_ne_m: np.ndarray) -> float:
    p = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0
