"""Online 2-D occupancy map from the runtime's pose and range data.

Frame: local NED horizontal plane, metres. Cell ``(i, j)`` covers north
``[origin_n + i * res, origin_n + (i + 1) * res)`` and east
``[origin_e + j * res, origin_e + (j + 1) * res)``; row index = north, column = east.

Input is one scan in MAVLink OBSTACLE_DISTANCE semantics (the representation the policy
sees, see :mod:`autonomy.observation`): ``distances_cm`` (S,) uint16, element ``k`` centred
at ``angle_offset_deg + k * increment_deg`` clockwise from the nose (body FRD), in cm;
65535 = unknown (the beam changes nothing), any value above ``max_distance_cm`` = free up
to the maximum range (cleared, no hit). A reading ``r`` clears the cells the beam crosses
up to one cell before ``r`` and marks the cell at ``r`` as hit (log-odds, Thrun et al.,
Probabilistic Robotics ch. 9: ``l += l_hit`` / ``l += l_free``, clamped). Cells never seen
stay at 0 (unknown).

Memory: the map starts ``initial_size_m`` square around the first pose and grows in steps
of ``grow_step_m`` towards wherever a beam, the vehicle or a goal needs it, up to
``max_size_m`` per side; at that bound it scrolls (keeps the vehicle's surroundings and the
goal, forgets the far side). Per cell it keeps one float32 log-odds value, so a 60 x 60 m area
at 0.2 m is 300 x 300 x 4 B = 360 kB; the largest map (``max_size_m`` 120 m at 0.2 m) is
600 x 600 = 1.44 MB. Readings outside the largest map are clipped away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UINT16_UNKNOWN = 65535


@dataclass(frozen=True)
class OccupancyGridConfig:
    """resolution_m: cell side. initial_size_m / grow_step_m / max_size_m: extent (square
    side) at the start, growth step, upper bound (bounded memory). log_odds_hit /
    log_odds_free: added per scan to a hit / crossed cell; log_odds_min / log_odds_max:
    clamp (how fast a cell can change its mind). occupied_above: a cell is occupied when its
    log-odds exceeds this; free_below: free when below (between: unknown).
    join_gap_m / join_range_ratio: hits of adjacent sectors nearer than this to each other,
    with ranges within this fraction, are joined by a segment of hit cells (see ``_joins``;
    0 gap: off). join_log_odds_max: a joined cell is raised to at most this (above
    ``occupied_above``): a guess between two beams, which a narrow door seen from afar
    also fits, stays weak evidence that a beam through the door undoes in two scans and
    that the navigator's recovery may forget; direct hits go up to ``log_odds_max``.
    keep_strong_above: cells at or above this log-odds (about two direct hits) are not
    lowered by beams crossing them (a beam grazing a wall crosses its face cells short of
    its own hit); 0: off."""

    resolution_m: float = 0.2
    initial_size_m: float = 30.0
    grow_step_m: float = 10.0
    max_size_m: float = 120.0
    log_odds_hit: float = 0.85
    log_odds_free: float = -0.4
    log_odds_min: float = -2.0
    log_odds_max: float = 2.0
    occupied_above: float = 0.5
    free_below: float = -0.2
    join_gap_m: float = 1.5
    join_range_ratio: float = 0.15
    join_log_odds_max: float = 1.0
    keep_strong_above: float = 1.6

    def __post_init__(self) -> None:
        for name in ("resolution_m", "initial_size_m", "grow_step_m", "max_size_m",
                     "log_odds_hit", "log_odds_max"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"OccupancyGridConfig.{name} must be a positive number, "
                                 f"got {v!r}")
        for name in ("join_gap_m", "join_range_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"OccupancyGridConfig.{name} must be a number >= 0, got {v!r}")
        for name in ("log_odds_free", "log_odds_min"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v < 0):
                raise ValueError(f"OccupancyGridConfig.{name} must be a negative number, "
                                 f"got {v!r}")
        if self.initial_size_m > self.max_size_m:
            raise ValueError(f"OccupancyGridConfig.initial_size_m ({self.initial_size_m}) "
                             f"exceeds max_size_m ({self.max_size_m})")
        if not self.log_odds_min < self.free_below < 0 < self.occupied_above < self.log_odds_max:
            raise ValueError("OccupancyGridConfig: need log_odds_min < free_below < 0 < "
                             "occupied_above < log_odds_max")
        if not self.occupied_above < self.join_log_odds_max <= self.log_odds_max:
            raise ValueError(f"OccupancyGridConfig.join_log_odds_max "
                             f"({self.join_log_odds_max!r}) must be above occupied_above "
                             f"({self.occupied_above}) and at most log_odds_max "
                             f"({self.log_odds_max})")
        k = self.keep_strong_above
        if not (isinstance(k, int | float) and (k == 0 or self.occupied_above < k
                                                 <= self.log_odds_max)):
            raise ValueError(f"OccupancyGridConfig.keep_strong_above ({k!r}) must be 0 (off) or "
                             f"above occupied_above ({self.occupied_above}) and at most "
                             f"log_odds_max ({self.log_odds_max})")
        if self.resolution_m > 1.0:
            raise ValueError(f"OccupancyGridConfig.resolution_m {self.resolution_m} m is too "
                             "coarse for indoor doors (use <= 1 m, 0.1-0.2 m typical)")


class OccupancyGrid:
    """Log-odds grid that grows with the explored area (see module doc)."""

    def __init__(self, config: OccupancyGridConfig | None = None) -> None:
        self.config = config if config is not None else OccupancyGridConfig()
        self.res = float(self.config.resolution_m)
        self.log_odds = np.zeros((0, 0), dtype=np.float32)
        self.origin_ne_m = np.zeros(2)
        self.scans = 0
        # cells whose occupied state flipped in the last update, (K, 2) int [i, j]
        self.became_occupied = np.zeros((0, 2), dtype=np.int64)
        self.became_free = np.zeros((0, 2), dtype=np.int64)
        self.scrolled = False  # the last change dropped cells (the map is at its bound)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        return self.log_odds.shape  # type: ignore[return-value]

    @property
    def empty(self) -> bool:
        return self.log_odds.size == 0

    @property
    def nbytes(self) -> int:
        return int(self.log_odds.nbytes)

    def cell_of(self, pos_ne_m) -> np.ndarray:
        """Cell indices [i, j] (int) of points (..., 2) [north, east] m (may be outside)."""
        p = np.asarray(pos_ne_m, dtype=np.float64)
        return np.floor((p - self.origin_ne_m) / self.res).astype(np.int64)

    def center_of(self, cells) -> np.ndarray:
        """Centres [north, east] m of cells (..., 2) [i, j]."""
        return self.origin_ne_m + (np.asarray(cells, dtype=np.float64) + 0.5) * self.res

    def inside(self, cells) -> np.ndarray:
        c = np.asarray(cells)
        h, w = self.shape
        return (c[..., 0] >= 0) & (c[..., 0] < h) & (c[..., 1] >= 0) & (c[..., 1] < w)

    def occupied(self) -> np.ndarray:
        return self.log_odds > self.config.occupied_above

    def free(self) -> np.ndarray:
        return self.log_odds < self.config.free_below

    def unknown(self) -> np.ndarray:
        return ~(self.occupied() | self.free())

    # ------------------------------------------------------------------ extent
    def ensure_covers(self, lo_ne_m, hi_ne_m) -> bool:
        """Grow so the box [lo, hi] is inside, within ``max_size_m`` per side: at the bound
        the far side is dropped (a box larger than the bound keeps its centre). True when the
        array changed; ``scrolled`` says whether cells were dropped."""
        cfg = self.config
        lo = np.asarray(lo_ne_m, dtype=np.float64)
        hi = np.asarray(hi_ne_m, dtype=np.float64)
        if self.empty:
            centre = (lo + hi) / 2.0
            side = max(cfg.initial_size_m, float(np.max(hi - lo)) + cfg.grow_step_m)
            side = min(side, cfg.max_size_m)
            cells = int(math.ceil(side / self.res))
            self.origin_ne_m = np.floor((centre - cells * self.res / 2.0) / self.res) * self.res
            self.log_odds = np.zeros((cells, cells), dtype=np.float32)
            return True
        h, w = self.shape
        cur_lo = self.origin_ne_m
        cur_hi = self.origin_ne_m + np.array([h, w]) * self.res
        if np.all(lo >= cur_lo) and np.all(hi <= cur_hi):
            return False
        max_cells = int(math.ceil(cfg.max_size_m / self.res))
        step = int(math.ceil(cfg.grow_step_m / self.res))
        size = np.array([h, w])
        new_lo_c = np.zeros(2, dtype=int)  # new origin, in cells relative to the old one
        new_size = size.copy()
        for ax in range(2):
            need_lo = int(math.floor((lo[ax] - cur_lo[ax]) / self.res))
            need_hi = int(math.ceil((hi[ax] - cur_lo[ax]) / self.res))
            a, b = 0, size[ax]
            if need_lo < a:
                a = need_lo - step
            if need_hi > b:
                b = need_hi + step
            if b - a > max_cells:  # bounded: keep the box, drop the far side (scroll)
                if need_hi - need_lo >= max_cells:  # the box itself is too big: its centre
                    a = (need_lo + need_hi) // 2 - max_cells // 2
                elif need_lo < 0:  # growing downwards: drop the upper side
                    a = max(need_lo - step, need_hi - max_cells)
                else:  # growing upwards: drop the lower side
                    a = min(need_hi + step, need_lo + max_cells) - max_cells
                b = a + max_cells
            new_lo_c[ax], new_size[ax] = a, b - a
        if not (new_lo_c.any() or (new_size != size).any()):
            return False
        out = np.zeros(tuple(new_size), dtype=np.float32)
        src0 = np.maximum(new_lo_c, 0)
        src1 = np.minimum(new_lo_c + new_size, size)
        if np.all(src1 > src0):
            dst0 = src0 - new_lo_c
            dst1 = src1 - new_lo_c
            out[dst0[0]:dst1[0], dst0[1]:dst1[1]] = self.log_odds[src0[0]:src1[0], src0[1]:src1[1]]
        self.log_odds = out
        self.origin_ne_m = self.origin_ne_m + new_lo_c * self.res
        self.scrolled = self.scrolled or bool((new_lo_c > 0).any()
                                              or (new_lo_c + new_size < size).any())
        return True

    def clear_beyond(self, pos_ne_m, radius_m: float) -> None:
        """Forget (back to unknown) every cell farther than ``radius_m`` from ``pos_ne_m``:
        the "clear costmap" recovery, for a map whose far part (joined gaps, a door seen
        shut from afar) says there is no route."""
        if self.empty:
            return
        h, w = self.shape
        ci = self.origin_ne_m[0] + (np.arange(h) + 0.5) * self.res - float(pos_ne_m[0])
        cj = self.origin_ne_m[1] + (np.arange(w) + 0.5) * self.res - float(pos_ne_m[1])
        far = np.hypot(ci[:, None], cj[None, :]) > radius_m
        self.log_odds[far] = 0.0
        self.became_occupied = np.zeros((0, 2), dtype=np.int64)
        self.became_free = np.zeros((0, 2), dtype=np.int64)

    def forget_weak(self, below_log_odds: float) -> int:
        """Forget (back to unknown) the occupied cells whose log-odds is below
        ``below_log_odds``: evidence of about one hit, such as a join across a door seen
        once at a shallow angle, or a narrow door's jambs smeared into it. Walls seen again
        and again (log-odds at the clamp) stay, and so does the free space. Returns the
        number of cells forgotten."""
        if self.empty:
            return 0
        weak = (self.log_odds > self.config.occupied_above) & (self.log_odds < below_log_odds)
        self.log_odds[weak] = 0.0
        self.became_occupied = np.zeros((0, 2), dtype=np.int64)
        self.became_free = np.argwhere(weak)  # for CostGrid.sync
        return len(self.became_free)

    # ------------------------------------------------------------------ update
    def _joins(self, sector: np.ndarray, rng_m: np.ndarray, dirs: np.ndarray, rel: np.ndarray,
               count: int) -> tuple[np.ndarray, np.ndarray]:
        """Cells on the segments between the hits of ADJACENT sectors that are likely one
        surface: both hits, nearer than ``join_gap_m`` to each other, ranges within
        ``join_range_ratio``. A sector between them that saw farther (a door) breaks the
        chain, because only neighbours are joined. Fills the gaps between beams on a wall
        seen from afar, which a sparse lidar (10 deg between beams: 1.7 m at 10 m) leaves."""
        cfg = self.config
        slot = np.full(count, -1, dtype=np.int64)
        slot[sector] = np.arange(sector.size)
        b = slot[np.mod(sector + 1, count)]
        a = np.flatnonzero(b >= 0)
        b = b[a]
        if a.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        pa = rng_m[a, None] * dirs[a]
        pb = rng_m[b, None] * dirs[b]
        gap = np.hypot(*(pb - pa).T)
        near = np.minimum(rng_m[a], rng_m[b])
        keep = (gap <= cfg.join_gap_m) & (np.abs(rng_m[a] - rng_m[b]) <= cfg.join_range_ratio
                                          * near)
        if not keep.any():
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        pa, pb = pa[keep], pb[keep]
        m = max(2, int(math.ceil(cfg.join_gap_m / (self.res / 2.0))) + 1)
        s = np.linspace(0.0, 1.0, m)
        pts = (pa[:, None, :] + s[None, :, None] * (pb - pa)[:, None, :]) / self.res + rel
        return (np.floor(pts[..., 0]).astype(np.int64).ravel(),
                np.floor(pts[..., 1]).astype(np.int64).ravel())

    def _samples(self, max_m: float, step: float) -> np.ndarray:
        key = (max_m, step)
        if getattr(self, "_t_key", None) != key:
            self._t_key = key
            self._t = np.arange(0.0, max_m + step, step)
        return self._t

    def update(self, pos_ne_m, yaw_rad: float, distances_cm, increment_deg: float,
               angle_offset_deg: float, max_distance_cm: float,
               min_distance_cm: float = 0.0, movers: np.ndarray | None = None) -> None:
        """Integrate one scan taken at ``pos_ne_m`` [north, east] m with heading ``yaw_rad``
        (clockwise from north). Sets ``became_occupied`` / ``became_free``.

        ``movers`` (bool, one per element): elements whose return is a tracked moving
        obstacle (a walking person, :mod:`autonomy.perception`): they clear the cells in
        front of it as any return does, and mark nothing occupied, so a person walking
        through a door is not burnt into the map as a wall."""
        cfg = self.config
        d = np.asarray(distances_cm).reshape(-1).astype(np.float64)
        pos = np.asarray(pos_ne_m, dtype=np.float64).reshape(2)
        if not (np.all(np.isfinite(pos)) and math.isfinite(yaw_rad)):
            raise ValueError(f"map update needs a finite pose, got {pos.tolist()}, {yaw_rad}")
        known = d != UINT16_UNKNOWN
        max_m = float(max_distance_cm) / 100.0
        hit = known & (d <= max_distance_cm) & (d >= min_distance_cm)
        freeb = known & (d > max_distance_cm)
        use = hit | freeb
        if movers is not None:
            mv = np.asarray(movers, dtype=bool).reshape(-1)
            if mv.shape != d.shape:
                raise ValueError(f"movers must have one entry per scan element ({d.size}), "
                                 f"got {mv.size}")
            marks = hit & ~mv
        else:
            marks = hit
        k = np.flatnonzero(use)
        ang = yaw_rad + np.radians(angle_offset_deg + k * increment_deg)
        rng_m = np.where(hit[k], d[k] / 100.0, max_m)
        reach = pos + max_m * np.array([[-1.0, -1.0], [1.0, 1.0]])
        self.ensure_covers(reach[0] - self.res, reach[1] + self.res)
        h, w = self.shape
        step = self.res / 2.0
        t = self._samples(max_m, step)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (K, 2)
        rel = (pos - self.origin_ne_m) / self.res  # vehicle in cell units
        tc = t / self.res
        fi = np.floor(rel[0] + tc[None, :] * dirs[:, :1]).astype(np.int64)  # (K, T)
        fj = np.floor(rel[1] + tc[None, :] * dirs[:, 1:]).astype(np.int64)
        # a beam clears the cells of its samples at least one cell short of its reading
        clear = (t[None, :] <= (rng_m[:, None] - self.res)) & (fi >= 0) & (fi < h) \
            & (fj >= 0) & (fj < w)
        flat_free = fi[clear] * w + fj[clear]
        hk = marks[k]
        hi_ = np.floor(rel[0] + rng_m[hk] / self.res * dirs[hk, 0]).astype(np.int64)
        hj_ = np.floor(rel[1] + rng_m[hk] / self.res * dirs[hk, 1]).astype(np.int64)
        ok = (hi_ >= 0) & (hi_ < h) & (hj_ >= 0) & (hj_ < w)
        flat_hit = hi_[ok] * w + hj_[ok]
        flat_join = np.zeros(0, dtype=np.int64)
        if cfg.join_gap_m > 0 and hk.sum() > 1:
            ji, jj = self._joins(k[hk], rng_m[hk], dirs[hk], rel, d.size)
            okj = (ji >= 0) & (ji < h) & (jj >= 0) & (jj < w)
            flat_join = ji[okj] * w + jj[okj]
        lo = self.log_odds.reshape(-1)
        # repeated indices write the same value (one update per cell and scan); a cell that
        # is both crossed and hit takes the hit, from its value before this scan
        old_hit = lo[flat_hit]
        old_join = lo[flat_join]
        touched = np.concatenate([flat_free, flat_hit, flat_join])
        before_occ = lo[touched] > cfg.occupied_above
        freed = np.maximum(lo[flat_free] + cfg.log_odds_free, cfg.log_odds_min)
        if cfg.keep_strong_above > 0:
            # a beam that grazes a wall crosses the wall's face cells short of its own hit:
            # cells that direct hits made strong keep their value
            freed = np.where(lo[flat_free] >= cfg.keep_strong_above, lo[flat_free], freed)
        lo[flat_free] = freed
        # a joined cell (a guess between two beams) rises to at most join_log_odds_max,
        # and never lowers what direct hits built
        lo[flat_join] = np.maximum(old_join, np.minimum(old_join + cfg.log_odds_hit,
                                                        cfg.join_log_odds_max))
        lo[flat_hit] = np.minimum(old_hit + cfg.log_odds_hit, cfg.log_odds_max)
        after_occ = lo[touched] > cfg.occupied_above
        up = np.unique(touched[after_occ & ~before_occ])
        down = np.unique(touched[before_occ & ~after_occ])
        self.became_occupied = np.stack([up // w, up % w], axis=1)
        self.became_free = np.stack([down // w, down % w], axis=1)
        self.scans += 1
