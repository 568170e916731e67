"""Fuzz: garbage at the vehicle's UDP port for a bounded time, then it must still fly.

A seeded sender throws random bytes, bit-flipped and truncated valid frames, frames with
valid CRCs but random payloads (every message type of the common dialect, addressed to
another system when the type could command the vehicle), and setpoints with extreme or
non-finite values, at about 2000 datagrams per second for 3 seconds. Afterwards the
vehicle must answer, arm, take off and follow an offboard velocity command.
"""

from __future__ import annotations

import math
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from .mavclient import Client

pytestmark = pytest.mark.timeout(90)

# Types that could legitimately command the vehicle if aimed at it: always sent to another
# system when their payload is random.
_COMMANDING = {
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "MANUAL_CONTROL",
    "MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_ITEM", "MISSION_ITEM_INT",
    "SET_HOME_POSITION", "SET_GPS_GLOBAL_ORIGIN", "SETUP_SIGNING", "PARAM_EXT_SET",
}


def _random_payload_frame(rng: random.Random, mav, cls) -> bytes:
    """A frame of type ``cls`` with random field bytes but a correct CRC."""
    fields = list(cls.unpacker.unpack(rng.randbytes(cls.unpacker.size)))
    # Re-order the wire fields into constructor arguments (pymavlink's decode does this).
    order, lens = cls.orders, cls.lengths
    args = []
    for i in range(len(order)):
        o = order[i]
        tip = sum(lens[:o])
        f = fields[tip]
        args.append(f if lens[o] == 1 or isinstance(f, bytes) else list(fields[tip:tip + lens[o]]))
    msg = cls(*args)
    if hasattr(msg, "target_system") and msg.get_type() in _COMMANDING:
        msg.target_system = rng.choice([2, 3, 42, 200])
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _extreme_setpoint(rng: random.Random, mav) -> bytes:
    vals = [rng.choice([math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, 5.0])
            for _ in range(11)]
    msg = mav.set_position_target_local_ned_encode(
        rng.randrange(2**32), 1, 1, rng.choice([1, 8, 7, 12, 0, 255]),
        rng.randrange(65536), *vals)
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _fuzz_datagrams(seed: int):
    rng = random.Random(seed)
    mav = mavlink2.MAVLink(None, srcSystem=77, srcComponent=190)
    classes = [c for c in mavlink2.mavlink_map.values()]
    valid = [
        mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav),
        mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav),
        mav.param_request_list_encode(1, 1).pack(mav),
        mav.set_position_target_local_ned_encode(0, 1, 1, 8, 1479, 0, 0, 0, 1, 0, 0, 0, 0, 0,
                                                 0, 0.1).pack(mav),
    ]
    while True:
        kind = rng.random()
        if kind < 0.25:
            yield rng.randbytes(rng.randrange(1, 300))
        elif kind < 0.45:  # bit flips in a valid frame
            b = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            yield bytes(b)
        elif kind < 0.55:  # truncated valid frame, or several frames glued with junk
            b = rng.choice(valid)
            if rng.random() < 0.5:
                yield b[: rng.randrange(1, len(b))]
            else:
                yield b + rng.randbytes(rng.randrange(1, 20)) + rng.choice(valid)
        elif kind < 0.6:  # a header that promises more than there is
            yield bytes([0xFD, 255, rng.randrange(256), 0, 0, 1, 1]) + rng.randbytes(3)
        elif kind < 0.9:
            yield _random_payload_frame(rng, mav, rng.choice(classes))
        else:
            yield _extreme_setpoint(rng, mav)


def test_garbage_never_stops_the_vehicle(sim_factory):
    sim = sim_factory(speed_factor=2.0)
    c = Client(sim.api_port())
    try:
        c.connect()
        fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = ("127.0.0.1", sim.vehicle_port())
        gen = _fuzz_datagrams(seed=1234)
        sent = 0
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            for _ in range(20):
                fuzz.sendto(next(gen), target)
                sent += 1
            c.pump(0.01)  # keep the client's heartbeat going; ~2000 datagrams/s
        fuzz.close()
        assert sent > 3000

        stats = sim.call(lambda: vars(sim.endpoint.links["api"].stats).copy())
        assert stats["bad_frames"] > 500
        assert stats["datagrams_in"] >= sent * 0.9
        core = sim.call(lambda: sim.endpoint.core.counters)
        assert core.messages > 1000  # decodable garbage reached the autopilot core
        assert core.setpoints_rejected > 0
        assert core.handler_errors == 0

        # Still alive and obeying: heartbeat, arm, take off, fly.
        c.wait("HEARTBEAT", timeout_s=2.0)
        if c.armed():  # a fuzzed frame may not arm it, but be safe
            c.arm(False)
        c.take_off()
        c.start_offboard(forward_m_s=1.0)
        p0 = c.local_position()
        c.pump(1.5)
        p1 = c.local_position()
        assert math.hypot(p1.x - p0.x, p1.y - p0.y) > 1.0
    finally:
        c.close()


def test_fuzz_generator_is_seeded():
    a = _fuzz_datagrams(5)
    b = _fuzz_datagrams(5)
    assert [next(a) for _ in range(200)] == [next(b) for _ in range(200)]
