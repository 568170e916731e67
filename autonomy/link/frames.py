"""MAVLink frame headers without decoding the payload: enough to tell who sent a frame,
whether it is a second copy, and which component a HEARTBEAT calls the autopilot.

Wire formats (mavlink.io "Packet Serialization"): MAVLink 2 = 0xFD, len, incompat flags,
compat flags, seq, sysid, compid, msgid (3 bytes, little-endian), payload (len bytes, trailing
zeros truncated), checksum (2), signature (13, when incompat flag 0x01); MAVLink 1 = 0xFE,
len, seq, sysid, compid, msgid (1), payload, checksum (2). Bytes that start no frame are
skipped up to the next start marker, as a parser resynchronises.
"""

from __future__ import annotations

from dataclasses import dataclass

MAVLINK2_MAGIC = 0xFD
MAVLINK1_MAGIC = 0xFE
MAVLINK_IFLAG_SIGNED = 0x01
MSG_ID_HEARTBEAT = 0


@dataclass(frozen=True)
class FrameHeader:
    """One frame of a datagram: its header fields and its bytes ``data[start:end]``.
    ``payload`` is as sent (MAVLink 2 may have truncated trailing zero bytes)."""

    seq: int
    system_id: int
    component_id: int
    msg_id: int
    checksum: int
    payload: bytes
    start: int
    end: int

    def heartbeat_autopilot(self) -> tuple[int, int] | None:
        """(MAV_TYPE, MAV_AUTOPILOT) of a HEARTBEAT frame, None for other messages.
        Wire order of HEARTBEAT: custom_mode u32, type u8, autopilot u8, ..."""
        if self.msg_id != MSG_ID_HEARTBEAT:
            return None
        p = self.payload + bytes(9)
        return p[4], p[5]


def split_frames(data: bytes) -> tuple[list[FrameHeader], int]:
    """The complete frames in ``data`` and the number of bytes that belong to none."""
    frames: list[FrameHeader] = []
    i, n, junk = 0, len(data), 0
    while i < n:
        magic = data[i]
        if magic == MAVLINK2_MAGIC and i + 10 <= n:
            length = data[i + 1]
            signed = data[i + 2] & MAVLINK_IFLAG_SIGNED
            end = i + 10 + length + 2 + (13 if signed else 0)
            if end <= n:
                crc_at = i + 10 + length
                frames.append(FrameHeader(
                    seq=data[i + 4], system_id=data[i + 5], component_id=data[i + 6],
                    msg_id=data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16,
                    checksum=data[crc_at] | data[crc_at + 1] << 8,
                    payload=bytes(data[i + 10:crc_at]), start=i, end=end))
                i = end
                continue
        elif magic == MAVLINK1_MAGIC and i + 6 <= n:
            length = data[i + 1]
            end = i + 6 + length + 2
            if end <= n:
                crc_at = i + 6 + length
                frames.append(FrameHeader(
                    seq=data[i + 2], system_id=data[i + 3], component_id=data[i + 4],
                    msg_id=data[i + 5], checksum=data[crc_at] | data[crc_at + 1] << 8,
                    payload=bytes(data[i + 6:crc_at]), start=i, end=end))
                i = end
                continue
        junk += 1
        i += 1
    return frames, junk
