"""True-map reachability: where a vehicle of a given radius fits, what connects, how far.

Frame: the room frame of :mod:`simvehicle.world.geometry` (NED horizontal plane, ``[north,
east]`` in metres, origin at the room's south-west corner). The free space is sampled on a
square grid: cell ``(i, j)`` covers ``[i*res, (i+1)*res) x [j*res, (j+1)*res)`` and is
*free* when its centre ``((i+0.5)*res, (j+0.5)*res)`` has ``Geometry.clearance >= radius``,
i.e. a vehicle disc of that radius centred there touches nothing. Cells are 8-connected.

Resolution error: the free grid decides each cell by its centre, so the grid's free space
differs from the true configuration space only within ``res/sqrt(2)`` of its boundary. A
passage narrower than the vehicle diameter plus about one cell can be missed, and one a
cell wider than the diameter is always found.

Path lengths (:func:`shortest_path_m`) come from a grid search that is then string-pulled
(every vertex that a straight segment on free cells can skip is skipped), so the result is
close to the any-angle optimum, not a grid length. The search picks which way round each
obstacle the path goes; a grid metric that misjudges directions picks the wrong way when
two ways are close. Two searches run: pyastar2d's 8-connected A* (fast, but it costs a
diagonal step like a straight one, so it misjudges lengths by up to 41 %), whose pulled
length bounds a Dijkstra search (scipy.sparse.csgraph) on a 16-connected grid (straight,
diagonal and knight moves at their true lengths: no grid path is misjudged by more than
2.8 %); the shorter pulled path wins. Error: in open space below ``res`` (end points
snap to cell centres); each corner the path bends round adds at most about ``2 * res``
(the kept vertex lies within a cell or so of the tangent point); the way chosen round
obstacles is at most 2.8 % longer than the best way, and in practice the same. At the
default 0.1 m that is a few centimetres per corner: within 1 % on building-scale paths.
Over 200 point pairs of generated buildings and rooms the A* alone came out 1.5 % long
on average (up to 15 %), the 16-connected search 0.02 % (up to 0.6 %) against the best of
the searches tried.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pyastar2d
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from simvehicle.world.geometry import Box, Cylinder, Geometry

_TILE_CELLS = 64  # clearance is computed tile by tile with the obstacles near each tile
_EIGHT = np.ones((3, 3), dtype=bool)  # 8-connectivity for scipy.ndimage.label
# Moves (di, dj) of the 16-connected search with the cells a knight move crosses (all must
# be free); each move also runs backwards. Straight and diagonal moves as in 8-connectivity.
_MOVES = (
    (0, 1, ()), (1, 0, ()), (1, 1, ()), (1, -1, ()),
    (1, 2, ((0, 1), (1, 1))), (2, 1, ((1, 0), (1, 1))),
    (1, -2, ((0, -1), (1, -1))), (2, -1, ((1, 0), (1, -1))),
)


@dataclass(frozen=True)
class FreeGrid:
    """Where a disc of ``vehicle_radius_m`` fits, on a ``resolution_m`` grid.

    ``free[i, j]`` is True when the cell centre ``((i+0.5)*res, (j+0.5)*res)`` [north,
    east] (m, room frame) has clearance >= the radius. Shape ``(ceil(size_n/res),
    ceil(size_e/res))``. Treat the array as read-only.
    """

    free: np.ndarray
    resolution_m: float
    vehicle_radius_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape  # type: ignore[return-value]

    def to_cell(self, points_ne_m: np.ndarray) -> np.ndarray:
        """Cells (N, 2) int [i, j] that contain the points (N, 2) [n, e] m, clipped to the
        grid (a point on the far wall falls in the last cell)."""
        pts = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
        cells = np.floor(pts / self.resolution_m).astype(np.int64)
        return np.clip(cells, 0, np.array(self.shape) - 1)

    def to_ne(self, cells: np.ndarray) -> np.ndarray:
        """Centres (N, 2) [n, e] m of cells (N, 2) [i, j]."""
        return (np.asarray(cells, dtype=np.float64).reshape(-1, 2) + 0.5) * self.resolution_m

    def is_free(self, points_ne_m: np.ndarray) -> np.ndarray:
        """Whether each point's cell is free, (N,) bool. Points outside the room: False."""
        pts = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
        inside = ((pts >= 0.0) & (pts <= np.array(self.shape) * self.resolution_m)).all(axis=1)
        cells = self.to_cell(pts)
        return inside & self.free[cells[:, 0], cells[:, 1]]

    @cached_property
    def labels(self) -> np.ndarray:
        """Connected-component label of every cell (0 = blocked, 1.. = components)."""
        return components(self)[0]

    @cached_property
    def weights(self) -> np.ndarray:
        """A* cost grid: 1 per free cell, inf where blocked (float32, as pyastar2d takes)."""
        return np.where(self.free, np.float32(1.0), np.float32(np.inf)).astype(np.float32)

    @cached_property
    def graph(self) -> csr_matrix:
        """16-connected move graph over the free cells (node ``i * J + j``, edge weights in
        cells). About 16 edges per free cell: up to ~70 MB for a 60 m x 60 m grid at 0.1 m."""
        return _move_graph(self.free)


def free_grid(geometry: Geometry, vehicle_radius_m: float,
              resolution_m: float = 0.1) -> FreeGrid:
    """The free grid of ``geometry`` for a vehicle disc of ``vehicle_radius_m`` (m).

    Exact at every cell centre (Geometry.clearance), computed tile by tile: each tile of
    cells only queries the obstacles whose bounding boxes come within the radius of it, so
    the cost grows with the cells, not cells x obstacles.
    """
    if not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise ValueError(f"resolution_m={resolution_m!r} must be a positive number of metres")
    if not vehicle_radius_m >= 0:
        raise ValueError(f"vehicle_radius_m={vehicle_radius_m!r} must be >= 0")
    ni = max(1, math.ceil(geometry.size_n_m / resolution_m - 1e-9))
    nj = max(1, math.ceil(geometry.size_e_m / resolution_m - 1e-9))
    lo, hi = _bounds(geometry)
    free = np.zeros((ni, nj), dtype=bool)
    for i0 in range(0, ni, _TILE_CELLS):
        for j0 in range(0, nj, _TILE_CELLS):
            i1, j1 = min(i0 + _TILE_CELLS, ni), min(j0 + _TILE_CELLS, nj)
            tile_lo = np.array([i0, j0]) * resolution_m - vehicle_radius_m
            tile_hi = np.array([i1, j1]) * resolution_m + vehicle_radius_m
            near = ((hi >= tile_lo) & (lo <= tile_hi)).all(axis=1)
            shapes = [s for s, k in zip(geometry.boxes + geometry.cylinders, near, strict=True)
                      if k]
            local = Geometry(geometry.size_n_m, geometry.size_e_m,
                             tuple(s for s in shapes if isinstance(s, Box)),
                             tuple(s for s in shapes if isinstance(s, Cylinder)))
            ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
            centres = (np.c_[ii.ravel(), jj.ravel()] + 0.5) * resolution_m
            free[i0:i1, j0:j1] = (local.clearance(centres) >= vehicle_radius_m).reshape(ii.shape)
    return FreeGrid(free, float(resolution_m), float(vehicle_radius_m))


def _bounds(geometry: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding boxes (lo, hi), each (B + C, 2), boxes first then cylinders."""
    lo, hi = [], []
    for b in geometry.boxes:
        c = b.corners()
        lo.append(c.min(axis=0))
        hi.append(c.max(axis=0))
    for c in geometry.cylinders:
        centre = np.array([c.center_n_m, c.center_e_m])
        lo.append(centre - c.radius_m)
        hi.append(centre + c.radius_m)
    if not lo:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.array(lo), np.array(hi)


def components(grid: FreeGrid) -> tuple[np.ndarray, int]:
    """Label the 8-connected free components: (labels (I, J) int, count); 0 = blocked."""
    labels, count = ndimage.label(grid.free, structure=_EIGHT)
    return labels, int(count)


def reachable(grid: FreeGrid, points_ne_m: np.ndarray) -> bool:
    """Whether all points (N, 2) [n, e] m lie in free cells of one connected component."""
    pts = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return True
    if not grid.is_free(pts).all():
        return False
    cells = grid.to_cell(pts)
    ids = grid.labels[cells[:, 0], cells[:, 1]]
    return bool((ids == ids[0]).all())


def unreachable_points(grid: FreeGrid, points_ne_m: np.ndarray) -> list[int]:
    """Indices of the points not in free cells of the largest component that holds one of
    them (empty when :func:`reachable`). For error messages."""
    pts = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
    free = grid.is_free(pts)
    cells = grid.to_cell(pts)
    ids = np.where(free, grid.labels[cells[:, 0], cells[:, 1]], 0)
    if not (ids > 0).any():
        return list(range(len(pts)))
    best = np.bincount(ids[ids > 0]).argmax()
    return [k for k, v in enumerate(ids) if v != best]


def shortest_path(grid: FreeGrid, a_ne_m, b_ne_m) -> np.ndarray | None:
    """The shortest collision-free path from ``a`` to ``b`` [n, e] m on the free grid,
    string-pulled: (K, 2) [n, e] m vertices, the first ``a`` and the last ``b``; None when
    either point is blocked or they lie in different components. Accuracy: module
    docstring."""
    a = np.asarray(a_ne_m, dtype=np.float64).reshape(2)
    b = np.asarray(b_ne_m, dtype=np.float64).reshape(2)
    ends = np.stack([a, b])
    if not grid.is_free(ends).all():
        return None
    ca, cb = grid.to_cell(ends)
    if grid.labels[ca[0], ca[1]] != grid.labels[cb[0], cb[1]]:
        return None
    if (ca == cb).all():
        return ends
    cells = pyastar2d.astar_path(grid.weights, (int(ca[0]), int(ca[1])),
                                 (int(cb[0]), int(cb[1])), allow_diagonal=True)
    if cells is None:  # cannot happen for one component; kept for safety
        return None
    best = _pulled(grid, cells, a, b)
    # A 16-connected grid path is at most 2.8 % over its any-angle length, and the pulled
    # A* path is a real path: the best 16-connected path should cost less than this bound
    # (in cells); if the search stops short of the goal, the A* path is kept.
    limit = 1.05 * _length(best) / grid.resolution_m + 10.0
    start, goal = int(ca[0]) * grid.shape[1] + int(ca[1]), int(cb[0]) * grid.shape[1] + int(cb[1])
    dist, pred = dijkstra(grid.graph, indices=start, limit=limit, return_predecessors=True)
    if np.isfinite(dist[goal]):
        nodes = [goal]
        while nodes[-1] != start:
            nodes.append(int(pred[nodes[-1]]))
        nodes = np.array(nodes[::-1])
        other = _pulled(grid, np.c_[nodes // grid.shape[1], nodes % grid.shape[1]], a, b)
        if _length(other) < _length(best):
            best = other
    return best


def shortest_path_m(grid: FreeGrid, a_ne_m, b_ne_m) -> float | None:
    """Length (m) of :func:`shortest_path`, None when unreachable. For SPL (success
    weighted by path length): the shortest-path term of each episode."""
    path = shortest_path(grid, a_ne_m, b_ne_m)
    return None if path is None else _length(path)


def _length(path: np.ndarray) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum())


def _pulled(grid: FreeGrid, cells: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The string-pulled path through cell centres ``cells`` with the exact end points."""
    pts = grid.to_ne(cells)
    pts[0], pts[-1] = a, b
    return _string_pull(grid, pts)


def _move_graph(free: np.ndarray) -> csr_matrix:
    ni, nj = free.shape
    idx = np.arange(ni * nj).reshape(ni, nj)
    rows, cols, weights = [], [], []
    for di, dj, via in _MOVES:
        j0, j1 = max(0, -dj), nj - max(0, dj)
        src = (slice(0, ni - di), slice(j0, j1))
        dst = (slice(di, ni), slice(j0 + dj, j1 + dj))
        ok = free[src] & free[dst]
        for vi, vj in via:
            ok &= free[vi:ni - di + vi, j0 + vj:j1 + vj]
        rows.append(idx[src][ok])
        cols.append(idx[dst][ok])
        weights.append(np.full(int(ok.sum()), math.hypot(di, dj)))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    return csr_matrix((np.r_[w, w], (np.r_[r, c], np.r_[c, r])), shape=(ni * nj, ni * nj))


def _string_pull(grid: FreeGrid, pts: np.ndarray) -> np.ndarray:
    """Keep from each kept vertex only the farthest later vertex it sees on the free grid."""
    keep = [0]
    last = len(pts) - 1
    while keep[-1] != last:
        i = keep[-1]
        seen = _visible(grid, pts[i], pts[i + 1:])
        # The next grid vertex is always a neighbour cell (visible); take the farthest seen.
        j = i + 1 + int(np.nonzero(seen)[0].max()) if seen.any() else i + 1
        keep.append(j)
    return pts[keep]


def _visible(grid: FreeGrid, p: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Whether the straight segment from ``p`` to each target stays in free cells, sampled
    every <= res/2 along its length. (T,) bool."""
    length = np.hypot(*(targets - p).T)
    steps = max(2, math.ceil(length.max() / (0.5 * grid.resolution_m)) + 1)
    t = np.linspace(0.0, 1.0, steps)
    samples = p + t[None, :, None] * (targets - p)[:, None, :]  # (T, S, 2)
    cells = grid.to_cell(samples.reshape(-1, 2))
    ok = grid.free[cells[:, 0], cells[:, 1]].reshape(len(targets), steps)
    return ok.all(axis=1)
