"""PX4 mode encoding, golden bytes of packed messages, parameter value encoding."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import FlightMode, LandedState
from simvehicle.autopilot.modes import base_mode_flags, mode_from_set_mode, system_status
from simvehicle.autopilot.params import (
    INT32,
    REAL32,
    ParamProtocol,
    ParamStore,
    decode_param_value,
    default_specs,
    encode_param_value,
)
from simvehicle.autopilot.telemetry import Telemetry, VehicleView


def test_custom_mode_values_are_px4s():
    assert FlightMode.POSCTL.custom_mode == 196608
    assert FlightMode.OFFBOARD.custom_mode == 393216
    assert FlightMode.AUTO_TAKEOFF.custom_mode == 33816576
    assert FlightMode.AUTO_LOITER.custom_mode == 50593792
    assert FlightMode.AUTO_LAND.custom_mode == 100925440
    assert FlightMode.AUTO_RTL.custom_mode == (4 << 16) | (5 << 24)


@pytest.mark.parametrize("mode", [m for m in FlightMode if m is not FlightMode.TERMINATION])
def test_set_mode_decoding_inverts_the_encoding(mode):
    """Every requestable mode (termination cannot be requested by DO_SET_MODE)."""
    decoded, label = mode_from_set_mode(1, mode.main, mode.sub)
    assert decoded is mode
    assert label == mode.label


def test_unflown_px4_modes_are_named_not_mapped():
    assert mode_from_set_mode(1, 4, 4) == (FlightMode.AUTO_MISSION, "Mission")
    assert mode_from_set_mode(1, 1, 0) == (None, "Manual")
    assert mode_from_set_mode(1, 4, 0) == (FlightMode.AUTO_MISSION, "Mission")  # as PX4
    assert mode_from_set_mode(1, 4, 8) == (None, "Follow Target")
    assert mode_from_set_mode(0, 6, 0)[0] is None  # no CUSTOM_MODE_ENABLED flag


def test_base_mode_flags_follow_px4_heartbeat():
    custom = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    armed = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert base_mode_flags(FlightMode.AUTO_LOITER, False, False) == custom | 4 | 8 | 16
    assert base_mode_flags(FlightMode.AUTO_LOITER, True, False) == custom | armed | 4 | 8 | 16
    assert base_mode_flags(FlightMode.POSCTL, True, False) == custom | armed | 64 | 16
    assert base_mode_flags(FlightMode.OFFBOARD, True, True) == custom | armed | 16
    assert base_mode_flags(FlightMode.OFFBOARD, False, False) == custom
    assert system_status(False, False, FlightMode.AUTO_LOITER) == mavlink2.MAV_STATE_STANDBY
    assert system_status(True, False, FlightMode.OFFBOARD) == mavlink2.MAV_STATE_ACTIVE
    assert system_status(True, True, FlightMode.POSCTL) == mavlink2.MAV_STATE_CRITICAL


# Packed with a fresh vehicle codec (sysid 1, compid 1, seq 0); derived once, stored.
GOLDEN_HEARTBEATS = [
    (FlightMode.AUTO_LOITER, False, False, "fd09000000010100000000000403020c1d03032dc7"),
    (FlightMode.AUTO_LOITER, True, False, "fd09000000010100000000000403020c9d04034666"),
    (FlightMode.POSCTL, True, False, "fd09000000010100000000000300020cd10403a5d3"),
    (FlightMode.AUTO_TAKEOFF, True, False, "fd09000000010100000000000402020c9d040393f9"),
    (FlightMode.AUTO_LAND, True, False, "fd09000000010100000000000406020c9d0403e596"),
    (FlightMode.OFFBOARD, True, False, "fd09000000010100000000000600020c9104037352"),
    (FlightMode.POSCTL, True, True, "fd09000000010100000000000300020cd105037989"),
]


def _view(mode: FlightMode, armed: bool, failsafe: bool) -> VehicleView:
    return VehicleView(
        1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, armed, mode,
        LandedState.ON_GROUND, failsafe, mode is FlightMode.OFFBOARD, True, 1.0,
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), None,
    )


def _telemetry() -> Telemetry:
    return Telemetry(mavlink2.MAVLink(None, 1, 1), system_id=1, home_lat_deg=47.397742,
                     home_lon_deg=8.545594, home_alt_m=488.0, unix_time_at_boot_s=None)


@pytest.mark.parametrize(("mode", "armed", "failsafe", "golden"), GOLDEN_HEARTBEATS)
def test_heartbeat_golden_bytes(mode, armed, failsafe, golden):
    msg = _telemetry().heartbeat(_view(mode, armed, failsafe))
    packed = msg.pack(mavlink2.MAVLink(None, 1, 1))
    assert packed.hex() == golden
    # The golden frame says what it should: MAVLink 2, msg id 0, PX4 quadrotor.
    assert packed[0] == 0xFD and packed[7:10] == b"\x00\x00\x00"
    custom_mode, mav_type, autopilot, base_mode, status, version = struct.unpack(
        "<IBBBBB", packed[10:19])
    assert custom_mode == mode.custom_mode
    assert (mav_type, autopilot, version) == (2, 12, 3)
    assert bool(base_mode & 128) == armed
    assert status == (5 if failsafe else 4 if armed else 3)


def test_param_value_golden_bytes_with_bytewise_int32():
    store = ParamStore(default_specs())
    store.set("COM_OBL_RC_ACT", 4)
    msg = ParamProtocol(store, mavlink2.MAVLink(None, 1, 1)).value_message("COM_OBL_RC_ACT")
    packed = msg.pack(mavlink2.MAVLink(None, 1, 1))
    assert packed.hex() == (
        # param_count 907 (0x038b): PX4 SITL's 904 parameters plus SIM_COLLIDE and
        # SIM_LIDAR_*; COM_OBL_RC_ACT is index 277 (0x0115) of the name-sorted table
        "fd190000000101160000040000008b031501434f4d5f4f424c5f52435f414354000006c4b0"
    )
    value_bytes = packed[10:14]
    assert struct.unpack("<i", value_bytes)[0] == 4  # the int's bytes, not 4.0
    assert struct.unpack("<HH", packed[14:18]) == (len(store), store.index("COM_OBL_RC_ACT"))


@pytest.mark.parametrize("value", [0, 1, 4, 7, 1310988, -1, 2**31 - 1, -(2**31)])
def test_int32_bytewise_round_trip_through_the_wire(value):
    wire = encode_param_value(value, INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", value)
    codec = mavlink2.MAVLink(None, 1, 1)
    frame = codec.param_value_encode(b"X", wire, INT32, 1, 0).pack(codec)
    parsed = mavlink2.MAVLink(None, 2, 2).parse_buffer(frame)[0]
    assert decode_param_value(parsed.param_value, INT32) == value


def test_int32_one_is_the_tiny_float_not_one():
    assert encode_param_value(1, INT32) == pytest.approx(1.401298464324817e-45)
    assert encode_param_value(2.5, REAL32) == 2.5
    assert decode_param_value(1.0, INT32) == 0x3F800000


def test_param_table_is_sorted_and_has_px4_defaults():
    store = ParamStore(default_specs())
    names = [s.name for s in store.specs]
    assert names == sorted(names)
    expected = {"COM_OF_LOSS_T": (REAL32, 1.0), "COM_OBL_RC_ACT": (INT32, 0),
                "MIS_TAKEOFF_ALT": (REAL32, 2.5), "MPC_XY_VEL_MAX": (REAL32, 12.0),
                "COM_DISARM_LAND": (REAL32, 2.0), "MPC_LAND_SPEED": (REAL32, 0.7),
                "CAL_GYRO0_ID": (INT32, 1310988), "SIM_COLLIDE": (INT32, 1)}
    for name, (ptype, default) in expected.items():
        assert store.spec(name).param_type == ptype
        assert store.get(name) == default
    assert store.check("COM_OBL_RC_ACT", 9).startswith("unsupported param value")
    assert store.check("COM_OF_LOSS_T", math.nan).startswith("unsupported param value")
    assert store.check("NOPE", 1) == "unknown param: NOPE"
