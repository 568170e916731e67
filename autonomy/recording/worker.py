"""The recorder's worker process: ``python -m autonomy.recording.worker``.

Started by :class:`autonomy.recording.Recorder` with pipes on stdin and stdout. Frames on both
are a 4-byte little-endian length and a pickle (parent and worker are one program on one
machine; nothing else writes to these pipes). stdin: first ``(config, goals, layout)``, then
items (``("record", dict)``, ``("map", ...)``, ``("snapshot", ...)``), then None (or end of
file: the parent is gone) to finish. stdout: ``("ready", port)`` or ``("error", message)``
once the sinks are open, and ``("done", counts)`` after the MCAP file is finished.

Ctrl-C and SIGTERM go to the whole process group; the parent finishes the recording (it
needs the worker for that), so the worker ignores them.
"""

from __future__ import annotations

import logging
import signal
import sys

log = logging.getLogger("uavnav.recording")


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    from autonomy.recording.frames import read_frame, write_frame
    from autonomy.recording.recorder import _Writer

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    start = read_frame(inp)
    if start is None:
        return 1
    config, goals, layout = start
    try:
        writer = _Writer(config, goals, layout)
    except Exception as exc:  # a busy port, an unwritable file: said before the flight
        write_frame(out, ("error", str(exc)))
        return 1
    write_frame(out, ("ready", writer.port))
    while True:
        item = read_frame(inp)
        if item is None:
            break
        try:
            writer.handle(item)
        except Exception:  # a bad record must not end the recording
            log.exception("recorder: could not record %s", item[0])
    counts = dict(writer.close())
    try:
        write_frame(out, ("done", counts))
    except BrokenPipeError:  # the parent is gone; the file is finished anyway
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
