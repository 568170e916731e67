"""MAVLink FTP in memory: replies as PX4 SITL gave them to the same requests.

The expected NAK codes, header fields and listing format are what PX4 SITL (SIH,
PX4-Autopilot 2b79738a84) answered a pymavlink client: @PARAM/param.pck and @ROMFS are
FILE_NOT_FOUND, ListDirectoryWithTime (16) and unknown opcodes UNKNOWN_COMMAND, a ".."
path FILE_PROTECTED, a second open NO_SESSIONS_AVAILABLE, reads without a session
INVALID_SESSION, and the CRC32 of a file is crc32part from a zero seed.
"""

from __future__ import annotations

import struct

import pytest

from simvehicle.autopilot.ftp import (
    BURST_CHUNK_BYTES,
    MAX_DATA,
    Err,
    FtpServer,
    Op,
    Payload,
    VirtualFiles,
    crc32_px4,
)
from simvehicle.autopilot.params import params_file_text
from tests.simvehicle.autopilot.conftest import make_pair

CLIENT = (245, 190)


def request(pair, seq: int, op: int, data: bytes = b"", offset: int = 0, session: int = 0,
            size: int | None = None, target=(1, 1)) -> list[Payload]:
    """Send one FTP request, run 1 s (bursts are paced), return the decoded replies."""
    n = size if size is not None else len(data)
    raw = Payload(seq, session, op, n, 0, 0, offset, data).encode()
    before = len(pair.of_type("FILE_TRANSFER_PROTOCOL"))
    pair.send(pair.client.file_transfer_protocol_encode(0, target[0], target[1], raw))
    pair.advance(pair.t + 1.0)
    replies = pair.of_type("FILE_TRANSFER_PROTOCOL")[before:]
    for m in replies:
        assert (m.target_system, m.target_component) == CLIENT
    return [Payload.decode(m.payload) for m in replies]


def nak(p: Payload) -> int:
    assert p.opcode == Op.NAK and p.size == 1
    return p.data[0]


@pytest.fixture
def pair():
    return make_pair()


def test_param_pck_and_romfs_are_not_found_as_on_px4(pair):
    for seq, path in enumerate([b"@PARAM/param.pck?withdefaults=1", b"@PARAM/param.pck"]):
        (r,) = request(pair, 2 * seq, Op.OPEN_FILE_RO, path)
        assert (r.seq, r.req_opcode, nak(r)) == (2 * seq + 1, Op.OPEN_FILE_RO,
                                                 Err.FILE_NOT_FOUND)
    (r,) = request(pair, 10, Op.LIST_DIRECTORY, b"@ROMFS")
    assert nak(r) == Err.FILE_NOT_FOUND
    (r,) = request(pair, 11, Op.CALC_FILE_CRC32, b"@PARAM/param.pck")
    assert nak(r) == Err.FILE_NOT_FOUND


def test_a_nak_keeps_the_request_session(pair):
    (r,) = request(pair, 3, Op.OPEN_FILE_RO, b"@PARAM/param.pck", session=77)
    assert (r.session, nak(r)) == (77, Err.FILE_NOT_FOUND)


def test_list_root_pages_then_eof(pair):
    (r,) = request(pair, 0, Op.LIST_DIRECTORY, b"/")
    assert r.opcode == Op.ACK and r.req_opcode == Op.LIST_DIRECTORY
    entries = r.data.split(b"\0")[:-1]
    size = len(params_file_text(pair.ap.params, 1, 1))
    assert entries == [b"S", b"S", f"Fparams.txt\t{size}".encode()]
    (r,) = request(pair, 1, Op.LIST_DIRECTORY, b"/", offset=len(entries))
    assert nak(r) == Err.EOF
    (r,) = request(pair, 2, Op.LIST_DIRECTORY, b"")  # PX4 lists the same for "" and "/"
    assert r.data.split(b"\0")[:-1] == entries


def test_unknown_opcodes_dotdot_and_writes(pair):
    assert nak(request(pair, 0, 16, b"/")[0]) == Err.UNKNOWN_COMMAND  # ListDirectoryWithTime
    assert nak(request(pair, 1, 99)[0]) == Err.UNKNOWN_COMMAND
    assert nak(request(pair, 2, Op.LIST_DIRECTORY, b"../")[0]) == Err.FILE_PROTECTED
    for seq, op in enumerate([Op.CREATE_FILE, Op.OPEN_FILE_WO, Op.REMOVE_FILE,
                              Op.CREATE_DIRECTORY, Op.REMOVE_DIRECTORY, Op.TRUNCATE_FILE,
                              Op.RENAME], start=3):
        assert nak(request(pair, seq, op, b"x.txt")[0]) == Err.FILE_PROTECTED
    (r,) = request(pair, 20, Op.NONE)
    assert r.opcode == Op.ACK and r.size == 0


def test_session_open_read_burst_crc_terminate(pair):
    want = params_file_text(pair.ap.params, 1, 1)
    assert nak(request(pair, 0, Op.READ_FILE, size=16)[0]) == Err.INVALID_SESSION
    assert nak(request(pair, 1, Op.TERMINATE_SESSION)[0]) == Err.INVALID_SESSION
    (r,) = request(pair, 2, Op.OPEN_FILE_RO, b"/params.txt", session=9)
    assert r.opcode == Op.ACK and r.session == 0 and r.size == 4
    assert struct.unpack("<I", r.data)[0] == len(want)
    (r,) = request(pair, 3, Op.OPEN_FILE_RO, b"params.txt")
    assert nak(r) == Err.NO_SESSIONS_AVAILABLE
    assert nak(request(pair, 4, Op.READ_FILE, size=16, session=1)[0]) == Err.INVALID_SESSION
    (r,) = request(pair, 5, Op.READ_FILE, offset=10, size=16)
    assert r.opcode == Op.ACK and r.data == want[10:26]
    assert nak(request(pair, 6, Op.READ_FILE, offset=len(want), size=16)[0]) == Err.EOF
    burst = request(pair, 7, Op.BURST_READ_FILE, size=MAX_DATA)
    assert [p.seq for p in burst] == list(range(8, 8 + len(burst)))
    data = burst[:-1]
    assert all(p.opcode == Op.ACK and p.req_opcode == Op.BURST_READ_FILE for p in data)
    assert b"".join(p.data for p in data) == want
    assert [p.offset for p in data] == list(range(0, len(want), MAX_DATA))
    assert nak(burst[-1]) == Err.EOF
    (r,) = request(pair, 100, Op.CALC_FILE_CRC32, b"/params.txt")
    assert struct.unpack("<I", r.data)[0] == crc32_px4(want)
    assert request(pair, 101, Op.TERMINATE_SESSION)[0].opcode == Op.ACK
    assert nak(request(pair, 102, Op.READ_FILE, size=16)[0]) == Err.INVALID_SESSION


def test_crc32_is_px4s_crc32part():
    # The reflected CRC-32 table from a zero seed, no inversions (this form gave the
    # CRC PX4 SITL answered for its etc/init.d-posix/rcS); it chains like crc32part:
    assert crc32_px4(b"") == 0
    assert crc32_px4(b"123456789") == 0x2DFD2D88
    assert crc32_px4(b"56789", crc32_px4(b"1234")) == crc32_px4(b"123456789")


def test_a_resent_request_gets_the_same_reply_without_running_twice(pair):
    (first,) = request(pair, 40, Op.OPEN_FILE_RO, b"/params.txt")
    (again,) = request(pair, 40, Op.OPEN_FILE_RO, b"/params.txt")  # the ack got lost
    assert first == again and again.opcode == Op.ACK  # not NO_SESSIONS_AVAILABLE


def test_idle_session_closes_after_10_s_and_reset_closes_it(pair):
    request(pair, 0, Op.OPEN_FILE_RO, b"/params.txt")
    pair.advance(pair.t + 11.0)
    assert request(pair, 1, Op.OPEN_FILE_RO, b"/params.txt")[0].opcode == Op.ACK
    assert request(pair, 2, Op.RESET_SESSIONS)[0].opcode == Op.ACK
    assert request(pair, 3, Op.OPEN_FILE_RO, b"/params.txt")[0].opcode == Op.ACK


def test_requests_for_another_system_or_component_are_ignored(pair):
    assert request(pair, 0, Op.LIST_DIRECTORY, b"/", target=(2, 1)) == []
    assert request(pair, 1, Op.LIST_DIRECTORY, b"/", target=(1, 50)) == []
    assert request(pair, 2, Op.LIST_DIRECTORY, b"/", target=(0, 0))[0].opcode == Op.ACK


def test_a_large_burst_ends_with_burst_complete_and_the_client_asks_for_the_rest():
    big = bytes(range(256)) * 400  # 102 kB
    codec = make_pair().client
    server = FtpServer(codec, VirtualFiles({"/big.bin": lambda: big}))

    def ask(seq, op, data=b"", offset=0, size=None):
        raw = Payload(seq, 0, op, len(data) if size is None else size, 0, 0, offset,
                      data).encode()
        msg = codec.file_transfer_protocol_encode(0, 1, 1, raw)
        msg._header.srcSystem, msg._header.srcComponent = CLIENT  # as if received
        return [Payload.decode(m.payload) for m in server.handle(msg, 0.0)]

    ask(0, Op.OPEN_FILE_RO, b"big.bin")
    got, offset, seq = b"", 0, 1
    while True:
        assert ask(seq, Op.BURST_READ_FILE, offset=offset, size=MAX_DATA) == []
        packets = [Payload.decode(m.payload) for m in server.poll(1e9)]
        assert server.next_timer_s() == float("inf")
        data = [p for p in packets if p.opcode == Op.ACK]
        got += b"".join(p.data for p in data)
        seq = packets[-1].seq + 1
        if packets[-1].opcode == Op.NAK:
            assert nak(packets[-1]) == Err.EOF
            break
        assert packets[-1].burst_complete == 1 and sum(p.size for p in data) > \
            BURST_CHUNK_BYTES
        offset = len(got)
    assert got == big
