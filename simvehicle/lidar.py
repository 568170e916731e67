"""Batched planar lidar: exact ray casting and the MAVLink-shaped views of a scan.

Frames and signs (see the design brief): positions are local NED horizontal ``[n, e]`` in
metres, yaw is clockwise from north in radians. Beam angles are body-frame angles from the
vehicle's nose, positive clockwise seen from above (body FRD: towards the right), so beam
``j`` of ``B`` points at ``360 * j / B`` deg: beam 0 straight ahead, beam ``B/4`` to the
right. A beam at world angle ``theta = yaw + beam_angle`` travels along
``(cos theta, sin theta)`` in ``[n, e]``.

Three things live here:

* :func:`cast` -- exact ranges (m) against the room walls, oriented boxes and cylinders of a
  :class:`~simvehicle.world.geometry.Geometry`, vectorised over vehicles x beams x obstacles.
* :func:`to_obstacle_distance` -- the MAVLink ``OBSTACLE_DISTANCE`` view (72 elements, cm).
* :func:`to_distance_sensors` -- ``DISTANCE_SENSOR`` readings for the eight horizontal
  ``MAV_SENSOR_ROTATION_*`` orientations.

Range markers used by :func:`cast`: a finite value is a return in ``[0, max_range_m]``;
``np.inf`` means no surface within the maximum range; ``np.nan`` means the beam dropped out
(no information). A lidar that starts inside solid (outside the room, inside an obstacle)
reads 0 on the beams that start in it.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from simvehicle.world.geometry import Geometry

UINT16_UNKNOWN = 65535
"""UINT16_MAX: the MAVLink marker for "unknown / not used" in OBSTACLE_DISTANCE."""

OBSTACLE_DISTANCE_LEN = 72
"""Number of elements of OBSTACLE_DISTANCE.distances."""

MAV_FRAME_BODY_FRD = 12
"""MAV_FRAME value for a body-mounted sensor aligned with the vehicle's nose."""

MAV_DISTANCE_SENSOR_LASER = 0
"""MAV_DISTANCE_SENSOR value for a laser rangefinder (sensor_type / type fields)."""

SIGNAL_QUALITY_INVALID = 1
"""DISTANCE_SENSOR.signal_quality: 1 = invalid signal (0 = unknown, 100 = perfect)."""

SIGNAL_QUALITY_GOOD = 100

_CM_PER_M = 100.0
# Tolerance (cm) added before truncating to whole cm, so that decimal ranges such as 2.3 m
# (2.2999999999999998 in binary) quantise to 230 cm and not 229 cm.
_CM_EPS = 1e-6
# Range that marks "this obstacle is not hit" inside the casting arithmetic.
_MISS = 1e300


@dataclass(frozen=True)
class LidarConfig:
    """A 360 deg planar lidar with evenly spaced beams.

    num_beams: beams over 360 deg; beam 0 straight ahead, then clockwise (to the right).
    max_range_m: returns beyond this are reported as "no obstacle" (``np.inf``).
    min_range_m: the closest distance the sensor reports; closer returns are clipped to it
      in the MAVLink views (``cast`` itself returns the exact geometric distance).
    noise_std_m: standard deviation of additive gaussian range noise (0 = exact).
    dropout_prob: probability that a beam returns nothing usable (``np.nan``).
    rays_per_beam: rays cast evenly across each beam's sector (360 / num_beams wide); the
      beam reports the nearest of them, as a dense 2-D lidar binned into sectors does (the
      OBSTACLE_DISTANCE convention: the nearest obstacle in each sector). 1 = one ray at
      the sector's centre: thin obstacles between rays stay unseen (a 0.3 m pillar beyond
      1.7 m with 36 beams); 3 with 36 beams = a ray every 3.3 deg (that pillar seen from
      5.2 m, far enough to brake from 2 m/s; `uavnav sim`'s default).
    """

    num_beams: int = 36
    max_range_m: float = 10.0
    min_range_m: float = 0.1
    noise_std_m: float = 0.0
    dropout_prob: float = 0.0
    rays_per_beam: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.rays_per_beam, bool) or not isinstance(
                self.rays_per_beam, int | np.integer) or not 1 <= self.rays_per_beam <= 64:
            raise ValueError(f"LidarConfig.rays_per_beam must be an int in [1, 64], got "
                             f"{self.rays_per_beam!r}")
        if isinstance(self.num_beams, bool) or not isinstance(self.num_beams, int | np.integer):
            raise TypeError(
                f"LidarConfig.num_beams must be an int, got {type(self.num_beams).__name__}"
            )
        if self.num_beams < 1:
            raise ValueError(f"LidarConfig.num_beams must be >= 1, got {self.num_beams}")
        if not (np.isfinite(self.min_range_m) and self.min_range_m >= 0.0):
            raise ValueError(
                f"LidarConfig.min_range_m must be finite and >= 0 m, got {self.min_range_m}"
            )
        if not (np.isfinite(self.max_range_m) and self.max_range_m > self.min_range_m):
            raise ValueError(
                f"LidarConfig.max_range_m must be finite and > min_range_m "
                f"({self.min_range_m} m), got {self.max_range_m}"
            )
        if _quantise_cm(self.max_range_m) + 1 >= UINT16_UNKNOWN:
            raise ValueError(
                f"LidarConfig.max_range_m={self.max_range_m} m does not fit MAVLink's uint16 "
                f"centimetres (max_distance + 1 must stay below {UINT16_UNKNOWN}); "
                f"use at most 655.33 m"
            )
        if not (np.isfinite(self.noise_std_m) and self.noise_std_m >= 0.0):
            raise ValueError(
                f"LidarConfig.noise_std_m must be finite and >= 0 m, got {self.noise_std_m}"
            )
        if not (0.0 <= self.dropout_prob <= 1.0):
            raise ValueError(
                f"LidarConfig.dropout_prob must be in [0, 1], got {self.dropout_prob}"
            )

    @property
    def min_distance_cm(self) -> int:
        """MAVLink min_distance (cm), ``min_range_m`` truncated to whole cm."""
        return _quantise_cm(self.min_range_m)

    @property
    def max_distance_cm(self) -> int:
        """MAVLink max_distance (cm), ``max_range_m`` truncated to whole cm."""
        return _quantise_cm(self.max_range_m)

    @property
    def is_random(self) -> bool:
        """True when casts with this config need an ``rng`` (noise or dropouts enabled)."""
        return self.noise_std_m > 0.0 or self.dropout_prob > 0.0


def _quantise_cm(range_m: float) -> int:
    return int(np.floor(range_m * _CM_PER_M + _CM_EPS))


@functools.lru_cache(maxsize=32)
def _beam_trig(num_beams: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    angles = 2.0 * np.pi * np.arange(num_beams, dtype=np.float64) / num_beams
    cos_a, sin_a = np.cos(angles), np.sin(angles)
    for a in (angles, cos_a, sin_a):
        a.flags.writeable = False
    return angles, cos_a, sin_a


@functools.lru_cache(maxsize=32)
def _ray_trig(num_beams: int, rays_per_beam: int) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) of every ray, beam-major: beam j's rays spread evenly over its sector
    ``[2 pi (j - 1/2) / B, 2 pi (j + 1/2) / B)``, each at the centre of an equal part."""
    if rays_per_beam == 1:
        _, c, s = _beam_trig(num_beams)
        return c, s
    width = 2.0 * np.pi / num_beams
    offsets = ((np.arange(rays_per_beam) + 0.5) / rays_per_beam - 0.5) * width
    angles = (2.0 * np.pi * np.arange(num_beams) / num_beams)[:, None] + offsets[None, :]
    c, s = np.cos(angles.reshape(-1)), np.sin(angles.reshape(-1))
    c.flags.writeable = False
    s.flags.writeable = False
    return c, s


def beam_angles_rad(num_beams: int) -> np.ndarray:
    """Body-frame beam angles (rad), shape (num_beams,): ``2 pi j / num_beams``.

    0 = forward (the vehicle's nose), positive clockwise seen from above (to the right).
    Values lie in ``[0, 2 pi)``. Returns a fresh writable array.
    """
    if isinstance(num_beams, bool) or not isinstance(num_beams, int | np.integer):
        raise TypeError(f"num_beams must be an int, got {type(num_beams).__name__}")
    if num_beams < 1:
        raise ValueError(f"num_beams must be >= 1, got {num_beams}")
    return _beam_trig(int(num_beams))[0].copy()


# ----------------------------------------------------------------------------------------
# Ray casting
# ----------------------------------------------------------------------------------------


def _check_pose(pos_ne_m: np.ndarray, yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pos = np.asarray(pos_ne_m, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(
            f"pos_ne_m must have shape (N, 2) as [north, east] in metres, got {pos.shape}; "
            f"for NED positions pass pos_ned_m[:, :2]"
        )
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    if yaw.shape != (pos.shape[0],):
        if yaw.ndim == 0:
            yaw = np.full(pos.shape[0], float(yaw))
        else:
            raise ValueError(
                f"yaw_rad must have shape ({pos.shape[0]},) to match pos_ne_m, got {yaw.shape}"
            )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(yaw))):
        raise ValueError("pos_ne_m and yaw_rad must be finite (got nan or inf)")
    return pos, yaw


class _Workspace:
    """Scratch arrays for one (beams, vehicles) shape, reused between casts.

    Arrays of tens of KiB and more are otherwise freshly mapped (and page-faulted) by the
    allocator on every call, which costs more than the arithmetic on them. Obstacles are
    cast one at a time on (beams, vehicles) arrays, so the working set stays in cache.
    """

    def __init__(self, shape: tuple[int, int]) -> None:
        self.dn = np.empty(shape)
        self.de = np.empty(shape)
        self.ranges = np.empty(shape)
        self.f = [np.empty(shape) for _ in range(6)]
        self.inv = {}  # box (cos, sin) -> [inv_a, inv_c] buffers
        self.mask = np.empty(shape, dtype=bool)

    def inverse_buffers(self, key: tuple[float, float]) -> list[np.ndarray]:
        bufs = self.inv.get(key)
        if bufs is None:
            bufs = self.inv[key] = [np.empty(self.dn.shape), np.empty(self.dn.shape)]
        return bufs


_local = threading.local()
_MAX_WORKSPACES = 8


def _workspace(shape: tuple[int, int]) -> _Workspace:
    cache = getattr(_local, "workspaces", None)
    if cache is None:
        cache = _local.workspaces = {}
    ws = cache.get(shape)
    if ws is None:
        if len(cache) >= _MAX_WORKSPACES:
            cache.clear()
        ws = cache[shape] = _Workspace(shape)
    return ws


# The ray-obstacle routines below work in a (beam, vehicle) layout so that the innermost
# axis is the vehicle batch and the inner loops stay contiguous. Directions dn, de are
# (B, N); positions pn, pe are (1, N). Each routine folds its obstacles into ``out``
# (B, N) with fmin. A miss is marked with a huge finite value (> any max range), not inf,
# so that no inf - inf or 0 * inf can appear; nan (from measure-zero grazing cases) is
# ignored by fmin.


def _wall_ranges(geometry: Geometry, pn, pe, dn, de, ws: _Workspace) -> np.ndarray:
    """Distance along each ray to the room boundary, for lidars inside the room. (B, N)."""
    # Inside the room exactly one of the two candidate walls per axis lies ahead (t >= 0)
    # and the other behind (t <= 0): the max picks the one ahead. A zero direction
    # component gives +-inf (or nan on the wall itself), which fmax handles.
    tn, te, tmp = ws.ranges, ws.f[0], ws.f[1]
    np.divide(geometry.size_n_m - pn, dn, out=tn)
    np.divide(-pn, dn, out=tmp)
    np.fmax(tn, tmp, out=tn)
    np.divide(geometry.size_e_m - pe, de, out=te)
    np.divide(-pe, de, out=tmp)
    np.fmax(te, tmp, out=te)
    t = np.minimum(tn, te, out=tn)
    return np.maximum(t, 0.0, out=t)  # -0.0 and rounding on the wall itself


def _box_ranges(geometry: Geometry, pn, pe, dn, de, ws: _Workspace, out: np.ndarray) -> None:
    """Fold the nearest entry distance into each oriented box into ``out`` (B, N).

    Slab method in the box frame. Boxes with the same orientation share the inverse
    direction components (most rooms are mostly axis-aligned).
    """
    t1, t2, t_enter, t_exit, tmp = ws.f[0], ws.f[1], ws.f[2], ws.f[3], ws.f[4]
    mask = ws.mask
    inverses: dict[tuple[float, float], list[np.ndarray]] = {}
    for k in range(geometry.num_boxes):
        bc = geometry.box_cos[k]
        bs = geometry.box_sin[k]
        key = (float(bc), float(bs))
        inv = inverses.get(key)
        if inv is None:
            # World -> box frame is a rotation by -box_yaw: direction (u_a, u_c).
            inv = inverses[key] = ws.inverse_buffers(key)
            np.multiply(dn, bc, out=inv[0])
            np.multiply(de, bs, out=tmp)
            np.add(inv[0], tmp, out=inv[0])
            np.divide(1.0, inv[0], out=inv[0])
            np.multiply(de, bc, out=inv[1])
            np.multiply(dn, bs, out=tmp)
            np.subtract(inv[1], tmp, out=inv[1])
            np.divide(1.0, inv[1], out=inv[1])
        rn = pn - geometry.box_center[k, 0]  # (1, N)
        re = pe - geometry.box_center[k, 1]
        o_a = rn * bc + re * bs  # origin in the box frame
        o_c = re * bc - rn * bs
        h_a = geometry.box_half[k, 0]
        h_c = geometry.box_half[k, 1]
        # Along each box axis the ray is inside the slab |o + t u| <= h between t1 and t2.
        np.multiply(-h_a - o_a, inv[0], out=t1)
        np.multiply(h_a - o_a, inv[0], out=t2)
        np.minimum(t1, t2, out=t_enter)
        np.maximum(t1, t2, out=t_exit)
        np.multiply(-h_c - o_c, inv[1], out=t1)
        np.multiply(h_c - o_c, inv[1], out=t2)
        np.maximum(t_enter, np.minimum(t1, t2, out=tmp), out=t_enter)
        np.minimum(t_exit, np.maximum(t1, t2, out=t1), out=t_exit)
        # Entry behind the lidar but exit ahead: the lidar is inside the box -> 0.
        np.maximum(t_enter, 0.0, out=t_enter)
        np.less(t_exit, t_enter, out=mask)
        np.multiply(mask, _MISS, out=t1)
        np.maximum(t_enter, t1, out=t_enter)
        np.fmin(out, t_enter, out=out)


# Below this many (obstacle, beam, vehicle) elements the boxes (and the cylinders) are cast
# all at once: a few vectorised operations on (K, B, N) arrays instead of ~20 small ones
# per obstacle, which for a building of tens of obstacles seen by one or a few vehicles
# (the evaluation flies one vehicle per building) is the whole cost: 2.5 -> 0.5 ms a scan.
# Above it, obstacle by obstacle in cache-sized (B, N) arrays (faster for large batches).
# 32,768 elements (256 KB per (K, B, N) temporary): at 65,536 the paper-room's 4 boxes at
# N = 256 and 36 beams (36,864) were stacked and their cast took 2.4 ms instead of 0.85 ms
# (bench/sim.py, side by side); a pillar forest's 36 cylinders at N = 16 (20,736) stay
# stacked (0.42 ms, 0.98 ms one by one). Both paths give the same ranges bit for bit.
_STACK_MAX_ELEMENTS = 32_768


def _box_ranges_stacked(geometry: Geometry, pn, pe, dn, de, out: np.ndarray) -> None:
    """``_box_ranges`` for every box at once (the same operations element by element, so
    the same ranges bit for bit)."""
    bc = geometry.box_cos[:, None, None]
    bs = geometry.box_sin[:, None, None]
    inv_a = 1.0 / (dn[None] * bc + de[None] * bs)  # (K, B, N)
    inv_c = 1.0 / (de[None] * bc - dn[None] * bs)
    rn = pn[None] - geometry.box_center[:, 0, None, None]  # (K, 1, N)
    re = pe[None] - geometry.box_center[:, 1, None, None]
    o_a = rn * bc + re * bs
    o_c = re * bc - rn * bs
    h_a = geometry.box_half[:, 0, None, None]
    h_c = geometry.box_half[:, 1, None, None]
    t1 = (-h_a - o_a) * inv_a
    t2 = (h_a - o_a) * inv_a
    t_enter = np.minimum(t1, t2)
    t_exit = np.maximum(t1, t2)
    t1 = (-h_c - o_c) * inv_c
    t2 = (h_c - o_c) * inv_c
    np.maximum(t_enter, np.minimum(t1, t2), out=t_enter)
    np.minimum(t_exit, np.maximum(t1, t2), out=t_exit)
    np.maximum(t_enter, 0.0, out=t_enter)
    np.maximum(t_enter, (t_exit < t_enter) * _MISS, out=t_enter)
    np.fmin(out, np.fmin.reduce(t_enter, axis=0), out=out)


def _circle_entries(rn, re, r2, dn, de) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance along each ray into circles: ``rn, re`` (K, 1, N) lidar minus
    centre, ``r2`` the squared radii (broadcast to them), rays ``dn, de`` (B, N). Returns
    ``(c (K, 1, N), ranges (K, B, N))`` with ``c < 0`` where the lidar is inside (see
    ``_cylinder_ranges`` for the formula); a miss is ``_MISS``."""
    c = rn * rn + re * re - r2
    b = dn[None] * rn + de[None] * re  # (K, B, N)
    q = b * b
    np.subtract(q, c, out=q)
    np.sqrt(q, out=q)
    np.subtract(q, b, out=q)
    np.multiply(q, 1.0 / c, out=q)
    np.fmax(q, 1.0 / _MISS, out=q)
    np.divide(1.0, q, out=q)
    return c, q


def _cylinder_ranges_stacked(geometry: Geometry, pn, pe, dn, de, out: np.ndarray) -> None:
    """``_cylinder_ranges`` for every cylinder at once (the same operations element by
    element, so the same ranges bit for bit)."""
    rn = pn[None] - geometry.cyl_center[:, 0, None, None]  # (K, 1, N)
    re = pe[None] - geometry.cyl_center[:, 1, None, None]
    c, q = _circle_entries(rn, re, (geometry.cyl_radius ** 2)[:, None, None], dn, de)
    inside = c[:, 0, :] < 0.0  # (K, N)
    if inside.any():  # the lidar is inside a cylinder: every beam reads 0
        k, i = np.nonzero(inside)
        q[k, :, i] = 0.0
    np.fmin(out, np.fmin.reduce(q, axis=0), out=out)


def _mover_ranges(centre_ne_m: np.ndarray, radius_m: np.ndarray, pn, pe, dn, de,
                  out: np.ndarray) -> None:
    """Fold moving cylinders (people) into ``out`` (B, N): each vehicle's own, centres
    (N, P, 2) and radii (N, P); the cylinder formula of ``_cylinder_ranges_stacked`` with
    the centre varying along the vehicle axis. A walker whose radius is 0 is skipped."""
    cn = centre_ne_m[:, :, 0].T[:, None, :]  # (P, 1, N)
    ce = centre_ne_m[:, :, 1].T[:, None, :]
    r2 = (radius_m * radius_m).T[:, None, :]
    c, q = _circle_entries(pn[None] - cn, pe[None] - ce, r2, dn, de)  # (P, B, N)
    q[np.broadcast_to(r2 <= 0.0, q.shape)] = _MISS
    inside = (c[:, 0, :] < 0.0) & (r2[:, 0, :] > 0.0)  # (P, N)
    if inside.any():  # the lidar is inside a person: every beam reads 0
        k, i = np.nonzero(inside)
        q[k, :, i] = 0.0
    np.fmin(out, np.fmin.reduce(q, axis=0), out=out)


def _cylinder_ranges(
    geometry: Geometry, pn, pe, dn, de, ws: _Workspace, out: np.ndarray
) -> None:
    """Fold the nearest entry distance into each cylinder into ``out`` (B, N)."""
    b, q = ws.f[0], ws.f[1]
    for k in range(geometry.num_cylinders):
        rn = pn - geometry.cyl_center[k, 0]  # (1, N)
        re = pe - geometry.cyl_center[k, 1]
        c = rn * rn + re * re - geometry.cyl_radius[k] ** 2  # > 0 outside
        # |rel + t d|^2 = r^2  <=>  t^2 + 2 b t + c = 0 with b = rel . d. The near root
        # -b - sqrt(b^2 - c) is computed as 1 / q with q = (sqrt(b^2 - c) - b) / c, which
        # has no cancellation near the surface and is > 0 exactly for a hit ahead (lidar
        # outside); a miss gives q <= 0 or nan, clamped to a tiny q, i.e. a huge range.
        np.multiply(dn, rn, out=b)
        np.multiply(de, re, out=q)
        np.add(b, q, out=b)
        np.multiply(b, b, out=q)
        np.subtract(q, c, out=q)
        np.sqrt(q, out=q)
        np.subtract(q, b, out=q)
        np.multiply(q, 1.0 / c, out=q)
        np.fmax(q, 1.0 / _MISS, out=q)
        np.divide(1.0, q, out=q)
        inside = c < 0.0
        if inside.any():  # the lidar is inside a cylinder: every beam reads 0
            q[:, inside[0]] = 0.0
        np.fmin(out, q, out=out)


def cast(
    geometry: Geometry,
    pos_ne_m: np.ndarray,
    yaw_rad: np.ndarray,
    config: LidarConfig,
    rng: np.random.Generator | None = None,
    movers: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Scan ranges (m) of N lidars, shape (N, config.num_beams), float64.

    pos_ne_m: (N, 2) lidar positions ``[n, e]`` in the local frame (m).
    yaw_rad: (N,) vehicle yaw, clockwise from north (a scalar is broadcast).
    rng: required when the config has noise or dropouts; the draws are noise first
      (one normal per beam), then dropouts (one uniform per beam), so one seed gives one
      scan.
    movers: ``(centre_ne_m (N, P, 2), radius_m (N, P))``, cylinders that differ per lidar
      (walking people, :class:`simvehicle.world.people.Crowd`); radius 0 = none.

    Each element is the exact distance to the first surface hit (room wall, box, cylinder;
    with ``rays_per_beam`` > 1 the nearest over the beam's rays) when it is ``<= max_range_m``, ``np.inf`` when nothing lies within the maximum range,
    and ``np.nan`` for a dropout. With noise, a noisy return is clipped at 0 and becomes
    ``np.inf`` when it lands beyond ``max_range_m``: finite values always lie in
    ``[0, max_range_m]``.
    """
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry must be a Geometry, got {type(geometry).__name__}")
    if not isinstance(config, LidarConfig):
        raise TypeError(f"config must be a LidarConfig, got {type(config).__name__}")
    if config.is_random and rng is None:
        raise ValueError(
            "this LidarConfig has noise_std_m or dropout_prob > 0: pass "
            "rng=np.random.default_rng(seed) so scans are reproducible"
        )
    pos, yaw = _check_pose(pos_ne_m, yaw_rad)
    cos_a, sin_a = _ray_trig(int(config.num_beams), int(config.rays_per_beam))
    cy, sy = np.cos(yaw), np.sin(yaw)
    ws = _workspace((cos_a.shape[0], pos.shape[0]))
    # Direction of beam j of vehicle i: world angle yaw_i + a_j. Layout (beam, vehicle).
    dn, de, tmp = ws.dn, ws.de, ws.f[0]
    np.multiply(cos_a[:, None], cy, out=dn)
    np.multiply(sin_a[:, None], sy, out=tmp)
    np.subtract(dn, tmp, out=dn)
    np.multiply(sin_a[:, None], cy, out=de)
    np.multiply(cos_a[:, None], sy, out=tmp)
    np.add(de, tmp, out=de)
    pn, pe = pos[None, :, 0], pos[None, :, 1]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ranges_bn = _wall_ranges(geometry, pn, pe, dn, de, ws)
        if geometry.num_boxes:
            if geometry.num_boxes * dn.size <= _STACK_MAX_ELEMENTS:
                _box_ranges_stacked(geometry, pn, pe, dn, de, ranges_bn)
            else:
                _box_ranges(geometry, pn, pe, dn, de, ws, ranges_bn)
        if geometry.num_cylinders:
            if geometry.num_cylinders * dn.size <= _STACK_MAX_ELEMENTS:
                _cylinder_ranges_stacked(geometry, pn, pe, dn, de, ranges_bn)
            else:
                _cylinder_ranges(geometry, pn, pe, dn, de, ws, ranges_bn)
        if movers is not None:
            centre, radius = (np.asarray(a, dtype=np.float64) for a in movers)
            if centre.ndim != 3 or centre.shape[::2] != (pos.shape[0], 2) or \
                    radius.shape != centre.shape[:2]:
                raise ValueError(f"movers must be (centre (N, P, 2), radius (N, P)) for "
                                 f"N = {pos.shape[0]}, got {centre.shape} and {radius.shape}")
            if centre.shape[1] and (radius > 0.0).any():
                _mover_ranges(centre, radius, pn, pe, dn, de, ranges_bn)
        ranges = ranges_bn.T.copy()  # (N, B * rays), never a view of the scratch arrays
        if config.rays_per_beam > 1:  # each beam: the nearest of its rays
            ranges = ranges.reshape(pos.shape[0], config.num_beams, config.rays_per_beam
                                    ).min(axis=2)
        # Beyond max range -> inf: r / 1 = r, r / 0 = inf (r > max > 0).
        np.divide(ranges, ranges <= config.max_range_m, out=ranges)
    outside = geometry.wall_distance(pos) < 0.0
    if outside.any():
        ranges[outside] = 0.0

    if config.noise_std_m > 0.0:
        noisy = ranges + rng.normal(0.0, config.noise_std_m, size=ranges.shape)
        np.maximum(noisy, 0.0, out=noisy)
        noisy[noisy > config.max_range_m] = np.inf
        ranges = noisy
    if config.dropout_prob > 0.0:
        ranges[rng.random(ranges.shape) < config.dropout_prob] = np.nan
    return ranges


# ----------------------------------------------------------------------------------------
# MAVLink views
# ----------------------------------------------------------------------------------------


class _CodeWorkspace:
    """Scratch arrays for converting (N, B) scans to cm codes (see ``_Workspace``)."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.cm = np.empty(shape)
        self.m1 = np.empty(shape, dtype=bool)
        self.m2 = np.empty(shape, dtype=bool)


def _code_workspace(shape: tuple[int, int]) -> _CodeWorkspace:
    cache = getattr(_local, "code_workspaces", None)
    if cache is None:
        cache = _local.code_workspaces = {}
    ws = cache.get(shape)
    if ws is None:
        if len(cache) >= _MAX_WORKSPACES:
            cache.clear()
        ws = cache[shape] = _CodeWorkspace(shape)
    return ws


def _check_ranges(ranges_m: np.ndarray, config: LidarConfig) -> np.ndarray:
    if not isinstance(config, LidarConfig):
        raise TypeError(f"config must be a LidarConfig, got {type(config).__name__}")
    r = np.asarray(ranges_m, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != config.num_beams:
        raise ValueError(
            f"ranges_m must have shape (N, {config.num_beams}) for this LidarConfig, "
            f"got {r.shape}; pass the output of cast() with the same config"
        )
    ws = _code_workspace(r.shape)
    negative = np.less(r, 0.0, out=ws.m1).any()
    with np.errstate(invalid="ignore"):
        too_far = np.greater(r, config.max_range_m, out=ws.m1)
        np.logical_and(too_far, np.less(r, np.inf, out=ws.m2), out=too_far)  # finite
    if negative or too_far.any():
        raise ValueError(
            f"ranges_m must hold values in [0, {config.max_range_m}] m, inf (no return) or "
            f"nan (dropout); was it cast with a different LidarConfig?"
        )
    return r


def _range_codes(
    r: np.ndarray, config: LidarConfig, dropout_code: int, out: np.ndarray | None = None
) -> np.ndarray:
    """Ranges -> uint16 cm codes: hits truncated to cm and clipped to [min, max];
    inf -> max_distance_cm + 1 (free); nan -> ``dropout_code``. Written into ``out``
    (uint16, r's shape) when given."""
    ws = _code_workspace(r.shape)
    cm, mask = ws.cm, ws.m1
    with np.errstate(invalid="ignore"):
        np.multiply(r, _CM_PER_M, out=cm)
        np.add(cm, _CM_EPS, out=cm)
        np.floor(cm, out=cm)
    np.clip(cm, config.min_distance_cm, config.max_distance_cm, out=cm)
    np.copyto(cm, config.max_distance_cm + 1, where=np.equal(r, np.inf, out=mask))
    np.copyto(cm, dropout_code, where=np.isnan(r, out=mask))
    if out is None:
        return cm.astype(np.uint16)
    np.copyto(out, cm, casting="unsafe")
    return out


@dataclass(frozen=True)
class ObstacleDistance:
    """The MAVLink OBSTACLE_DISTANCE view of N scans (frame MAV_FRAME_BODY_FRD).

    distances_cm: (N, 72) uint16. Per element: a distance in whole cm in
      ``[min_distance_cm, max_distance_cm]``; ``max_distance_cm + 1`` = no obstacle within
      range; ``UINT16_UNKNOWN`` (65535) = unknown (all beams of the element dropped out) or
      element not used.
    increment_deg: angular width of each used element (goes to ``increment_f``).
    angle_offset_deg: angle of element 0's centre; 0 = forward, positive to the right.
    min_distance_cm, max_distance_cm: the sensor's limits (message fields of the same name).
    """

    distances_cm: np.ndarray
    increment_deg: float
    angle_offset_deg: float
    min_distance_cm: int
    max_distance_cm: int

    @property
    def num_sectors(self) -> int:
        """Number of used elements S; elements S..71 are UINT16_UNKNOWN."""
        return int(round(360.0 / self.increment_deg))

    def message_fields(self, index: int = 0) -> dict[str, object]:
        """Keyword arguments for an OBSTACLE_DISTANCE message of vehicle ``index``.

        Everything except ``time_usec``. ``increment`` (uint8) carries the width rounded to
        whole degrees for receivers that only read it; ``increment_f`` carries the exact
        width and takes precedence where supported.
        """
        return {
            "sensor_type": MAV_DISTANCE_SENSOR_LASER,
            "distances": [int(v) for v in self.distances_cm[index]],
            "increment": min(255, max(1, int(round(self.increment_deg)))),
            "min_distance": int(self.min_distance_cm),
            "max_distance": int(self.max_distance_cm),
            "increment_f": float(self.increment_deg),
            "angle_offset": float(self.angle_offset_deg),
            "frame": MAV_FRAME_BODY_FRD,
        }


def obstacle_distance_sectors(num_beams: int) -> np.ndarray:
    """Element index (0..S-1) that each beam falls in, shape (num_beams,), int.

    With ``num_beams <= 72``: ``S = num_beams`` and beam j is element j (element centres
    coincide with beam angles). With more beams: ``S = 72`` elements of 5 deg; element i
    covers body angles ``[5 i - 2.5, 5 i + 2.5)`` deg (mod 360), so beam j at ``360 j / B``
    deg lies in element ``floor(72 j / B + 1/2) mod 72`` (computed in exact integers: a beam
    on a boundary goes to the element clockwise of it).
    """
    return _sector_table(int(num_beams))[0].copy()


@functools.lru_cache(maxsize=32)
def _sector_table(num_beams: int) -> tuple[np.ndarray, np.ndarray]:
    j = np.arange(num_beams)
    if num_beams <= OBSTACLE_DISTANCE_LEN:
        sector = j
        gather = j[:, None]
    else:
        sector = ((2 * OBSTACLE_DISTANCE_LEN * j + num_beams) // (2 * num_beams)) % (
            OBSTACLE_DISTANCE_LEN
        )
        counts = np.bincount(sector, minlength=OBSTACLE_DISTANCE_LEN)
        # (72, max_count) beam indices per element; padding points at a sentinel column
        # (index num_beams) that holds UINT16_UNKNOWN and never wins the min.
        gather = np.full((OBSTACLE_DISTANCE_LEN, counts.max()), num_beams)
        fill = np.zeros(OBSTACLE_DISTANCE_LEN, dtype=np.int64)
        for beam, s in enumerate(sector):  # once per lidar layout, cached
            gather[s, fill[s]] = beam
            fill[s] += 1
    sector.flags.writeable = False
    gather.flags.writeable = False
    return sector, gather


def to_obstacle_distance(ranges_m: np.ndarray, config: LidarConfig) -> ObstacleDistance:
    """Convert scans from :func:`cast` to the OBSTACLE_DISTANCE representation.

    Sectors ``S = min(num_beams, 72)``, ``increment = 360 / S`` deg, ``angle_offset = 0``:
    element i is centred on ``i * increment`` deg clockwise from the nose. Which beams fall
    in which element: see :func:`obstacle_distance_sectors`. Each element is the MIN of the
    codes of its beams, where a return is truncated to whole cm (as PX4 converts m to cm)
    and clipped to ``[min_distance_cm, max_distance_cm]``, no return is
    ``max_distance_cm + 1`` and a dropout is ``UINT16_UNKNOWN``. So an element is unknown
    only when all of its beams dropped out, and "free" when no beam saw anything but at
    least one beam returned. Elements ``>= S`` are ``UINT16_UNKNOWN``.
    """
    r = _check_ranges(ranges_m, config)
    n, num_beams = r.shape
    s = min(num_beams, OBSTACLE_DISTANCE_LEN)
    out = np.full((n, OBSTACLE_DISTANCE_LEN), UINT16_UNKNOWN, dtype=np.uint16)
    if num_beams <= OBSTACLE_DISTANCE_LEN:
        _range_codes(r, config, UINT16_UNKNOWN, out=out[:, :s])
    else:
        codes = _range_codes(r, config, UINT16_UNKNOWN)
        _, gather = _sector_table(num_beams)
        padded = np.concatenate(
            [codes, np.full((n, 1), UINT16_UNKNOWN, dtype=np.uint16)], axis=1
        )
        out[:, :] = padded[:, gather].min(axis=2)
    return ObstacleDistance(
        distances_cm=out,
        increment_deg=360.0 / s,
        angle_offset_deg=0.0,
        min_distance_cm=config.min_distance_cm,
        max_distance_cm=config.max_distance_cm,
    )


DISTANCE_SENSOR_FOV_DEG = 45.0
"""Default horizontal field of view of each DISTANCE_SENSOR: the eight 45 deg cones tile
the full circle, so the min over the eight readings equals the min over the scan."""


def distance_sensor_cones(
    num_beams: int,
    orientations: Iterable[int] = range(8),
    fov_deg: float = DISTANCE_SENSOR_FOV_DEG,
) -> np.ndarray:
    """Which beams each sensor sees: bool (len(orientations), num_beams).

    Orientation k (MAV_SENSOR_ROTATION_NONE = 0, YAW_45 = 1, ... YAW_315 = 7) looks at
    ``45 k`` deg clockwise from the nose (YAW_90 = right-facing, as in PX4). Beam j is in
    the cone when its angle is within ``fov_deg / 2`` (inclusive, 1e-9 deg tolerance) of
    the sensor axis, so a beam on a cone edge is seen by both neighbours.
    """
    orient = _check_orientations(orientations)
    if not (np.isfinite(fov_deg) and 0.0 < fov_deg <= 360.0):
        raise ValueError(f"fov_deg must be in (0, 360], got {fov_deg}")
    beam_deg = 360.0 * np.arange(num_beams) / num_beams
    axis_deg = 45.0 * orient.astype(np.float64)
    diff = (beam_deg[None, :] - axis_deg[:, None] + 180.0) % 360.0 - 180.0
    cones = np.abs(diff) <= fov_deg / 2.0 + 1e-9
    empty = ~cones.any(axis=1)
    if empty.any():
        raise ValueError(
            f"fov_deg={fov_deg} is too narrow for {num_beams} beams: the cone of "
            f"orientation {int(orient[empty][0])} holds no beam; use fov_deg >= "
            f"{360.0 / num_beams:g}"
        )
    return cones


def _check_orientations(orientations: Iterable[int]) -> np.ndarray:
    orient = np.array(list(orientations))
    if orient.ndim != 1 or orient.size == 0:
        raise ValueError("orientations must be a non-empty sequence of ints in 0..7")
    if not np.issubdtype(orient.dtype, np.integer) or np.any((orient < 0) | (orient > 7)):
        raise ValueError(
            f"orientations must be horizontal MAV_SENSOR_ROTATION values 0..7 (NONE, "
            f"YAW_45 ... YAW_315), got {orient.tolist()}"
        )
    return orient


def to_distance_sensors(
    ranges_m: np.ndarray,
    config: LidarConfig,
    orientations: Iterable[int] = range(8),
    fov_deg: float = DISTANCE_SENSOR_FOV_DEG,
) -> np.ndarray:
    """DISTANCE_SENSOR ``current_distance`` (cm) per vehicle and orientation.

    Returns uint16 (N, len(orientations)). Each reading is the min over the beams in the
    sensor's cone (see :func:`distance_sensor_cones`) of the returns truncated to whole cm
    and clipped to ``[min_distance_cm, max_distance_cm]``; ``max_distance_cm + 1`` when no
    beam of the cone saw anything within range. DISTANCE_SENSOR has no "unknown" distance,
    so ``UINT16_UNKNOWN`` is never used: dropped-out beams are ignored, and a cone whose
    beams all dropped out reads ``max_distance_cm + 1`` like a free one; tell the two apart
    with :func:`distance_sensor_signal_quality`.
    """
    r = _check_ranges(ranges_m, config)
    cones = distance_sensor_cones(config.num_beams, orientations, fov_deg)
    free = config.max_distance_cm + 1
    codes = _range_codes(r, config, free)
    masked = np.where(cones[None, :, :], codes[:, None, :], np.uint16(free))
    return masked.min(axis=2).astype(np.uint16)


def distance_sensor_signal_quality(
    ranges_m: np.ndarray,
    config: LidarConfig,
    orientations: Iterable[int] = range(8),
    fov_deg: float = DISTANCE_SENSOR_FOV_DEG,
) -> np.ndarray:
    """DISTANCE_SENSOR ``signal_quality`` (%) per vehicle and orientation, uint8 (N, K).

    ``SIGNAL_QUALITY_INVALID`` (1) when every beam of the cone dropped out, otherwise
    ``SIGNAL_QUALITY_GOOD`` (100).
    """
    r = _check_ranges(ranges_m, config)
    cones = distance_sensor_cones(config.num_beams, orientations, fov_deg)
    valid = ~np.isnan(r)
    any_valid = (valid[:, None, :] & cones[None, :, :]).any(axis=2)
    return np.where(any_valid, SIGNAL_QUALITY_GOOD, SIGNAL_QUALITY_INVALID).astype(np.uint8)
