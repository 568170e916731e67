"""Altitude hold for the velocity setpoints the runtime streams in OFFBOARD.

Why: PX4 in offboard velocity control holds its *estimated* vertical velocity at the
setpoint, and that estimate is off by a slowly wandering error, so a vehicle sent
``down = 0`` drifts up and down. The PX4 SITL recording (../shared/data/px4-sitl-flight-1)
wandered between 1.20 m and 2.77 m above the floor over its 180 s of zero-down setpoints in
OFFBOARD (tests/autonomy/test_altitude.py reads it); the
simulator's PX4-like error (std 0.08 m/s, correlation time 1.2 s,
:mod:`simvehicle.autopilot.estimate`) random-walks the altitude by ~0.7 m (1 sigma) in
30 s, enough for an indoor vehicle at 1.5 m to touch down ("Landing detected", disarmed) or
reach the ceiling. The hold closes the loop on the reported altitude (LOCAL_POSITION_NED z,
the estimate whose velocity the autopilot holds), a proportional loop per decision:

    down_m_s = clip(gain_per_s * (reference_z_m - z_m), -max_speed_m_s, max_speed_m_s)

Frames and signs: NED, z and down positive downwards (a vehicle 1.5 m up has z = -1.5); a
vehicle below its reference (z > reference) gets a negative down, i.e. climbs. A drift ``b``
of the autopilot's vertical velocity settles ``b / gain`` from the reference (8 cm for
0.08 m/s at 1 /s); gain x decision period (0.5) keeps the sampled loop well damped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class AltitudeHoldConfig:
    """gain_per_s: down m/s per m of altitude error (0 = no hold: down stays 0, as before).
    max_speed_m_s: the largest |down| the hold asks for.
    max_age_s: a LOCAL_POSITION_NED older than this (vehicle s) is not used (down 0)."""

    gain_per_s: float = 1.0
    max_speed_m_s: float = 0.5
    max_age_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("gain_per_s", "max_speed_m_s", "max_age_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"AltitudeHoldConfig.{name} must be a finite number >= 0, "
                                 f"got {v!r}")
        if self.gain_per_s > 0 and self.max_speed_m_s == 0:
            raise ValueError("AltitudeHoldConfig.max_speed_m_s is 0 while gain_per_s is "
                             f"{self.gain_per_s:g}: set gain_per_s 0 to turn the hold off")


@dataclass
class AltitudeHold:
    """Holds the altitude the vehicle had when :meth:`set_reference` was called."""

    config: AltitudeHoldConfig = AltitudeHoldConfig()
    reference_z_m: float | None = None

    def set_reference(self, z_m: float | None) -> None:
        """Hold this NED z (m, down positive); None or NaN: no reference (down 0)."""
        self.reference_z_m = float(z_m) if z_m is not None and math.isfinite(z_m) else None

    def down_m_s(self, z_m: float | None, age_s: float = 0.0) -> float:
        """The down velocity (m/s, NED) to send with the horizontal setpoint, from the
        reported z (m) that is ``age_s`` vehicle seconds old; 0 without a usable one."""
        cfg = self.config
        ref = self.reference_z_m
        if cfg.gain_per_s == 0 or ref is None or z_m is None or not math.isfinite(z_m) \
                or not age_s <= cfg.max_age_s:
            return 0.0
        down = cfg.gain_per_s * (ref - float(z_m))
        return max(-cfg.max_speed_m_s, min(cfg.max_speed_m_s, down))


def reported_z(msg, vehicle_time_s: float | None) -> tuple[float | None, float]:
    """(z m, age s) of a LOCAL_POSITION_NED message (None: no message)."""
    if msg is None:
        return None, math.inf
    z = float(msg.z)
    if vehicle_time_s is None:
        return z, 0.0
    return z, max(0.0, float(vehicle_time_s) - msg.time_boot_ms / 1000.0)
