"""Frames between the recorder and its worker process: a 4-byte little-endian length and a
pickle (parent and worker are one program on one machine; nothing else writes to the
pipes)."""

from __future__ import annotations

import pickle
import struct
from typing import Any, BinaryIO

_LEN = struct.Struct("<I")


def encode_frame(obj: Any) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _LEN.pack(len(data)) + data


def write_frame(stream: BinaryIO, obj: Any) -> None:
    stream.write(encode_frame(obj))
    stream.flush()


def read_frame(stream: BinaryIO) -> Any:
    """The next object, or None at end of file."""
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        return None
    (n,) = _LEN.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        return None
    return pickle.loads(data)
