"""The online map handed to the recorder's worker through shared memory.

Pickling a 400 x 400 float32 map (640 kB) and writing it down the worker's pipe held the
loop's GIL and pipe for 0.7 ms per map (bench/recording.py); copying it into shared memory
costs the copy alone. Two segments are used in turn, each a 16-byte header (int64 sequence
number) and the float32 cells: the writer marks a segment -1 while it copies, then writes
the map's sequence number; the reader copies the cells out and keeps them only when the
header shows the same number before and after (a seqlock), so a map being overwritten is
dropped, never read torn.
"""

from __future__ import annotations

from multiprocessing import resource_tracker, shared_memory

import numpy as np

_HEADER = 16


class MapWriter:
    """The loop's side: :meth:`write` copies a map into the next segment and returns what
    the reader needs (segment name, shape, sequence number)."""

    def __init__(self) -> None:
        self._segments: list[shared_memory.SharedMemory] = []
        self._old: list[shared_memory.SharedMemory] = []
        self._next = 0
        self._seq = 0

    def write(self, cells: np.ndarray) -> tuple[str, tuple[int, ...], int]:
        a = np.asarray(cells, dtype=np.float32)
        need = _HEADER + a.nbytes
        if not self._segments or self._segments[0].size < need:
            self._old += self._segments  # the reader may still hold them; freed at close
            size = int(need * 1.5) + 4096  # room for the map to grow
            self._segments = [shared_memory.SharedMemory(create=True, size=size)
                              for _ in range(2)]
        seg = self._segments[self._next]
        self._next = 1 - self._next
        self._seq += 1
        header = np.ndarray((1,), dtype=np.int64, buffer=seg.buf)
        header[0] = -1
        np.ndarray(a.shape, dtype=np.float32, buffer=seg.buf, offset=_HEADER)[...] = a
        header[0] = self._seq
        return seg.name, a.shape, self._seq

    def close(self) -> None:
        for seg in self._segments + self._old:
            seg.close()
            try:
                seg.unlink()
            except FileNotFoundError:
                pass
        self._segments, self._old = [], []


class MapReader:
    """The worker's side: :meth:`read` the cells of a written map, None when it was being
    overwritten."""

    def __init__(self) -> None:
        self._open: dict[str, shared_memory.SharedMemory] = {}

    def read(self, name: str, shape: tuple[int, ...], seq: int) -> np.ndarray | None:
        seg = self._open.get(name)
        if seg is None:
            seg = shared_memory.SharedMemory(name=name)
            # the writer owns the segment: this process's tracker must not unlink it at exit
            resource_tracker.unregister(seg._name, "shared_memory")  # type: ignore[attr-defined]
            self._open[name] = seg
        header = np.ndarray((1,), dtype=np.int64, buffer=seg.buf)
        if header[0] != seq:
            return None
        cells = np.ndarray(shape, dtype=np.float32, buffer=seg.buf, offset=_HEADER).copy()
        return cells if header[0] == seq else None

    def close(self) -> None:
        for seg in self._open.values():
            seg.close()
        self._open = {}
