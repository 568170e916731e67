"""Tracks of moving obstacles (people) from the planar range scan.

Frames and units: local NED horizontal plane, ``[north, east]`` metres, velocities m/s,
yaw clockwise from north (rad), vehicle time in seconds. Each track is a filterpy
``KalmanFilter`` over ``x = [n, e, v_n, v_e]`` with the constant-velocity model of
:mod:`autonomy.perception.motion`.

Per scan (:meth:`MovingObstacleTracker.update`):

1. the scan is segmented and the person-sized segments become candidates, each with an
   estimated centre (:mod:`autonomy.perception.segments`) and a measurement covariance
   ``R = sr^2 u u^T + st^2 p p^T`` along the line of sight ``u`` and across it ``p``:
   ``sr = range_sigma_m`` and ``st = hypot(bearing_floor_m, bearing_sigma_elements x range
   x element width in rad)``. The bearing is known to within an element, so the error across
   the line of sight grows with range times the element's angular width: with 5 or 10 deg
   sectors it is the dominant error (a uniform error over one element has a sigma of 0.29 of
   it). A candidate with an occluded end (only partly seen) gets ``person_radius_m`` more
   across the line of sight;
2. every track is predicted to the scan time;
3. global nearest neighbour: ``scipy.optimize.linear_sum_assignment`` over the cost
   ``d^2 + ln det S`` (``d^2`` the squared Mahalanobis distance of the innovation, ``S = H P
   H^T + R``) of the pairs inside the chi-square gate (``gate_probability``, 2 degrees of
   freedom) and within ``max_gate_distance_m``. A partly seen candidate updates only a
   track flagged moving (``partial_updates``), and only off the background: a person
   passing just behind the edge of something nearer is partly seen, but so are the pieces of
   wall beside a person or a pillar and a wall seen at a grazing angle, whose apparent
   centres slide as the vehicle moves and would drag a static track along;
4. associated tracks are updated; the candidates left over that are fully seen and lie in no
   track's gate give birth to tentative tracks (velocity 0, per-axis sigma
   ``birth_speed_sigma_m_s``);
5. a track is confirmed after ``confirm_hits`` updates; a tentative track unseen for
   ``tentative_timeout_s``, a confirmed one unseen for ``delete_after_s``, and any track with
   a position sigma above ``max_position_sigma_m`` are deleted;
6. the *moving test* of a confirmed track: its speed lies between ``max(moving_min_speed_m_s,
   moving_sigma_factor x sigma_speed)`` (sigma of the speed along the velocity) and
   ``max_speed_m_s`` (faster is no person); its filtered position has gone
   ``moving_min_travel_m`` from where it was born; it is older than ``background_settle_s``
   and was seen within ``moving_coast_s``; and fewer than half of its last
   ``background_window`` updates came from background (:mod:`autonomy.perception.background`:
   cells the scan has been hitting for a while). The *moving* flag comes on after
   ``moving_on_updates`` passes in a row and goes off after ``moving_off_updates`` fails in a
   row (so a track unseen for ``moving_coast_s`` plus that many scans is no longer moving,
   and is deleted ``delete_after_s`` after it was last seen);
7. the scan's returns go into the background memory, but for the segments that updated a
   moving track or one faster than ``moving_min_speed_m_s``.

Why static things do not become moving tracks: walls are wider than ``max_width_m`` and are
never candidates (a person merged into a wall segment is not updated by it: the track
coasts); a piece of wall cut off by the jump rule is partly seen or continues the line of the
wall's next returns (:attr:`Segment.on_surface`); a pillar, a box or a door jamb is a static
track whose apparent centre jitters and slides as the sectors sweep over it, within its own
size (``moving_min_travel_m``), on cells that soon are background. A person is none of these:
it moves into cells that were free or unseen.

Known limit (measured, see the tests): with one ray per 10 deg sector (``LidarConfig(
num_beams=36)``) and a vehicle that turns while it flies, the single ray that sees a thin wall
end-on slides along it at metres per second; such a track is moving for some scans (precision
of moving tracks 0.95-0.99 over a circling flight among 4 walkers, against 1.0 with 72 sectors
of 4 rays).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from autonomy.perception.background import BackgroundMemory
from autonomy.perception.motion import (
    cv_process_noise,
    cv_transition,
    predict_track,
    speed_sigma,
)
from autonomy.perception.segments import (
    JUMP_MIN_M,
    JUMP_PER_M,
    MAX_WIDTH_M,
    PERSON_RADIUS_M,
    SURFACE_TOL_M,
    SURFACE_TOL_PER_M,
    PersonCandidate,
    Segment,
    check_pose,
    check_scan,
    person_candidates,
    segment_scan,
)

_H = np.hstack([np.eye(2), np.zeros((2, 2))])
_NO_PAIR = 1e9  # cost of a pair outside the gate

_POSITIVE = ("max_gate_distance_m", "max_width_m", "accel_psd_m2_s3", "range_sigma_m",
             "bearing_sigma_elements", "birth_speed_sigma_m_s", "tentative_timeout_s",
             "delete_after_s", "max_position_sigma_m", "background_cell_m",
             "background_settle_s", "background_forget_s", "max_speed_m_s")
_NON_NEGATIVE = ("person_radius_m", "jump_min_m", "jump_per_m", "surface_tol_m",
                 "surface_tol_per_m", "bearing_floor_m", "moving_min_speed_m_s",
                 "moving_sigma_factor", "moving_min_travel_m", "moving_coast_s")
_COUNTS = ("confirm_hits", "moving_on_updates", "moving_off_updates", "background_window")


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`MovingObstacleTracker` (the module docstring gives the model).

    gate_probability: chi-square gate (2 dof) on the innovation's Mahalanobis distance;
      max_gate_distance_m: and at most this far (m) from the predicted position.
    max_width_m, person_radius_m: widest candidate, assumed radius of a person (m).
    jump_min_m, jump_per_m, surface_tol_m, surface_tol_per_m: segmentation
      (:func:`autonomy.perception.segments.segment_scan`).
    accel_psd_m2_s3: white-acceleration spectral density of the constant-velocity model
      ((m/s^2)^2 per Hz).
    range_sigma_m, bearing_sigma_elements (fraction of one element's width), bearing_floor_m:
      the measurement sigma model.
    birth_speed_sigma_m_s: velocity sigma of a new track (per axis).
    confirm_hits: updates that confirm a track. tentative_timeout_s / delete_after_s: unseen
      this long (s), a tentative / confirmed track is deleted. max_position_sigma_m: a track
      more uncertain than this (largest axis, m) is deleted.
    moving_min_speed_m_s, moving_sigma_factor, max_speed_m_s, moving_min_travel_m,
      moving_coast_s, moving_on_updates, moving_off_updates: the moving test and its
      hysteresis.
    partial_updates: which tracks a partly seen candidate may update: "moving" (tracks
      flagged moving), "confirmed" or "none"; never one that lies on background.
    background_cell_m, background_settle_s, background_forget_s, background_window: the
      background memory and how many recent updates the moving test looks back at.
    """

    gate_probability: float = 0.99
    max_gate_distance_m: float = 1.5
    max_width_m: float = MAX_WIDTH_M
    person_radius_m: float = PERSON_RADIUS_M
    jump_min_m: float = JUMP_MIN_M
    jump_per_m: float = JUMP_PER_M
    surface_tol_m: float = SURFACE_TOL_M
    surface_tol_per_m: float = SURFACE_TOL_PER_M
    accel_psd_m2_s3: float = 0.5
    range_sigma_m: float = 0.08
    bearing_sigma_elements: float = 0.3
    bearing_floor_m: float = 0.03
    birth_speed_sigma_m_s: float = 1.0
    confirm_hits: int = 3
    tentative_timeout_s: float = 0.35
    delete_after_s: float = 2.0
    max_position_sigma_m: float = 1.5
    moving_min_speed_m_s: float = 0.3
    moving_sigma_factor: float = 2.0
    moving_min_travel_m: float = 0.8
    moving_on_updates: int = 3
    moving_off_updates: int = 3
    moving_coast_s: float = 0.5
    max_speed_m_s: float = 3.0
    partial_updates: str = "moving"
    background_cell_m: float = 0.2
    background_settle_s: float = 0.6
    background_forget_s: float = 5.0
    background_window: int = 5

    def __post_init__(self) -> None:
        if not (isinstance(self.gate_probability, int | float)
                and 0.0 < self.gate_probability < 1.0):
            raise ValueError(f"TrackerConfig.gate_probability must be in (0, 1), got "
                             f"{self.gate_probability!r}")
        for name in _COUNTS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrackerConfig.{name} must be an int >= 1, got {v!r}")
        for name in _POSITIVE + _NON_NEGATIVE:
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < 0 or (v == 0 and name in _POSITIVE):
                kind = "> 0" if name in _POSITIVE else ">= 0"
                raise ValueError(f"TrackerConfig.{name} must be a finite number {kind}, "
                                 f"got {v!r}")
        if self.partial_updates not in ("moving", "confirmed", "none"):
            raise ValueError(f"TrackerConfig.partial_updates must be 'moving', 'confirmed' or "
                             f"'none', got {self.partial_updates!r}")

    @property
    def gate_chi2(self) -> float:
        """The gate on d^2: the chi-square quantile of ``gate_probability`` with 2 degrees
        of freedom, ``-2 ln(1 - p)`` (9.21 for 0.99)."""
        return -2.0 * math.log1p(-self.gate_probability)


@dataclass(frozen=True, eq=False)
class Track:
    """A snapshot of one track at time ``t_s`` (vehicle clock, s); its arrays are read-only.

    pos_ne_m (2,) [north, east] m; vel_ne_m_s (2,) m/s; cov (4, 4) over [n, e, v_n, v_e].
    radius_m: the assumed person radius. hits: updates so far (birth included). age_s: time
    since birth. last_seen_s: time of the last update by a measurement. confirmed, moving:
    see the module docstring.
    """

    id: int
    pos_ne_m: np.ndarray
    vel_ne_m_s: np.ndarray
    cov: np.ndarray
    radius_m: float
    hits: int
    age_s: float
    last_seen_s: float
    confirmed: bool
    moving: bool
    t_s: float

    @property
    def speed_m_s(self) -> float:
        return float(math.hypot(self.vel_ne_m_s[0], self.vel_ne_m_s[1]))

    @property
    def speed_sigma_m_s(self) -> float:
        """Sigma of the speed along the estimated velocity (m/s)."""
        return speed_sigma(self.vel_ne_m_s, self.cov[2:, 2:])


@dataclass(eq=False)
class _TrackState:
    """The tracker's own mutable record of one track (never handed out)."""

    id: int
    kf: KalmanFilter
    born_s: float
    birth_pos_ne_m: np.ndarray
    last_seen_s: float
    elements: np.ndarray  # scan elements of the segment of the last update
    background: deque  # of bool: the recent updates came from background cells
    hits: int = 1
    confirmed: bool = False
    moving: bool = False
    travel_m: float = 0.0  # farthest the filtered position got from birth_pos_ne_m
    passes: int = 0  # consecutive moving tests passed
    fails: int = 0  # consecutive moving tests failed

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.kf.x[2, 0], self.kf.x[3, 0])


@dataclass(frozen=True, eq=False)
class _Seen:
    """What one scan shows: its segments, the person candidates among them, their centres
    z (C, 2), covariances r (C, 2, 2), and whether each lies on background."""

    segments: list[Segment]
    cands: list[PersonCandidate]
    z: np.ndarray
    r: np.ndarray
    on_background: list[bool]

    @property
    def partial(self) -> np.ndarray:
        return np.array([c.partial for c in self.cands], dtype=bool)


# ------------------------------------------------------------------------------ helpers


def _measurement_cov(cand: PersonCandidate, increment_rad: float, cfg: TrackerConfig
                     ) -> np.ndarray:
    """R (2, 2) of one candidate's centre (see the module docstring)."""
    across = math.hypot(cfg.bearing_floor_m,
                        cfg.bearing_sigma_elements * cand.range_m * increment_rad)
    if cand.partial:
        across = math.hypot(across, cfg.person_radius_m)
    u = np.array([math.cos(cand.bearing_rad), math.sin(cand.bearing_rad)])
    p = np.array([-u[1], u[0]])
    return cfg.range_sigma_m ** 2 * np.outer(u, u) + across ** 2 * np.outer(p, p)


def _new_filter(z: np.ndarray, r: np.ndarray, cfg: TrackerConfig) -> KalmanFilter:
    """A filterpy filter at the measured centre ``z`` (2,) with its covariance ``r`` (2, 2),
    velocity 0; x is (4, 1), P (4, 4), H (2, 4), R (2, 2)."""
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([[z[0]], [z[1]], [0.0], [0.0]])
    kf.P = np.zeros((4, 4))
    kf.P[:2, :2] = r
    kf.P[2:, 2:] = np.eye(2) * cfg.birth_speed_sigma_m_s ** 2
    kf.H = _H.copy()
    kf.R = r.copy()
    return kf


def _takes_partial(states: list[_TrackState], cfg: TrackerConfig) -> np.ndarray:
    """bool (T,): which tracks a partly seen candidate may update (``partial_updates``)."""
    if cfg.partial_updates == "none":
        return np.zeros(len(states), dtype=bool)
    return np.array([st.confirmed and (st.moving or cfg.partial_updates == "confirmed")
                     for st in states], dtype=bool)


def _pair_d2(x: np.ndarray, p: np.ndarray, takes_partial: np.ndarray, seen: _Seen,
             cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(d2, ln det S), each (T, C), of every pair of a track (predicted position x (T, 2),
    its covariance p (T, 2, 2)) and a candidate; d2 is inf outside the gate and for the
    pairs the partial-candidate rule forbids (``takes_partial`` (T,): see
    :func:`_takes_partial`)."""
    y = seen.z[None, :, :] - x[:, None, :]  # (T, C, 2)
    s = p[:, None] + seen.r[None]  # (T, C, 2, 2)
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    d2 = (s[..., 1, 1] * y[..., 0] ** 2 - 2.0 * s[..., 0, 1] * y[..., 0] * y[..., 1]
          + s[..., 0, 0] * y[..., 1] ** 2) / det
    inside = (d2 <= cfg.gate_chi2) & (np.hypot(y[..., 0], y[..., 1]) <= cfg.max_gate_distance_m)
    usable_partial = seen.partial & ~np.array(seen.on_background, dtype=bool)
    inside &= (takes_partial[:, None] & usable_partial[None, :]) | ~seen.partial[None, :]
    return np.where(inside, d2, np.inf), np.log(det)


def _assign(d2: np.ndarray, log_det: np.ndarray) -> list[tuple[int, int]]:
    """Global nearest neighbour: the (track, candidate) pairs of least total cost
    ``d2 + ln det S``, pairs outside the gate dropped."""
    if d2.size == 0:
        return []
    cost = np.where(np.isfinite(d2), d2 + log_det, _NO_PAIR)
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if cost[i, j] < _NO_PAIR]


def _largest_sigma(cov: np.ndarray) -> float:
    """Sigma along the most uncertain direction of a symmetric (2, 2) covariance."""
    a, b, c = float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])
    return math.sqrt(max(0.5 * (a + c) + math.hypot(0.5 * (a - c), b), 0.0))


def _check_time(t_s: Any, last_t_s: float | None) -> float:
    try:
        t = float(t_s)
    except (TypeError, ValueError):
        raise ValueError(f"t_s must be a number (vehicle seconds), got {t_s!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"t_s must be finite, got {t}")
    if last_t_s is not None and t < last_t_s - 1e-9:
        raise ValueError(f"t_s went backwards ({t} s after {last_t_s} s): call reset() after a "
                         f"vehicle clock reset")
    return t


def _scan_key(scan: Any, pos: np.ndarray, yaw: float) -> tuple:
    return (np.asarray(scan.distances_cm).tobytes(), float(scan.increment_deg),
            float(scan.angle_offset_deg), getattr(scan, "t_s", None), float(pos[0]),
            float(pos[1]), yaw)


# ------------------------------------------------------------------------------ tracker


class MovingObstacleTracker:
    """Tracks people (moving obstacles) over successive scans; see the module docstring.

    Nothing here reads a clock: every call carries the vehicle time.
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        if config is None:
            config = TrackerConfig()
        if not isinstance(config, TrackerConfig):
            raise ValueError(f"config must be a TrackerConfig, got {type(config).__name__}")
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget every track, the background and the clock (ids start again at 1)."""
        cfg = self.config
        self._states: list[_TrackState] = []
        self._background = BackgroundMemory(cfg.background_cell_m, cfg.background_settle_s,
                                            cfg.background_forget_s)
        self._next_id = 1
        self._t_s: float | None = None
        self._last_key: tuple | None = None

    # -- queries ---------------------------------------------------------------------

    @property
    def tracks(self) -> list[Track]:
        """Every track (tentative ones included), as snapshots at the last update time."""
        return [self._snapshot(s) for s in self._states]

    def moving_tracks(self) -> list[Track]:
        """The confirmed tracks flagged moving."""
        return [self._snapshot(s) for s in self._states if s.confirmed and s.moving]

    def predict(self, track: Track, dt_s: Any) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and its covariance of ``track`` ``dt_s`` seconds (a number, or (K,)
        horizons) after its time ``track.t_s``, under this tracker's motion model
        (:func:`autonomy.perception.motion.predict_track`)."""
        return predict_track(track, dt_s, self.config.accel_psd_m2_s3)

    # -- the scan ----------------------------------------------------------------------

    def update(self, scan: Any, pos_ne_m: Any, yaw_rad: Any, t_s: Any) -> list[Track]:
        """Fuse one scan (:class:`autonomy.safety.RangeScan`) seen from the estimated pose
        ``pos_ne_m`` (2,) [north, east] m and ``yaw_rad`` (clockwise from north) at vehicle
        time ``t_s`` (s, never decreasing); returns every track (:attr:`tracks`).
        ValueError on bad input, and then nothing has changed."""
        pos, yaw = check_pose(pos_ne_m, yaw_rad)
        t = _check_time(t_s, self._t_s)
        seen = self._see(scan, pos, yaw, t)
        self._predict_all(t)
        self._t_s = t
        pairs = self._associate(seen)
        for i, j in pairs:
            self._correct(self._states[i], seen, j, t)
        fast = {id(seen.cands[j].segment) for i, j in pairs
                if self._states[i].moving
                or self._states[i].speed_m_s > self.config.moving_min_speed_m_s}
        self._birth(seen, {j for _, j in pairs}, t)
        self._delete(t)
        for s in self._states:
            self._flag_moving(s)
        points = [seg.points_ne_m for seg in seen.segments if id(seg) not in fast]
        if points:
            self._background.add(np.concatenate(points), t)
        self._last_key = _scan_key(scan, pos, yaw)
        return self.tracks

    def mover_elements(self, scan: Any, pos_ne_m: Any, yaw_rad: Any) -> np.ndarray:
        """bool (S,): the elements of ``scan`` in segments associated with moving tracks
        (an occupancy map skips them, so that a walking person is not burnt into the map as
        a wall). Seen from ``pos_ne_m`` (2,) [north, east] m, ``yaw_rad``.

        For the scan of the last :meth:`update` (same data, time and pose): the segments
        that update associated with moving tracks. For another scan: the candidates inside
        the gate of a moving track predicted to ``scan.t_s`` (nothing is updated)."""
        pos, yaw = check_pose(pos_ne_m, yaw_rad)
        size = check_scan(scan)[0].size
        mask = np.zeros(size, dtype=bool)
        movers = [s for s in self._states if s.confirmed and s.moving]
        if self._last_key is not None and _scan_key(scan, pos, yaw) == self._last_key:
            for s in movers:
                if s.last_seen_s == self._t_s:
                    mask[s.elements] = True
            return mask
        t = float(getattr(scan, "t_s", self._t_s or 0.0))
        seen = self._see(scan, pos, yaw, t)
        if not movers or not seen.cands:
            return mask
        dt = max(t - (self._t_s if self._t_s is not None else t), 0.0)
        f, q = cv_transition(dt), cv_process_noise(dt, self.config.accel_psd_m2_s3)
        ahead = [s.kf.get_prediction(F=f, Q=q) for s in movers]  # the filters stay as they are
        x = np.array([xs[:2, 0] for xs, _ in ahead])
        p = np.array([ps[:2, :2] for _, ps in ahead])
        d2, _ = _pair_d2(x, p, _takes_partial(movers, self.config), seen, self.config)
        for j in np.flatnonzero(np.isfinite(d2).any(axis=0)):
            mask[seen.cands[j].segment.element_indices] = True
        return mask

    # -- steps -------------------------------------------------------------------------

    def _see(self, scan: Any, pos: np.ndarray, yaw: float, t: float) -> _Seen:
        cfg = self.config
        segments = segment_scan(scan, pos, yaw, jump_min_m=cfg.jump_min_m,
                                jump_per_m=cfg.jump_per_m, surface_tol_m=cfg.surface_tol_m,
                                surface_tol_per_m=cfg.surface_tol_per_m)
        cands = person_candidates(segments, pos, max_width_m=cfg.max_width_m,
                                  radius_m=cfg.person_radius_m)
        inc = math.radians(float(scan.increment_deg))
        z = np.array([c.centre_ne_m for c in cands]).reshape(-1, 2)
        r = np.array([_measurement_cov(c, inc, cfg) for c in cands]).reshape(-1, 2, 2)
        on_bg = [bool(self._background.is_background(c.segment.points_ne_m, t).mean() >= 0.5)
                 for c in cands]
        return _Seen(segments, cands, z, r, on_bg)

    def _predict_one(self, s: _TrackState, dt: float) -> None:
        if dt > 0:
            s.kf.predict(F=cv_transition(dt), Q=cv_process_noise(dt, self.config.accel_psd_m2_s3))

    def _predict_all(self, t: float) -> None:
        dt = 0.0 if self._t_s is None else t - self._t_s
        for s in self._states:
            self._predict_one(s, dt)

    def _pair_d2(self, seen: _Seen) -> tuple[np.ndarray, np.ndarray]:
        x = np.array([s.kf.x[:2, 0] for s in self._states])
        p = np.array([s.kf.P[:2, :2] for s in self._states])
        return _pair_d2(x, p, _takes_partial(self._states, self.config), seen, self.config)

    def _associate(self, seen: _Seen) -> list[tuple[int, int]]:
        if not self._states or not seen.cands:
            return []
        return _assign(*self._pair_d2(seen))

    def _correct(self, s: _TrackState, seen: _Seen, j: int, t: float) -> None:
        s.kf.update(seen.z[j], R=seen.r[j])
        s.travel_m = max(s.travel_m, float(np.hypot(*(s.kf.x[:2, 0] - s.birth_pos_ne_m))))
        s.background.append(seen.on_background[j])
        s.hits += 1
        s.last_seen_s = t
        s.elements = seen.cands[j].segment.element_indices
        s.confirmed = s.confirmed or s.hits >= self.config.confirm_hits

    def _birth(self, seen: _Seen, used: set[int], t: float) -> None:
        free = [j for j, c in enumerate(seen.cands) if j not in used and not c.partial]
        if free and self._states:  # a candidate inside a track's gate is that track's
            d2, _ = self._pair_d2(seen)
            free = [j for j in free if not np.isfinite(d2[:, j]).any()]
        cfg = self.config
        for j in free:
            kf = _new_filter(seen.z[j], seen.r[j], cfg)
            bg = deque([seen.on_background[j]], maxlen=cfg.background_window)
            self._states.append(_TrackState(
                self._next_id, kf, t, seen.z[j].copy(), t,
                seen.cands[j].segment.element_indices, bg,
                confirmed=cfg.confirm_hits <= 1))
            self._next_id += 1

    def _delete(self, t: float) -> None:
        cfg = self.config

        def keep(s: _TrackState) -> bool:
            unseen = t - s.last_seen_s
            limit = cfg.delete_after_s if s.confirmed else cfg.tentative_timeout_s
            return (unseen <= limit + 1e-9
                    and _largest_sigma(s.kf.P[:2, :2]) <= cfg.max_position_sigma_m)

        self._states = [s for s in self._states if keep(s)]

    def _flag_moving(self, s: _TrackState) -> None:
        """The moving flag with hysteresis: on after ``moving_on_updates`` passes of the
        moving test in a row, off after ``moving_off_updates`` fails in a row."""
        if self._moving_test(s):
            s.passes, s.fails = s.passes + 1, 0
        else:
            s.passes, s.fails = 0, s.fails + 1
        if not s.moving and s.passes >= self.config.moving_on_updates:
            s.moving = True
        elif s.moving and s.fails >= self.config.moving_off_updates:
            s.moving = False

    def _moving_test(self, s: _TrackState) -> bool:
        cfg = self.config
        if not s.confirmed or self._t_s - s.born_s < cfg.background_settle_s - 1e-9:
            return False
        if self._t_s - s.last_seen_s > cfg.moving_coast_s + 1e-9:
            return False
        if s.travel_m < cfg.moving_min_travel_m or 2 * sum(s.background) >= len(s.background):
            return False
        sigma = speed_sigma(s.kf.x[2:, 0], s.kf.P[2:, 2:])
        return (max(cfg.moving_min_speed_m_s, cfg.moving_sigma_factor * sigma) < s.speed_m_s
                <= cfg.max_speed_m_s)

    def _snapshot(self, s: _TrackState) -> Track:
        x = s.kf.x[:, 0]
        pos, vel, cov = x[:2].copy(), x[2:].copy(), s.kf.P.copy()
        for a in (pos, vel, cov):
            a.flags.writeable = False
        t = self._t_s if self._t_s is not None else s.born_s
        return Track(s.id, pos, vel, cov, self.config.person_radius_m, s.hits, t - s.born_s,
                     s.last_seen_s, s.confirmed, s.moving, t)


def shield_tracks(tracker: MovingObstacleTracker) -> list[Track]:
    """The tracks a braking shield predicts: those flagged moving, and every other confirmed
    track whose speed is already clear of its uncertainty (``moving_min_speed_m_s`` and
    ``moving_sigma_factor`` sigma) and seen within ``moving_coast_s``. The moving flag waits
    for travel and a run of passes, so that the map never keeps out a wall; a shield that
    waited as long would meet a walker coming round a corner ~1 s late."""
    cfg = tracker.config
    out = []
    for tr in tracker.tracks:
        if tr.moving:
            out.append(tr)
        elif tr.confirmed and tr.t_s - tr.last_seen_s <= cfg.moving_coast_s + 1e-9 \
                and cfg.max_speed_m_s >= tr.speed_m_s > max(
                    cfg.moving_min_speed_m_s, cfg.moving_sigma_factor * tr.speed_sigma_m_s):
            out.append(tr)
    return out
