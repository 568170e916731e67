"""Where the scan has been seeing surfaces for a while: the static background.

A short memory of the scan's returns on a grid of ``cell_m`` cells in the local NED plane
([north, east] m). A cell is *background* at time ``t`` when returns have landed in it in a
streak that began at least ``settle_s`` before ``t`` (a streak ends when the cell goes
``forget_s`` without a return). Walls, pillars and furniture are hit scan after scan; a person
walking at 0.5 m/s or more crosses a 0.2 m cell in well under ``settle_s`` and leaves it, so
the cells a walker stands in are not background (unless it stops there). The points of a
wall seen at a grazing angle slide along the wall as the vehicle moves, but into cells other
elements of the scan hit before (the more grazing ones, farther along the wall): background.

The tracker leaves out of it the returns of the tracks that move (or move fast enough to
be moving), so that a walker leaves no trail of cells that a later walker would stand on.

Nothing here reads a clock; every call carries the vehicle time ``t_s``. The memory prunes
cells not hit for ``forget_s`` every ``_PRUNE_EVERY`` additions, so it holds about what the
scan saw over the last ``forget_s``.
"""

from __future__ import annotations

import math

import numpy as np

_PRUNE_EVERY = 20
_NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)]


class BackgroundMemory:
    """Cells of the static background (see the module docstring).

    cell_m: cell side (m). settle_s: how long a cell must have been hit before it counts.
    forget_s: a cell unhit this long starts over.
    """

    def __init__(self, cell_m: float, settle_s: float, forget_s: float) -> None:
        for name, v in (("cell_m", cell_m), ("settle_s", settle_s), ("forget_s", forget_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"BackgroundMemory.{name} must be a finite number > 0, got {v!r}")
        self.cell_m = float(cell_m)
        self.settle_s = float(settle_s)
        self.forget_s = float(forget_s)
        self.reset()

    def reset(self) -> None:
        """Forget every cell."""
        self._cells: dict[tuple[int, int], list[float]] = {}  # cell -> [streak start, last hit]
        self._adds = 0

    def __len__(self) -> int:
        return len(self._cells)

    def _keys(self, points_ne_m: np.ndarray) -> list[tuple[int, int]]:
        idx = np.floor(np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2) / self.cell_m)
        return [(int(i), int(j)) for i, j in idx.astype(np.int64)]

    def _settled(self, key: tuple[int, int], t_s: float) -> bool:
        cell = self._cells.get(key)
        return (cell is not None and t_s - cell[1] <= self.forget_s
                and t_s - cell[0] >= self.settle_s)

    def is_background(self, points_ne_m: np.ndarray, t_s: float) -> np.ndarray:
        """bool (k,): each point [north, east] m lies in or next to (3 x 3 cells) a
        background cell at time ``t_s``."""
        out = []
        for i, j in self._keys(points_ne_m):
            out.append(any(self._settled((i + di, j + dj), t_s) for di, dj in _NEIGHBOURS))
        return np.array(out, dtype=bool)

    def add(self, points_ne_m: np.ndarray, t_s: float) -> None:
        """Record returns at ``points_ne_m`` (k, 2) [north, east] m seen at time ``t_s``."""
        t = float(t_s)
        for key in self._keys(points_ne_m):
            cell = self._cells.get(key)
            if cell is None or t - cell[1] > self.forget_s:
                self._cells[key] = [t, t]
            else:
                cell[1] = t
        self._adds += 1
        if self._adds % _PRUNE_EVERY == 0:
            self._cells = {k: c for k, c in self._cells.items() if t - c[1] <= self.forget_s}
