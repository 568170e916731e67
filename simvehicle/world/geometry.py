"""Room geometry: obstacle shapes and batched signed-distance queries.

Frame: local NED, horizontal plane only. ``n`` is north (x), ``e`` is east (y), metres.
The room is the axis-aligned rectangle ``[0, size_n_m] x [0, size_e_m]``; its corner
(0, 0) is the local-frame origin. A box's ``yaw_rad`` rotates its local x axis from north
towards east (clockwise seen from above), the same sign as vehicle yaw.

All queries take positions shaped ``(N, 2)`` as ``[n, e]`` and are vectorised over the
batch and over the obstacles: no Python loop over vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Oriented box obstacle (full height: it blocks the whole flight altitude).

    ``size_n_m`` and ``size_e_m`` are the full edge lengths along the box's own axes
    (which coincide with north/east when ``yaw_rad == 0``).
    """

    center_n_m: float
    center_e_m: float
    size_n_m: float
    size_e_m: float
    yaw_rad: float = 0.0

    def corners(self) -> np.ndarray:
        """The four corners, shape (4, 2) [n, e], counter-clockwise in the box frame."""
        hn, he = self.size_n_m / 2.0, self.size_e_m / 2.0
        local = np.array([[hn, he], [-hn, he], [-hn, -he], [hn, -he]])
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        rot = np.array([[c, -s], [s, c]])  # body (along, across) -> (n, e)
        return local @ rot.T + np.array([self.center_n_m, self.center_e_m])


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder obstacle (a pillar), full height."""

    center_n_m: float
    center_e_m: float
    radius_m: float


class Geometry:
    """Array form of a room for batched queries; build once per scenario.

    Attributes (read-only by convention):
      size_n_m, size_e_m: room extent.
      box_center (B, 2), box_half (B, 2), box_cos (B,), box_sin (B,): oriented boxes.
      cyl_center (C, 2), cyl_radius (C,): cylinders.
    """

    def __init__(
        self,
        size_n_m: float,
        size_e_m: float,
        boxes: tuple[Box, ...] = (),
        cylinders: tuple[Cylinder, ...] = (),
    ) -> None:
        self.size_n_m = float(size_n_m)
        self.size_e_m = float(size_e_m)
        self.boxes = tuple(boxes)
        self.cylinders = tuple(cylinders)
        self.box_center = np.array(
            [[b.center_n_m, b.center_e_m] for b in boxes], dtype=np.float64
        ).reshape(-1, 2)
        self.box_half = np.array(
            [[b.size_n_m / 2.0, b.size_e_m / 2.0] for b in boxes], dtype=np.float64
        ).reshape(-1, 2)
        yaw = np.array([b.yaw_rad for b in boxes], dtype=np.float64)
        self.box_cos = np.cos(yaw)
        self.box_sin = np.sin(yaw)
        self.cyl_center = np.array(
            [[c.center_n_m, c.center_e_m] for c in cylinders], dtype=np.float64
        ).reshape(-1, 2)
        self.cyl_radius = np.array([c.radius_m for c in cylinders], dtype=np.float64)

    @property
    def num_boxes(self) -> int:
        return len(self.boxes)

    @property
    def num_cylinders(self) -> int:
        return len(self.cylinders)

    def wall_distance(self, pos_ne: np.ndarray) -> np.ndarray:
        """Signed distance (m) to the room walls: positive inside, negative outside. (N,)"""
        n, e = pos_ne[:, 0], pos_ne[:, 1]
        return np.minimum(
            np.minimum(n, self.size_n_m - n), np.minimum(e, self.size_e_m - e)
        )

    def box_distance(self, pos_ne: np.ndarray) -> np.ndarray:
        """Signed distance (m) to each box, negative inside. Shape (N, B)."""
        if self.num_boxes == 0:
            return np.full((pos_ne.shape[0], 0), np.inf)
        d = pos_ne[:, None, :] - self.box_center[None, :, :]
        # world -> box frame: rotate by -yaw.
        along = d[..., 0] * self.box_cos + d[..., 1] * self.box_sin
        across = -d[..., 0] * self.box_sin + d[..., 1] * self.box_cos
        qa = np.abs(along) - self.box_half[:, 0]
        qc = np.abs(across) - self.box_half[:, 1]
        outside = np.hypot(np.maximum(qa, 0.0), np.maximum(qc, 0.0))
        inside = np.minimum(np.maximum(qa, qc), 0.0)
        return outside + inside

    def cylinder_distance(self, pos_ne: np.ndarray) -> np.ndarray:
        """Signed distance (m) to each cylinder surface, negative inside. Shape (N, C)."""
        if self.num_cylinders == 0:
            return np.full((pos_ne.shape[0], 0), np.inf)
        d = pos_ne[:, None, :] - self.cyl_center[None, :, :]
        return np.hypot(d[..., 0], d[..., 1]) - self.cyl_radius

    def clearance(self, pos_ne: np.ndarray) -> np.ndarray:
        """Signed distance (m) from each point to the nearest surface (walls or obstacle).

        Positive in free space, negative inside an obstacle or outside the room. A vehicle
        of radius r collides iff ``clearance < r``. Shape (N,).
        """
        pos_ne = np.asarray(pos_ne, dtype=np.float64).reshape(-1, 2)
        c = self.wall_distance(pos_ne)
        if self.num_boxes:
            c = np.minimum(c, self.box_distance(pos_ne).min(axis=1))
        if self.num_cylinders:
            c = np.minimum(c, self.cylinder_distance(pos_ne).min(axis=1))
        return c
