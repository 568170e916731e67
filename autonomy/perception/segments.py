"""One planar scan -> world-frame points -> segments -> person-sized candidates.

Frames and signs (the design brief): positions are local NED horizontal ``[north, east]`` in
metres, yaw is clockwise from north in radians. The scan is in OBSTACLE_DISTANCE semantics
(:class:`autonomy.safety.RangeScan`): ``distances_cm`` (S,) uint16, element ``i`` centred at
``angle_offset_deg + i * increment_deg`` clockwise from the nose (body FRD); a value
``<= max_distance_cm`` is a return (0 included: touching), above it "free, no return within
range", 65535 unknown / not used. Element ``i`` seen from ``pos_ne_m`` with yaw ``psi`` lies
at world bearing ``theta = psi + bearing_i``, i.e. at ``pos + r (cos theta, sin theta)``.

A range is the nearest surface in the element's sector, truncated to whole centimetres (as
PX4 and the simulator convert metres): half a centimetre is added back (the mean of the
truncation).

**Segments.** Returns of adjacent elements (element ``S_used - 1`` is adjacent to element 0
when the used elements cover 360 deg) belong to one segment unless their ranges differ by more
than ``jump_min_m + jump_per_m * min(r_a, r_b)``: a fixed part for the size of things (a
person standing 0.25 m in front of a wall 3 m away is split from it: its near side is 0.75 m
in front of the wall, more than 0.3 + 0.05 x 2.25 = 0.41 m) plus a part that grows with
range, since two beams ``w`` apart hit a surface inclined at ``phi`` to the line of sight
``r w / tan(phi)`` apart in range: the farther the surface, the larger the steps its beams
see. With 5 deg elements the defaults keep a surface inclined at 60 deg or more to the line of
sight in one piece at any range (30 deg or more within 3 m); a wall seen more obliquely falls
into short pieces, which the occlusion flags and the surface test below tell apart from
people. An element without a return (free or unknown) ends a segment.

**Occlusion.** An end of a segment is *occluded* when the element beyond it is nearer (a
return split off by the jump) or unknown (or lies beyond the scanned arc): the object may go
on behind it, so its extent and centre are only partly seen. A free element beyond an end
near the maximum range (within one jump threshold of it) counts as occluding too: the surface
may go on beyond the range (a wall 10 m away seen by one element of a 10 m lidar). A person
standing in the open or in front of a wall has both ends visible (the elements beyond are
farther or free); the pieces of a wall seen at a grazing angle, and the wall left and right
of a nearer person or pillar, have at least one end occluded.

**Surface test.** A piece of a wall next to a door (or any gap) seen at a grazing angle has
both ends visible: the gap beyond one end, the farther wall beyond the other. Its points lie
on the straight line through the next two returns beyond one of its ends (the wall going on),
within ``surface_tol_m + surface_tol_per_m x range``: :attr:`Segment.on_surface`. A person's
near side is at least its radius off the line of a wall it stands at.

**Person candidates.** A segment whose points lie within ``max_width_m`` of each other (one
element included: a coarse scan sees a person with one element). A person is taken as a
vertical cylinder of radius ``r``: the returns lie on its near side, the nearest at the range
of the centre minus ``r`` (exactly, for a sector holding the line of sight to the centre,
since each element is the nearest surface in its sector). The centre is estimated on the line
of sight through the segment's centroid, at the nearest range plus ``r``: the centroid pushed
away from the vehicle by about ``r``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

UINT16_UNKNOWN = 65535
"""OBSTACLE_DISTANCE marker for an unknown / unused element."""

JUMP_MIN_M = 0.3
"""Range step (m) that always splits two adjacent returns, beside the part growing with range."""

JUMP_PER_M = 0.05
"""More range step allowed per metre of range (dimensionless), see the module docstring."""

MAX_WIDTH_M = 0.9
"""Widest segment (m, extent of its points) taken as a person."""

PERSON_RADIUS_M = 0.25
"""Assumed radius (m) of a person seen as a vertical cylinder."""

SURFACE_TOL_M = 0.08
"""Surface test: a segment within this (m) of the line through the next two returns
beyond one of its ends continues that surface..."""

SURFACE_TOL_PER_M = 0.01
"""... plus this much per metre of range (dimensionless)."""

_TRUNCATION_M = 0.005  # the mean of whole-cm truncation


@dataclass(frozen=True, eq=False)
class Segment:
    """A run of adjacent returns of one scan that belong together.

    element_indices: (k,) int, scan element indices in clockwise order (they may wrap from
      the last used element to 0). points_ne_m: (k, 2) their world points [north, east] m.
    ranges_m: (k,) their ranges from the vehicle. centroid_ne_m: (2,) mean of the points.
    width_m: largest distance between two of its points (0 for one element).
    nearest_range_m: the smallest of ``ranges_m``.
    occluded_start / occluded_end: the element before the first / after the last (clockwise)
      is nearer or unknown, so the object may continue hidden behind it.
    on_surface: its points continue the straight line of the next two returns beyond one of
      its ends: a piece of a wall cut off by the jump rule, not an object of its own.
    """

    element_indices: np.ndarray
    points_ne_m: np.ndarray
    ranges_m: np.ndarray
    centroid_ne_m: np.ndarray
    width_m: float
    nearest_range_m: float
    occluded_start: bool
    occluded_end: bool
    on_surface: bool = False

    @property
    def occluded(self) -> bool:
        """True when either end may be hidden behind something nearer (only partly seen)."""
        return self.occluded_start or self.occluded_end


@dataclass(frozen=True, eq=False)
class PersonCandidate:
    """A person-sized segment and the estimated centre of the person it may be.

    centre_ne_m: (2,) estimated centre [north, east] m. range_m: vehicle to that centre (m).
    bearing_rad: world bearing of the line of sight to it, clockwise from north.
    partial: the segment has an occluded end (see :class:`Segment`).
    """

    segment: Segment
    centre_ne_m: np.ndarray
    range_m: float
    bearing_rad: float
    partial: bool


# ------------------------------------------------------------------------------ input checks


def check_pose(pos_ne_m: Any, yaw_rad: Any) -> tuple[np.ndarray, float]:
    """``pos_ne_m`` as a finite float (2,) array [north, east] m and ``yaw_rad`` as a finite
    float; ValueError otherwise."""
    try:
        pos = np.asarray(pos_ne_m, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"pos_ne_m must be [north, east] in metres, got {pos_ne_m!r}") from None
    if pos.shape != (2,):
        raise ValueError(f"pos_ne_m must have shape (2,) as [north, east] in metres, got "
                         f"shape {pos.shape}; for a NED position pass pos_ned_m[:2]")
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"pos_ne_m must be finite, got {pos.tolist()}")
    try:
        yaw = float(yaw_rad)
    except (TypeError, ValueError):
        raise ValueError(f"yaw_rad must be a number (rad, clockwise from north), got "
                         f"{yaw_rad!r}") from None
    if not math.isfinite(yaw):
        raise ValueError(f"yaw_rad must be finite, got {yaw}")
    return pos, yaw


def check_scan(scan: Any) -> tuple[np.ndarray, float, float, float]:
    """(distances_cm as int64 (S,), increment_deg, angle_offset_deg, max_distance_cm) of a
    :class:`autonomy.safety.RangeScan` (or anything with those fields), checked; ValueError
    on anything malformed."""
    try:
        raw = scan.distances_cm
        inc = float(scan.increment_deg)
        offset = float(scan.angle_offset_deg)
        max_cm = float(scan.max_distance_cm)
    except (AttributeError, TypeError, ValueError) as exc:
        raise ValueError(f"scan must be an autonomy.safety.RangeScan, got "
                         f"{type(scan).__name__} ({exc})") from None
    d = np.asarray(raw)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"scan.distances_cm must be a non-empty 1-D array, got shape {d.shape}")
    if not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        raise ValueError(f"scan.distances_cm must hold numbers, got dtype {d.dtype}")
    if np.issubdtype(d.dtype, np.floating) and not np.all(np.isfinite(d)):
        raise ValueError("scan.distances_cm must be finite (65535 marks unknown)")
    if np.any(d < 0) or np.any(d > UINT16_UNKNOWN):
        raise ValueError("scan.distances_cm must be uint16 centimetres in [0, 65535]")
    if not (math.isfinite(inc) and 0.0 < inc <= 360.0):
        raise ValueError(f"scan.increment_deg must be in (0, 360], got {inc}")
    if not math.isfinite(offset):
        raise ValueError(f"scan.angle_offset_deg must be finite, got {offset}")
    if not (math.isfinite(max_cm) and 0.0 < max_cm < UINT16_UNKNOWN):
        raise ValueError(f"scan.max_distance_cm must be in (0, 65535), got {max_cm}")
    return d.astype(np.int64), inc, offset, max_cm


# ------------------------------------------------------------------------------ points


def used_elements(num_elements: int, increment_deg: float) -> tuple[int, bool]:
    """(number of elements in use, whether they close the full circle).

    Elements past 360 deg would repeat bearings (OBSTACLE_DISTANCE carries 72 elements; a
    36-sector scan leaves 36..71 unknown): only the first ``360 / increment`` are used. The
    last used element is adjacent to element 0 when they cover 360 deg."""
    per_circle = 360.0 / increment_deg
    full = int(round(per_circle))
    if abs(per_circle - full) < 1e-6 and num_elements >= full:
        return full, True
    return min(num_elements, int(math.floor(per_circle + 1e-9))), False


def element_ranges(scan: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    """(ranges_m (U,), body bearings_rad (U,), wraps) of the U used elements of a scan
    (:func:`used_elements`; element ``i`` here is scan element ``i``).

    ranges_m: a return's range (m, + half a cm of truncation), ``inf`` for free (no return
    within range), ``nan`` for unknown. bearings_rad: element centres, clockwise from the
    nose. wraps: the used elements close the circle (element U - 1 is next to element 0)."""
    d, inc, offset, max_cm = check_scan(scan)
    n_used, wraps = used_elements(d.size, inc)
    d = d[:n_used]
    ranges = np.where(d <= max_cm, d / 100.0 + _TRUNCATION_M, np.inf)
    ranges[d == UINT16_UNKNOWN] = np.nan
    bearings = np.radians(offset + inc * np.arange(n_used))
    return ranges, bearings, wraps


def _world_points(ranges_m: np.ndarray, bearings_rad: np.ndarray, pos: np.ndarray,
                  yaw: float) -> np.ndarray:
    """(S, 2) world points of every element (nan / inf where there is no return)."""
    theta = yaw + bearings_rad
    with np.errstate(invalid="ignore"):
        return pos + ranges_m[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)


def scan_points(scan: Any, pos_ne_m: Any, yaw_rad: Any) -> tuple[np.ndarray, np.ndarray]:
    """World points of the elements with a return.

    Returns ``(points_ne_m (M, 2), element_index (M,))``: [north, east] m in the local frame,
    seen from ``pos_ne_m`` (2,) with yaw ``yaw_rad`` (clockwise from north), and which scan
    element each came from (ascending)."""
    pos, yaw = check_pose(pos_ne_m, yaw_rad)
    ranges, bearings, _ = element_ranges(scan)
    index = np.flatnonzero(np.isfinite(ranges))
    return _world_points(ranges[index], bearings[index], pos, yaw), index


# ------------------------------------------------------------------------------ segments


def _links(ranges_m: np.ndarray, wraps: bool, jump_min_m: float, jump_per_m: float
           ) -> np.ndarray:
    """link[i]: element i and the next one (i + 1, mod S when wrapping) are one surface."""
    nxt = np.roll(ranges_m, -1)
    with np.errstate(invalid="ignore"):
        link = (np.isfinite(ranges_m) & np.isfinite(nxt)
                & (np.abs(ranges_m - nxt) <= jump_min_m + jump_per_m * np.minimum(ranges_m, nxt)))
    if not wraps:
        link[-1] = False
    return link


def _runs(hit: np.ndarray, link: np.ndarray) -> list[np.ndarray]:
    """Element indices of each run of linked returns, clockwise, a run crossing the wrap
    kept whole."""
    size = hit.size
    if not hit.any():
        return []
    if link.all():
        return [np.arange(size)]
    shift = (int(np.flatnonzero(~link)[0]) + 1) % size  # first element after a break
    order = np.roll(np.arange(size), -shift)
    h, lk = hit[order], link[order]
    start = h & ~np.concatenate(([False], lk[:-1]))
    label = (np.cumsum(start) - 1)[h]
    return np.split(order[h], np.flatnonzero(np.diff(label)) + 1)


@dataclass(frozen=True, eq=False)
class _ScanView:
    """One scan seen from one pose: every element's range and world point, and the limits
    the end tests use."""

    ranges_m: np.ndarray  # (S,) finite = return, inf = free, nan = unknown / unused
    points_ne_m: np.ndarray  # (S, 2), nan / inf without a return
    wraps: bool
    free_beyond_m: float  # a free neighbour may hide an end beyond this range
    surface_tol_m: float
    surface_tol_per_m: float

    def neighbour(self, element: int, step: int) -> int | None:
        """The element ``step`` (+1 clockwise, -1 anticlockwise) from ``element``; None
        beyond the scanned arc."""
        k = element + step
        size = self.ranges_m.size
        if self.wraps:
            return k % size
        return k if 0 <= k < size else None


def _end_occluded(view: _ScanView, end: int, step: int) -> bool:
    """Whether the element beyond a segment's end element ``end`` (going ``step``) may hide
    more of it; a free neighbour does when the end lies beyond ``view.free_beyond_m``."""
    nb = view.neighbour(end, step)
    if nb is None:
        return True  # beyond the scanned arc: unknown
    r, end_r = view.ranges_m[nb], view.ranges_m[end]
    if math.isnan(r):
        return True  # unknown
    if math.isinf(r):
        return bool(end_r > view.free_beyond_m)
    return bool(r < end_r)


def _continues_surface(view: _ScanView, pts: np.ndarray, ranges_m: np.ndarray, end: int,
                       step: int) -> bool:
    """Whether the points ``pts`` (k, 2) lie on the straight line through the next two
    returns beyond the end element ``end`` (going ``step``), within ``surface_tol_m +
    surface_tol_per_m x range``."""
    k1 = view.neighbour(end, step)
    k2 = None if k1 is None else view.neighbour(k1, step)
    if k2 is None or not (np.isfinite(view.ranges_m[k1]) and np.isfinite(view.ranges_m[k2])):
        return False
    p1, p2 = view.points_ne_m[k1], view.points_ne_m[k2]
    d = p2 - p1
    length = math.hypot(d[0], d[1])
    if length < 1e-6:
        return False
    off = np.abs(d[0] * (pts[:, 1] - p1[1]) - d[1] * (pts[:, 0] - p1[0])) / length
    return bool(np.all(off <= view.surface_tol_m + view.surface_tol_per_m * ranges_m))


def _width(points: np.ndarray) -> float:
    if points.shape[0] < 2:
        return 0.0
    diff = points[:, None, :] - points[None, :, :]
    return float(np.sqrt(np.max(np.einsum("ijk,ijk->ij", diff, diff))))


def _make_segment(view: _ScanView, idx: np.ndarray) -> Segment:
    pts = view.points_ne_m[idx]
    seg_r = view.ranges_m[idx]
    if idx.size == view.ranges_m.size:  # the whole ring is one surface: nothing beyond
        before = after = on_surface = False
    else:
        first, last = int(idx[0]), int(idx[-1])
        before = _end_occluded(view, first, -1)
        after = _end_occluded(view, last, +1)
        on_surface = (_continues_surface(view, pts, seg_r, first, -1)
                      or _continues_surface(view, pts, seg_r, last, +1))
    for a in (idx, pts, seg_r):
        a.flags.writeable = False
    centroid = pts.mean(axis=0)
    centroid.flags.writeable = False
    return Segment(idx, pts, seg_r, centroid, _width(pts), float(seg_r.min()), before, after,
                   on_surface)


def segment_scan(scan: Any, pos_ne_m: Any, yaw_rad: Any, *, jump_min_m: float = JUMP_MIN_M,
                 jump_per_m: float = JUMP_PER_M, surface_tol_m: float = SURFACE_TOL_M,
                 surface_tol_per_m: float = SURFACE_TOL_PER_M) -> list[Segment]:
    """Split one scan into segments (see the module docstring for the rule, the occlusion
    flags and the surface test), in clockwise element order, seen from ``pos_ne_m`` (2,)
    [north, east] m with yaw ``yaw_rad`` clockwise from north."""
    pos, yaw = check_pose(pos_ne_m, yaw_rad)
    for name, v in (("jump_min_m", jump_min_m), ("jump_per_m", jump_per_m),
                    ("surface_tol_m", surface_tol_m), ("surface_tol_per_m", surface_tol_per_m)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    ranges, bearings, wraps = element_ranges(scan)
    # an end at r is linkable to a neighbour beyond the range when r + threshold(r) > max
    free_beyond_m = (float(scan.max_distance_cm) / 100.0 - jump_min_m) / (1.0 + jump_per_m)
    view = _ScanView(ranges, _world_points(ranges, bearings, pos, yaw), wraps, free_beyond_m,
                     float(surface_tol_m), float(surface_tol_per_m))
    link = _links(ranges, wraps, jump_min_m, jump_per_m)
    return [_make_segment(view, idx) for idx in _runs(np.isfinite(ranges), link)]


# ------------------------------------------------------------------------------ candidates


def person_centre(segment: Segment, pos_ne_m: np.ndarray, radius_m: float
                  ) -> tuple[np.ndarray, float, float]:
    """(centre_ne_m (2,), range_m, bearing_rad) of a cylinder of radius ``radius_m`` whose
    near side is ``segment``: on the line of sight through the centroid, at the segment's
    nearest range plus the radius. ``pos_ne_m``: the vehicle, [north, east] m."""
    los = segment.centroid_ne_m - pos_ne_m
    if math.hypot(los[0], los[1]) < 1e-9:  # points around the vehicle: the first one's way
        los = segment.points_ne_m[0] - pos_ne_m
    bearing = math.atan2(los[1], los[0])
    rng = segment.nearest_range_m + radius_m
    centre = pos_ne_m + rng * np.array([math.cos(bearing), math.sin(bearing)])
    return centre, rng, bearing


def person_candidates(segments: list[Segment], pos_ne_m: Any, *,
                      max_width_m: float = MAX_WIDTH_M,
                      radius_m: float = PERSON_RADIUS_M) -> list[PersonCandidate]:
    """The segments no wider than ``max_width_m`` (m) and not on a surface
    (:attr:`Segment.on_surface`) as person candidates, with their estimated centres
    (:func:`person_centre`, radius ``radius_m``), seen from ``pos_ne_m`` (2,) [north, east]
    m. A candidate with an occluded end is ``partial``."""
    pos, _ = check_pose(pos_ne_m, 0.0)
    out = []
    for seg in segments:
        if seg.width_m > max_width_m or seg.on_surface:
            continue
        centre, rng, bearing = person_centre(seg, pos, radius_m)
        out.append(PersonCandidate(seg, centre, rng, bearing, seg.occluded))
    return out
