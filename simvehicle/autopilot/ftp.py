"""MAVLink FTP server (FILE_TRANSFER_PROTOCOL) as PX4's MavlinkFTP answers it, sans I/O.

One :class:`FtpServer` per link, as PX4 runs one MavlinkFTP per MAVLink instance:
``handle(msg, now_s)`` takes a decoded FILE_TRANSFER_PROTOCOL request and returns the
replies, ``poll(now_s)`` returns the burst-read packets due (paced, see
:data:`BURST_PACKETS_PER_TICK`) and ``next_timer_s()`` says when the next ones are due.

Payload (251 bytes, little endian): seq_number u16, session u8, opcode u8, size u8,
req_opcode u8, burst_complete u8, padding u8, offset u32, data[239]. A reply is the request
with seq_number + 1, opcode ACK (128) or NAK (129) and req_opcode = the request's opcode;
the rest of the header is kept (a NAK keeps the request's session, so clients that route
replies by session get it). A NAK carries one error byte (:class:`Err`), or two when it is
FAIL_ERRNO (errno second). Replies go to the requester's system and component.

What PX4 does and this server does too: one session (id 0; a second open is
NO_SESSIONS_AVAILABLE, a session idle for 10 s is closed); ReadFile / BurstReadFile /
TerminateSession on another session id are INVALID_SESSION; reading at or past the end is
EOF; a burst sends the file from the offset in 239-byte packets and ends with a NAK EOF, or
with burst_complete = 1 after about 35 kB (the client asks for the rest); a resent request
(same seq_number as the one last answered, same requester) gets the last small reply again
without running twice; a ListDirectory page holds as many entries as fit ("F<name>\\t<size>",
"D<name>", "S" for "." and ".." as on Linux), the page after the last is a NAK EOF; a path
with a ".." component is FILE_PROTECTED; an unknown opcode (ArduPilot's
ListDirectoryWithTime 16 included) is UNKNOWN_COMMAND; CalcFileCRC32 is PX4's crc32part (the
reflected CRC-32 table from a zero seed, no final inversion).

What differs: the file system is virtual and read only (:class:`VirtualFiles`), so every
write operation (create, write, remove, mkdir, rmdir, truncate, rename) is FILE_PROTECTED,
as PX4 answers a write outside its writable storage. It holds ``/params.txt``, the current
parameters in QGroundControl's parameter-file format, made when the file is opened. There is
no ``@PARAM/param.pck`` (ArduPilot's packed parameter file): PX4 has none either and answers
FILE_NOT_FOUND, after which MAVProxy falls back to PARAM_REQUEST_LIST at once; serving one
would make MAVProxy treat every parameter as REAL32 and send INT32 ones with the wrong type.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251
MAX_DATA = PAYLOAD_LEN - HEADER.size  # 239, PX4's kMaxDataLength
SESSION_IDLE_S = 10.0
"""PX4 closes a session without activity for this long."""
BURST_CHUNK_BYTES = 35000
"""A burst ends with burst_complete = 1 once it has sent more than this (PX4's figure)."""
BURST_PACKETS_PER_TICK = 20
BURST_TICK_S = 0.005
"""Burst pacing: this many packets every tick (4000 packets/s, ~0.9 MB/s), so that a
client's UDP receive buffer is not flooded."""
ENOENT, EISDIR = 2, 21


class Op(IntEnum):
    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class Err(IntEnum):
    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


_WRITE_OPS = frozenset({Op.CREATE_FILE, Op.WRITE_FILE, Op.REMOVE_FILE, Op.CREATE_DIRECTORY,
                        Op.REMOVE_DIRECTORY, Op.OPEN_FILE_WO, Op.TRUNCATE_FILE, Op.RENAME})


@dataclass
class Payload:
    """FILE_TRANSFER_PROTOCOL.payload decoded; ``data`` holds ``size`` bytes."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @classmethod
    def decode(cls, raw) -> Payload:
        raw = bytes(bytearray(raw))[:PAYLOAD_LEN].ljust(PAYLOAD_LEN, b"\0")
        seq, session, opcode, size, req, burst, _pad, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req, burst, offset,
                   raw[HEADER.size:HEADER.size + min(size, MAX_DATA)])

    def encode(self) -> list[int]:
        head = HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, self.size,
                           self.req_opcode, self.burst_complete, 0, self.offset & 0xFFFFFFFF)
        return list((head + self.data[:MAX_DATA]).ljust(PAYLOAD_LEN, b"\0"))

    def path(self) -> str:
        """The data as a NUL-terminated path (PX4's _data_as_cstring)."""
        return self.data.split(b"\0", 1)[0].decode("ascii", errors="replace")


def crc32_px4(data: bytes, crc: int = 0) -> int:
    """PX4's crc32part: reflected CRC-32 table, seed ``crc``, no inversions (zlib's
    crc32 inverts before and after; inverting around it cancels that)."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


class VirtualFiles:
    """A read-only tree: absolute paths -> a function giving the file's bytes (called when
    the file is opened, listed or checksummed). Directories are the paths' parents."""

    def __init__(self, files: Mapping[str, Callable[[], bytes]]) -> None:
        self._files = {_norm(p): f for p, f in files.items()}
        dirs = {""}
        for p in self._files:
            parts = p.split("/")
            dirs.update("/".join(parts[:i]) for i in range(1, len(parts)))
        self._dirs = dirs

    def is_dir(self, path: str) -> bool:
        return _norm(path) in self._dirs

    def read(self, path: str) -> bytes | None:
        f = self._files.get(_norm(path))
        return None if f is None else bytes(f())

    def entries(self, path: str) -> list[tuple[str, str, int]]:
        """(kind 'F'/'D', name, size) of a directory's children, names sorted."""
        base = _norm(path)
        prefix = base + "/" if base else ""
        out = {}
        for p, f in self._files.items():
            if p.startswith(prefix):
                rest = p[len(prefix):]
                name, _, below = rest.partition("/")
                out[name] = ("D", name, 0) if below else ("F", name, len(f()))
        return [out[k] for k in sorted(out)]


def _norm(path: str) -> str:
    return "/".join(part for part in path.split("/") if part not in ("", "."))


def _has_dotdot(path: str) -> bool:
    return ".." in path.split("/")


@dataclass
class _Session:
    content: bytes
    last_s: float
    stream_offset: int | None = None  # a burst in progress: the next offset
    stream_seq: int = 0
    stream_sent: int = 0
    stream_target: tuple[int, int] = (0, 0)
    next_burst_s: float = 0.0


class FtpServer:
    """One link's MAVLink FTP server (see the module doc). ``codec`` is a pymavlink MAVLink
    instance used only to build messages."""

    def __init__(self, codec, files: VirtualFiles) -> None:
        self.codec = codec
        self.files = files
        self._session: _Session | None = None
        self._last_reply: tuple[int, tuple[int, int], list[int]] | None = None
        self.requests = 0

    # ----------------------------------------------------------------- public
    def handle(self, msg, now_s: float) -> list:
        """Replies to one FILE_TRANSFER_PROTOCOL request (targets checked by the caller)."""
        self.requests += 1
        self._expire(now_s)
        req = Payload.decode(msg.payload)
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        last = self._last_reply
        if last is not None and (req.seq + 1) & 0xFFFF == last[0] and src == last[1]:
            return [self._message(src, last[2])]  # the reply got lost: send it again
        if self._session is not None:
            self._session.last_s = now_s
        rep = Payload(req.seq, req.session, req.opcode, req.size, req.req_opcode,
                      req.burst_complete, req.offset, req.data)
        err, errno = self._work(req, rep, src, now_s)
        rep.seq = (req.seq + 1) & 0xFFFF
        rep.req_opcode = req.opcode
        if err == Err.NONE:
            rep.opcode = Op.ACK
        else:
            rep.opcode = Op.NAK
            if err == Err.FAIL_ERRNO and errno == ENOENT:
                err = Err.FILE_NOT_FOUND
            rep.data = bytes([err, errno]) if err == Err.FAIL_ERRNO else bytes([err])
            rep.size = len(rep.data)
        self._last_reply = None
        if req.opcode == Op.BURST_READ_FILE and err == Err.NONE:
            return []  # the burst packets come from poll()
        raw = rep.encode()
        if rep.size <= 4 and not (rep.opcode == Op.NAK and
                                  rep.data[:1] == bytes([Err.NO_SESSIONS_AVAILABLE])):
            self._last_reply = (rep.seq, src, raw)
        return [self._message(src, raw)]

    def poll(self, now_s: float) -> list:
        """Burst packets due by ``now_s``."""
        s = self._session
        out: list = []
        while s is not None and s.stream_offset is not None and s.next_burst_s <= now_s:
            for _ in range(BURST_PACKETS_PER_TICK):
                out.append(self._burst_packet(s))
                if s.stream_offset is None:
                    break
            s.next_burst_s += BURST_TICK_S
            s.last_s = now_s
        return out

    def next_timer_s(self) -> float:
        s = self._session
        if s is None or s.stream_offset is None:
            return float("inf")
        return s.next_burst_s

    @property
    def session_open(self) -> bool:
        return self._session is not None

    # ----------------------------------------------------------------- work
    def _work(self, req: Payload, rep: Payload, src: tuple[int, int],
              now_s: float) -> tuple[Err, int]:
        if req.size > MAX_DATA:
            return Err.INVALID_DATA_SIZE, 0
        op = req.opcode
        if op == Op.NONE:
            return Err.NONE, 0
        if op == Op.TERMINATE_SESSION:
            if req.session != 0 or self._session is None:
                return Err.INVALID_SESSION, 0
            self._session = None
            rep.size, rep.data = 0, b""
            return Err.NONE, 0
        if op == Op.RESET_SESSIONS:
            self._session = None
            rep.size, rep.data = 0, b""
            return Err.NONE, 0
        if op == Op.LIST_DIRECTORY:
            return self._list(req, rep)
        if op == Op.OPEN_FILE_RO:
            return self._open(req, rep, now_s)
        if op == Op.READ_FILE:
            s = self._session
            if req.session != 0 or s is None:
                return Err.INVALID_SESSION, 0
            if req.offset >= len(s.content):
                return Err.EOF, 0
            rep.data = s.content[req.offset:req.offset + req.size]
            rep.size = len(rep.data)
            return Err.NONE, 0
        if op == Op.BURST_READ_FILE:
            s = self._session
            if req.session != 0 or s is None:
                return Err.INVALID_SESSION, 0
            s.stream_offset = req.offset
            s.stream_seq = (req.seq + 1) & 0xFFFF
            s.stream_sent = 0
            s.stream_target = src
            s.next_burst_s = now_s
            return Err.NONE, 0
        if op == Op.CALC_FILE_CRC32:
            content, err = self._file(req)
            if content is None:
                return err
            rep.data = struct.pack("<I", crc32_px4(content))
            rep.size = 4
            return Err.NONE, 0
        if op in _WRITE_OPS:
            return Err.FILE_PROTECTED, 0
        return Err.UNKNOWN_COMMAND, 0

    def _file(self, req: Payload) -> tuple[bytes | None, tuple[Err, int]]:
        """The content of the file a request names, or None and PX4's error for it."""
        path = req.path()
        if _has_dotdot(path):
            return None, (Err.FILE_PROTECTED, 0)
        content = self.files.read(path)
        if content is None:
            return None, ((Err.FAIL_ERRNO, EISDIR) if self.files.is_dir(path) else
                          (Err.FAIL_ERRNO, ENOENT))
        return content, (Err.NONE, 0)

    def _open(self, req: Payload, rep: Payload, now_s: float) -> tuple[Err, int]:
        if self._session is not None:
            return Err.NO_SESSIONS_AVAILABLE, 0
        content, err = self._file(req)
        if content is None:
            return err
        self._session = _Session(content, now_s)
        rep.session = 0
        rep.data = struct.pack("<I", len(content))
        rep.size = 4
        return Err.NONE, 0

    def _list(self, req: Payload, rep: Payload) -> tuple[Err, int]:
        path = req.path()
        if _has_dotdot(path):
            return Err.FILE_PROTECTED, 0
        if not self.files.is_dir(path):
            return Err.FILE_NOT_FOUND, 0
        dirents = [b"S", b"S"]  # "." and "..", as readdir gives them
        for kind, name, size in self.files.entries(path):
            text = f"{name}\t{size}" if kind == "F" else name
            dirents.append(kind.encode() + text.encode("ascii", errors="replace"))
        data = b""
        for entry in dirents[req.offset:]:
            if len(data) + len(entry) + 1 > MAX_DATA:
                break
            data += entry + b"\0"
        if not data:
            return Err.EOF, 0
        rep.data, rep.size = data, len(data)
        return Err.NONE, 0

    def _burst_packet(self, s: _Session):
        offset = s.stream_offset
        assert offset is not None
        p = Payload(s.stream_seq, 0, Op.ACK, 0, Op.BURST_READ_FILE, 0, offset, b"")
        s.stream_seq = (s.stream_seq + 1) & 0xFFFF
        if offset >= len(s.content):
            p.opcode, p.data, p.size = Op.NAK, bytes([Err.EOF]), 1
            s.stream_offset = None
        else:
            p.data = s.content[offset:offset + MAX_DATA]
            p.size = len(p.data)
            s.stream_offset = offset + p.size
            s.stream_sent += p.size
            if s.stream_sent > BURST_CHUNK_BYTES:
                p.burst_complete = 1
                s.stream_offset = None
        return self._message(s.stream_target, p.encode())

    def _expire(self, now_s: float) -> None:
        s = self._session
        if s is not None and now_s - s.last_s > SESSION_IDLE_S:
            self._session = None
            self._last_reply = None

    def _message(self, target: tuple[int, int], raw: list[int]):
        return self.codec.file_transfer_protocol_encode(0, target[0], target[1], raw)
