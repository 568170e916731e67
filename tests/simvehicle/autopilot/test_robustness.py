"""Odd content never raises and never wedges the autopilot (seeded random field values)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import Autopilot, AutopilotConfig
from tests.simvehicle.autopilot.harness import Pair

TYPES = [
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
    "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PING", "TIMESYNC",
    "MISSION_REQUEST_LIST", "MISSION_COUNT", "HEARTBEAT", "MANUAL_CONTROL",
]
INTERESTING_FLOATS = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e38, -1e38, 1e-45, 0.5, 21196.0]
INTERESTING_COMMANDS = [400, 176, 22, 21, 20, 511, 510, 512, 520, 410, 31010, 31011, 31012,
                        31013, 31014, 0, 65535]


def _random_value(rng: np.random.Generator, ftype: str, name: str):
    if ftype in ("float", "double"):
        if rng.random() < 0.5:
            return float(INTERESTING_FLOATS[rng.integers(len(INTERESTING_FLOATS))])
        return float(rng.normal(0.0, 1000.0))
    if ftype == "char":
        n = int(rng.integers(0, 17))
        return bytes(rng.integers(32, 127, size=n).astype(np.uint8))
    bits = int("".join(c for c in ftype if c.isdigit()) or 8)
    signed = not ftype.startswith("uint")
    if name == "command" and rng.random() < 0.8:
        return int(INTERESTING_COMMANDS[rng.integers(len(INTERESTING_COMMANDS))])
    if name in ("target_system", "target_component") and rng.random() < 0.7:
        return 1 if rng.random() < 0.5 else 0
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
    return lo + int(rng.random() * (hi - lo + 1)) if bits > 32 else \
        int(rng.integers(lo, hi, endpoint=True))


def _random_message(rng: np.random.Generator, kind: str):
    cls = mavlink2.mavlink_map[getattr(mavlink2, f"MAVLINK_MSG_ID_{kind}")]
    args = []
    lengths = [cls.array_lengths[cls.orders[i]] for i in range(len(cls.fieldnames))]
    for name, ftype, length in zip(cls.fieldnames, cls.fieldtypes, lengths, strict=True):
        if length and ftype != "char":
            args.append([_random_value(rng, ftype, name) for _ in range(length)])
        else:
            args.append(_random_value(rng, ftype, name))
    return cls(*args)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_messages_never_raise_and_the_vehicle_still_answers(seed):
    rng = np.random.default_rng(seed)
    ap = Autopilot("paper-room", AutopilotConfig(links=("api",), sim_control=True),
                   seed=seed, start_pos_ne_m=(3.0, 3.0))
    pair = Pair(ap)
    for i in range(400):
        pair.send(_random_message(rng, TYPES[i % len(TYPES)]), t=pair.t + 0.02)
    assert ap.counters.handler_errors == 0
    assert np.isfinite(ap.position).all()
    # Still responsive: a fresh, valid command gets its ack.
    pair.clear()
    pair.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                 confirmation=0)
    assert pair.last_ack(mavlink2.MAV_CMD_REQUEST_MESSAGE).result == mavlink2.MAV_RESULT_ACCEPTED
    pair.advance(pair.t + 1.5)
    assert pair.of_type("HEARTBEAT")


def test_time_going_backwards_is_clamped_not_an_error(pair):
    pair.advance(5.0)
    pair.ap.poll(1.0)
    assert pair.ap.time_s == 5.0
    with pytest.raises(ValueError, match="now_s"):
        pair.ap.poll(float("nan"))


def test_unknown_link_and_bad_config_are_clear_errors(pair):
    with pytest.raises(ValueError, match="unknown link 'radio'"):
        pair.ap.handle(pair.client.heartbeat_encode(6, 8, 0, 0, 0), 0.0, "radio")
    with pytest.raises(ValueError, match="system_id"):
        AutopilotConfig(system_id=0)
    with pytest.raises(ValueError, match="distance_sensor_orientations"):
        AutopilotConfig(distance_sensor_orientations=(8,))
    with pytest.raises(ValueError, match="AutopilotConfig.params"):
        Autopilot("empty-room", AutopilotConfig(params={"COM_OBL_RC_ACT": 42}))
    with pytest.raises(ValueError, match="start position"):
        Autopilot("paper-room", start_pos_ne_m=(15.0, 15.0))
