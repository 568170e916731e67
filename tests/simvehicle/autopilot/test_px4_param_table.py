"""PX4's whole parameter table: read-only parameters, types as PX4's, the paced list."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.params import (
    INT32,
    LIST_BURST,
    LIST_PERIOD_S,
    PX4_PARAMS,
    REAL32,
    SIM_PARAMS,
    ParamStore,
    decode_param_value,
    default_specs,
    encode_param_value,
    px4_table,
)
from tests.simvehicle.autopilot.conftest import make_pair


def test_the_table_is_px4_sitls_plus_the_simulators_own():
    px4 = {s.name: s for s in px4_table()}
    assert len(px4) == 904  # PX4 SITL SIH's param_count
    specs = default_specs()
    assert len(specs) == 904 + 3  # SIM_COLLIDE, SIM_LIDAR_NOISE, SIM_LIDAR_DROP
    honoured = {s.name for s in PX4_PARAMS + SIM_PARAMS}
    for s in specs:
        assert s.read_only == (s.name not in honoured)
        if s.name in px4:
            assert s.param_type == px4[s.name].param_type, s.name
    # a few PX4 facts: types and values as PX4 SITL sent them
    assert (px4["SYS_AUTOSTART"].param_type, px4["SYS_AUTOSTART"].default) == (INT32, 10040)
    assert (px4["MAV_SYS_ID"].param_type, px4["MAV_SYS_ID"].default) == (INT32, 1)
    assert px4["MPC_XY_P"].param_type == REAL32


def test_set_of_a_read_only_parameter_answers_the_current_value_and_says_so():
    pair = make_pair()
    before = pair.ap.params.get("SYS_AUTOSTART")
    pair.send(pair.client.param_set_encode(1, 1, b"SYS_AUTOSTART", encode_param_value(4001, INT32),
                                           INT32))
    (echo,) = pair.of_type("PARAM_VALUE")
    assert echo.param_id == "SYS_AUTOSTART" and echo.param_type == INT32
    assert decode_param_value(echo.param_value, INT32) == before == 10040
    assert pair.ap.params.get("SYS_AUTOSTART") == before
    assert any("SYS_AUTOSTART is not simulated: the simulator ignores it" in t
               for t in pair.texts())
    # the type is still checked first, as PX4 does
    pair.clear()
    pair.send(pair.client.param_set_encode(1, 1, b"SYS_AUTOSTART", 4001.0, REAL32))
    assert pair.of_type("PARAM_VALUE") == []


def test_config_cannot_set_a_read_only_parameter():
    store = ParamStore(default_specs())
    try:
        store.set("SYS_AUTOSTART", 1)
    except ValueError as exc:
        assert "not simulated" in str(exc)
    else:
        raise AssertionError("a read-only parameter was set")


def test_the_list_is_paced_and_a_hash_check_set_stops_it():
    pair = make_pair()
    pair.send(pair.client.param_request_list_encode(1, 1))
    assert len(pair.of_type("PARAM_VALUE")) == LIST_BURST  # the first burst at once
    pair.advance(pair.t + 2.5 * LIST_PERIOD_S)
    assert len(pair.of_type("PARAM_VALUE")) == 3 * LIST_BURST
    pair.send(pair.client.param_set_encode(1, 1, b"_HASH_CHECK", 0.0,
                                           mavlink2.MAV_PARAM_TYPE_UINT32))
    pair.advance(pair.t + 1.0)
    assert len(pair.of_type("PARAM_VALUE")) == 3 * LIST_BURST


def test_a_second_request_restarts_the_list_without_the_hash():
    pair = make_pair()
    pair.send(pair.client.param_request_list_encode(1, 1))
    pair.advance(pair.t + LIST_PERIOD_S)
    pair.clear()
    pair.send(pair.client.param_request_list_encode(1, 1))
    pair.advance(pair.t + 1.0)
    values = pair.of_type("PARAM_VALUE")
    assert [m.param_index for m in values] == list(range(len(pair.ap.params)))


def test_the_hash_changes_with_a_value():
    pair = make_pair()
    pair.send(pair.client.param_request_read_encode(1, 1, b"_HASH_CHECK", -1))
    pair.ap.params.set("MIS_TAKEOFF_ALT", 3.0)
    pair.send(pair.client.param_request_read_encode(1, 1, b"_HASH_CHECK", -1))
    a, b = pair.of_type("PARAM_VALUE")
    assert a.param_id == b.param_id == "_HASH_CHECK" and a.param_value != b.param_value
