"""Flat-earth conversion between the room frame and global WGS84 coordinates.

Positions inside the simulator are in the room frame: NED metres, (0, 0, 0) the room
corner on the floor. The local NED frame reported on MAVLink (LOCAL_POSITION_NED,
ODOMETRY, HOME_POSITION x/y/z, offboard positions) is the room frame moved by
``origin_ne_m`` (the room coordinates of the reported local origin; (0, 0) = the corner).
That origin lies at ``lat0_deg`` / ``lon0_deg`` and ``alt0_m`` metres AMSL (PX4's
GPS_GLOBAL_ORIGIN; the floor is at alt0_m). A flat
earth of radius 6 371 km around it: 1 deg of latitude is 111.19 km, 1 deg of longitude that
times cos(lat0). Integer coordinates are MAVLink's: latitude and longitude in 1e-7 deg
(``*_INT`` messages), altitude in mm (GLOBAL_POSITION_INT) or metres (MISSION_ITEM_INT.z,
COMMAND_INT.z).

Altitude frames (MAV_FRAME): GLOBAL / GLOBAL_INT altitudes are AMSL; GLOBAL_RELATIVE_ALT /
GLOBAL_RELATIVE_ALT_INT are above home (``home_down_m`` is home's NED down coordinate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

EARTH_RADIUS_M = 6371000.0

AMSL_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
GLOBAL_FRAMES = AMSL_FRAMES | RELATIVE_FRAMES


@dataclass(frozen=True)
class FlatEarth:
    """The local origin's geodetic position (WGS84 deg, m AMSL) and the conversions."""

    lat0_deg: float
    lon0_deg: float
    alt0_m: float
    origin_ne_m: tuple[float, float] = (0.0, 0.0)

    def room_to_local(self, n: float, e: float) -> tuple[float, float]:
        """Room (north, east) -> reported local (north, east), m."""
        return n - self.origin_ne_m[0], e - self.origin_ne_m[1]

    def local_to_room(self, n: float, e: float) -> tuple[float, float]:
        return n + self.origin_ne_m[0], e + self.origin_ne_m[1]

    @property
    def m_per_deg_lat(self) -> float:
        return math.radians(1.0) * EARTH_RADIUS_M

    @property
    def m_per_deg_lon(self) -> float:
        return self.m_per_deg_lat * math.cos(math.radians(self.lat0_deg))

    def to_global_deg(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a room-frame NED point."""
        n, e = self.room_to_local(n, e)
        return (self.lat0_deg + n / self.m_per_deg_lat, self.lon0_deg + e / self.m_per_deg_lon,
                self.alt0_m - d)

    def to_global(self, n: float, e: float, d: float) -> tuple[int, int, int]:
        """(lat 1e7 deg, lon 1e7 deg, alt mm AMSL) of a room-frame NED point."""
        lat, lon, alt = self.to_global_deg(n, e, d)
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3))

    def to_room_ne(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Room-frame (north m, east m) of a latitude / longitude in degrees."""
        return self.local_to_room((lat_deg - self.lat0_deg) * self.m_per_deg_lat,
                                  (lon_deg - self.lon0_deg) * self.m_per_deg_lon)

    def down_of(self, alt_m: float, frame: int, home_down_m: float) -> float:
        """NED down (m) of an altitude given in ``frame`` (AMSL or above home)."""
        if frame in RELATIVE_FRAMES:
            return home_down_m - alt_m
        return self.alt0_m - alt_m
