"""SYS_STATUS' geofence bits are PX4's: PX4 SITL never sets MAV_SYS_STATUS_GEOFENCE.

PX4's SYS_STATUS stream fills its bits from the health report for a fixed list of
components, and the geofence is not one of them: the recording px4-sitl-flight-1 shows
present 0x0300402f, enabled 0x0301402f, health 0x1320c83f, with bit 0x100000 clear in all
three. MAVProxy's fence module starts out "healthy" and so prints "fence breach" on the
first SYS_STATUS from PX4 SITL as from this simulator; the bits stay as PX4 sends them.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from tests.simvehicle.autopilot.conftest import make_pair

PX4_SITL_SYS_STATUS = (0x0300402F, 0x0301402F, 0x1320C83F)


def test_geofence_is_neither_present_enabled_nor_healthy_as_on_px4():
    fence = mavlink2.MAV_SYS_STATUS_GEOFENCE
    assert not any(bits & fence for bits in PX4_SITL_SYS_STATUS)
    pair = make_pair()
    pair.advance(0.5)
    s = pair.of_type("SYS_STATUS")[-1]
    for bits in (s.onboard_control_sensors_present, s.onboard_control_sensors_enabled,
                 s.onboard_control_sensors_health):
        assert not bits & fence
