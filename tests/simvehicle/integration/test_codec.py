"""The endpoint's per-link codec and clock, in memory: robust parsing, signing, time mapping."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.endpoint import (
    LinkStats,
    MavlinkCodec,
    SigningConfig,
    SimClock,
    parse_signing_key,
    signing_timestamp_now,
)

KEY = bytes(range(32))


def _client(key: bytes | None = None, sysid: int = 255, ts: int | None = None):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = ts if ts is not None else signing_timestamp_now()
    return mav


def _frame(mav, msg) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _arm(mav):
    return mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def _codec(signing: SigningConfig | None = None) -> MavlinkCodec:
    return MavlinkCodec(1, 1, signing, LinkStats())


def test_valid_frames_decode_and_garbage_around_them_is_counted():
    c = _codec()
    cli = _client()
    good = _frame(cli, _arm(cli))
    msgs = c.parse(b"\x00\x01junk" + good + good)
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG", "COMMAND_LONG"]
    assert c.stats.bad_frames >= 1


def test_truncated_frame_does_not_swallow_the_next_datagram():
    c = _codec()
    cli = _client()
    good = _frame(cli, _arm(cli))
    # A header announcing a 255-byte payload, cut short: the parser must not wait for more.
    assert c.parse(bytes([0xFD, 255, 0, 0, 0, 1, 1, 76, 0, 0]) + b"\x00" * 5) == []
    assert c.stats.bad_frames == 1
    assert [m.get_type() for m in c.parse(good)] == ["COMMAND_LONG"]


def test_corrupted_crc_is_a_bad_frame():
    c = _codec()
    cli = _client()
    bad = bytearray(_frame(cli, _arm(cli)))
    bad[-1] ^= 0xFF
    assert c.parse(bytes(bad)) == []
    assert c.stats.bad_frames == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=600))
def test_random_bytes_never_raise_and_never_stop_later_frames(data):
    c = _codec()
    c.parse(data)
    cli = _client()
    assert [m.get_type() for m in c.parse(_frame(cli, _arm(cli)))] == ["COMMAND_LONG"]


def test_signed_frames_pass_unsigned_and_badly_signed_are_dropped_and_counted():
    c = _codec(SigningConfig(KEY))
    signed = _client(KEY)
    assert [m.get_type() for m in c.parse(_frame(signed, _arm(signed)))] == ["COMMAND_LONG"]

    unsigned = _client()
    assert c.parse(_frame(unsigned, _arm(unsigned))) == []
    assert c.stats.rejected_unsigned == 1

    wrong = _client(bytes(32), sysid=254)
    assert c.parse(_frame(wrong, _arm(wrong))) == []
    assert c.stats.rejected_bad_signature == 1

    # PX4 lets a few types through unsigned: HEARTBEAT among them.
    hb = unsigned.heartbeat_encode(6, 8, 0, 0, 0)
    assert [m.get_type() for m in c.parse(_frame(unsigned, hb))] == ["HEARTBEAT"]


def test_signed_frame_with_a_stale_timestamp_is_rejected():
    c = _codec(SigningConfig(KEY))
    old = _client(KEY, ts=signing_timestamp_now() - 120 * 100_000)  # two minutes old
    assert c.parse(_frame(old, _arm(old))) == []
    assert c.stats.rejected_bad_signature == 1


def test_replayed_signed_frame_is_rejected():
    c = _codec(SigningConfig(KEY))
    signed = _client(KEY)
    frame = _frame(signed, _arm(signed))
    assert len(c.parse(frame)) == 1
    assert c.parse(frame) == []  # same timestamp again
    assert c.stats.rejected_bad_signature == 1


def test_outgoing_frames_are_signed_with_the_key():
    c = _codec(SigningConfig(KEY))
    buf = c.pack(c.mav.heartbeat_encode(2, 12, 1, 0, 3))
    assert buf[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    rx = _client(KEY)
    rx.signing.timestamp = 0
    msgs = rx.parse_buffer(buf)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"
    assert rx.signing.goodsig_count == 1


def test_pack_numbers_frames_per_link():
    c = _codec()
    seqs = [c.pack(c.mav.heartbeat_encode(2, 12, 1, 0, 3))[4] for _ in range(300)]
    assert seqs[:3] == [0, 1, 2]
    assert seqs[256] == 0


@pytest.mark.parametrize("text", ["", "abc", "00" * 31, "zz" * 32, "00" * 33])
def test_bad_signing_keys_are_refused_with_a_hint(text):
    with pytest.raises(ValueError, match="64 hex digits"):
        parse_signing_key(text)


def test_signing_key_parses_hex():
    assert parse_signing_key("0x" + KEY.hex()) == KEY


def test_clock_maps_wall_to_sim_on_absolute_deadlines_and_slips_on_rebase():
    clk = SimClock(50.0, wall_start_s=100.0)
    assert clk.sim_at(100.0) == 0.0
    assert clk.sim_at(101.0) == pytest.approx(50.0)
    assert clk.wall_at(25.0) == pytest.approx(100.5)
    # 1000 deadlines 10 ms of sim time apart land exactly on their wall times: no drift.
    assert clk.wall_at(0.01 * 1000) == pytest.approx(100.0 + 10.0 / 50.0)
    clk.rebase(sim_s=50.0, wall_s=102.0)  # the process fell 1 wall second behind
    assert clk.sim_at(102.0) == pytest.approx(50.0)
    assert clk.slips == 1
    assert clk.slipped_sim_s == pytest.approx(50.0)
    assert clk.achieved_speed_factor(102.0) == pytest.approx(25.0)


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf")])
def test_clock_refuses_bad_speed_factors(bad):
    with pytest.raises(ValueError, match="speed factor"):
        SimClock(bad, 0.0)
