"""Read a MAVLink telemetry log (.tlog) strictly: every byte accounted for, or an error.

A .tlog (QGroundControl, MAVProxy, and the links in this package) is a sequence of records,
each an 8-byte big-endian timestamp (microseconds since the Unix epoch, when the message was
received) followed by one MAVLink packet exactly as it arrived:

* MAVLink 2: ``0xFD``, payload length, incompat flags, compat flags, seq, system, component,
  message id (3 bytes, little-endian), payload, CRC (2), signature (13 when incompat flag 1);
* MAVLink 1: ``0xFE``, payload length, seq, system, component, message id, payload, CRC (2).

pymavlink's own tlog reader resynchronises silently after damage, which hides a corrupted or
truncated log. :func:`read_tlog` instead raises :class:`TlogError` naming the byte offset of
the first record it cannot read and what is wrong there, before the caller has used any of
it. Messages whose id the dialect does not know are counted (their CRC cannot be checked)
and skipped; every known message is CRC-checked.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE
_STAMP = struct.Struct(">Q")
_SIGNATURE_LEN = 13


class TlogError(ValueError):
    """The tlog cannot be read; ``offset`` is the byte offset of the bad record."""

    def __init__(self, path: Path, offset: int, what: str, good: int) -> None:
        self.path, self.offset, self.good = path, offset, good
        super().__init__(
            f"{path}: byte offset {offset}: {what} (after {good} good messages); the file is "
            "corrupted or truncated there. Pass allow_truncated (uavnav replay "
            "--allow-truncated) to use the messages before it when the damage is at the end")


@dataclass(frozen=True)
class TlogMessage:
    """One decoded message, its receive time (Unix seconds) and its record's byte offset."""

    wall_s: float
    offset: int
    msg: Any


@dataclass
class Tlog:
    """The messages of one tlog in file order; ``unknown`` counts skipped unknown ids;
    ``truncated_at`` is the offset of a damaged tail that was left out (allow_truncated)."""

    path: Path
    messages: list[TlogMessage] = field(default_factory=list)
    unknown: int = 0
    truncated_at: int | None = None
    truncation_reason: str | None = None


def _frame_length(buf: bytes, pos: int) -> int | str:
    """Length of the MAVLink packet at ``pos`` or the reason it cannot be one."""
    if pos >= len(buf):
        return "record ends after its timestamp"
    magic = buf[pos]
    if magic == _MAGIC_V2:
        if pos + 10 > len(buf):
            return "MAVLink 2 header cut short"
        signed = buf[pos + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
        return 10 + buf[pos + 1] + 2 + (_SIGNATURE_LEN if signed else 0)
    if magic == _MAGIC_V1:
        if pos + 6 > len(buf):
            return "MAVLink 1 header cut short"
        return 6 + buf[pos + 1] + 2
    return f"expected a MAVLink packet start (0xFD or 0xFE) after the timestamp, found 0x{magic:02X}"


def _message_id(buf: bytes, pos: int) -> int:
    if buf[pos] == _MAGIC_V2:
        return buf[pos + 7] | buf[pos + 8] << 8 | buf[pos + 9] << 16
    return buf[pos + 5]


def read_tlog(path: str | Path, *, allow_truncated: bool = False,
              message_ids: frozenset[int] | set[int] | None = None) -> Tlog:
    """Decode every record of ``path``; raises :class:`TlogError` at the first bad one.

    ``allow_truncated``: a damaged record is taken as the end of the log (a recorder killed
    mid-write); the messages before it are returned and ``truncated_at`` says where.
    ``message_ids``: decode (and CRC-check) only messages with these ids; the others are
    framed, length-checked and skipped (a fast read of a few message types).
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the tlog: {exc}") from None
    mav = mavlink2.MAVLink(None)
    out = Tlog(path)
    pos = 0
    while pos < len(buf):
        record = pos
        problem: str | None = None
        if pos + _STAMP.size > len(buf):
            problem = f"{len(buf) - pos} bytes left, too few for a record timestamp"
        else:
            stamp_us = _STAMP.unpack_from(buf, pos)[0]
            pos += _STAMP.size
            size = _frame_length(buf, pos)
            if isinstance(size, str):
                problem = size
            elif pos + size > len(buf):
                problem = f"packet of {size} bytes cut short: only {len(buf) - pos} bytes left"
            elif message_ids is not None and _message_id(buf, pos) not in message_ids:
                pos += size
                continue
            else:
                try:
                    msg = mav.decode(bytearray(buf[pos : pos + size]))
                except mavlink2.MAVError as exc:
                    problem = f"undecodable MAVLink packet: {exc}"
                else:
                    pos += size
                    if isinstance(msg, mavlink2.MAVLink_unknown):
                        out.unknown += 1
                    else:
                        out.messages.append(TlogMessage(stamp_us / 1e6, record, msg))
                    continue
        if not allow_truncated:
            raise TlogError(path, record, problem, len(out.messages))
        out.truncated_at, out.truncation_reason = record, problem
        break
    if not out.messages:
        raise TlogError(path, 0, "no MAVLink message in the file", 0)
    return out
