"""Seeded link fault injection for datagram links: loss, delay, duplication, reordering.

Sans-I/O: a :class:`FaultInjector` takes datagrams with an explicit ``now_s`` and says
when each one (or its copy) is due; the caller owns sockets and timers. One injector
serves one direction of one link, so give each direction its own (and its own seed) to
keep the two directions independent.

Time is whatever clock the caller passes as ``now_s`` (the UDP endpoint passes wall-clock
seconds of its event loop: network faults happen in real time, not simulated time).

What each fault does to a datagram, in this order, with independent draws:

* loss: dropped with probability ``loss_pct / 100`` (nothing else happens to it);
* delay: released ``delay_s + U(0, jitter_s)`` after it arrived (jitter alone can reorder);
* reordering: with probability ``reorder_pct / 100`` held back a further ``reorder_hold_s``
  so that datagrams arriving after it overtake it;
* duplication: with probability ``duplicate_pct / 100`` a second, identical copy is released
  ``duplicate_gap_s`` after the first.

Datagrams that fall due at the same time keep their arrival order. A "datagram" may be any
object (the endpoint passes ``(bytes, source address)`` pairs for incoming traffic); the
injector never looks inside.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class LinkFaults:
    """Fault model of one link direction. All zero (the default) is a perfect link.

    Percentages are in [0, 100]; times in seconds (>= 0) of the caller's clock.
    """

    loss_pct: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate_pct: float = 0.0
    duplicate_gap_s: float = 0.0
    reorder_pct: float = 0.0
    reorder_hold_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("loss_pct", "duplicate_pct", "reorder_pct"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 100.0):
                raise ValueError(f"LinkFaults.{name} must be a percentage in [0, 100], got {v!r}")
        for name in ("delay_s", "jitter_s", "duplicate_gap_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"LinkFaults.{name} must be a finite time >= 0 s, got {v!r}")

    @property
    def is_perfect(self) -> bool:
        """True when nothing is ever dropped, delayed, duplicated or reordered."""
        return (
            self.loss_pct == 0.0
            and self.delay_s == 0.0
            and self.jitter_s == 0.0
            and self.duplicate_pct == 0.0
            and self.reorder_pct == 0.0
        )


@dataclass
class FaultStats:
    """Counters of one injector (datagrams)."""

    submitted: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    released: int = 0


@dataclass(order=True)
class _Held:
    due_s: float
    order: int
    datagram: Any = field(compare=False)


class FaultInjector:
    """Applies :class:`LinkFaults` to a stream of datagrams; deterministic for one seed.

    Usage: ``submit(d, now)`` for each arriving datagram, then ``release(now)`` returns the
    datagrams due by ``now`` (in due order); ``next_due_s()`` tells when to call again.
    ``submit`` followed by ``release`` at the same ``now`` passes a datagram through at once
    when it gets no delay.
    """

    def __init__(self, faults: LinkFaults, seed: int | np.random.SeedSequence = 0) -> None:
        if not isinstance(faults, LinkFaults):
            raise TypeError(f"faults must be a LinkFaults, got {type(faults).__name__}")
        self.faults = faults
        self.stats = FaultStats()
        self._rng = np.random.default_rng(seed)
        self._heap: list[_Held] = []
        self._order = 0

    def submit(self, datagram: Any, now_s: float) -> None:
        """A datagram arrives at ``now_s``: drop it or schedule its release(s)."""
        f = self.faults
        self.stats.submitted += 1
        # Always draw the same number of variates per datagram so one fault setting does
        # not shift the random stream of another.
        u_loss, u_jitter, u_reorder, u_dup = self._rng.random(4)
        if u_loss * 100.0 < f.loss_pct:
            self.stats.dropped += 1
            return
        due = now_s + f.delay_s + f.jitter_s * u_jitter
        if u_reorder * 100.0 < f.reorder_pct:
            due += f.reorder_hold_s
            self.stats.reordered += 1
        self._push(due, datagram)
        if u_dup * 100.0 < f.duplicate_pct:
            self.stats.duplicated += 1
            self._push(due + f.duplicate_gap_s, datagram)

    def release(self, now_s: float) -> list[Any]:
        """Datagrams due at or before ``now_s``, earliest first; removes them."""
        out: list[Any] = []
        while self._heap and self._heap[0].due_s <= now_s:
            out.append(heapq.heappop(self._heap).datagram)
        self.stats.released += len(out)
        return out

    def next_due_s(self) -> float:
        """When the earliest held datagram falls due; ``math.inf`` when none is held."""
        return self._heap[0].due_s if self._heap else math.inf

    def pending(self) -> int:
        """Number of datagrams (copies included) held and not yet released."""
        return len(self._heap)

    def _push(self, due_s: float, datagram: Any) -> None:
        heapq.heappush(self._heap, _Held(due_s, self._order, datagram))
        self._order += 1
