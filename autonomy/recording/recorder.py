"""One recorder of what the vehicle saw and decided: an MCAP file and/or a live view.

:class:`Recorder` takes the runtime's flight-log records (:mod:`autonomy.runtime`) and the
online map's state, turns them into Foxglove messages (:mod:`autonomy.recording.messages`)
and logs them to the sinks of its own Foxglove SDK context: an MCAP file
(``RecorderConfig.mcap_path``) and/or a Foxglove WebSocket server (``view_port``; protocol
``foxglove.sdk.v1``), which Foxglove and Lichtblick connect to. ``uavnav fly``, ``uavnav
replay``, ``uavnav eval`` and ``uavnav demo`` all record through it.

The decision loop never waits for it: :meth:`Recorder.record` pickles the record and queues
it, :meth:`Recorder.map_state` queues a reference to the map; a feeder thread copies maps
into shared memory and writes the items down a pipe to a worker PROCESS
(:mod:`autonomy.recording.worker`), which converts and logs. A converting thread would not
do: its conversion holds Python's GIL, and the loop's next step waited for it for
milliseconds (bench/recording.py). A full queue drops the item and counts it
(``dropped``). A viewer that cannot keep up loses the oldest messages in the SDK's
per-client backlog (``message_backlog_size``), never the loop's time. ``worker="inline"``
converts in the caller (offline conversion of a flight log).

Channels (topic: schema, frame; counts per decision record that has an estimate):

=================  ==============================  ===================================
/tf                foxglove.FrameTransforms        map -> local_ned -> base_link, vehicle_enu
/scan              foxglove.LaserScan, base_link   the decision's scan; 1 when it had one
/vehicle           foxglove.SceneUpdate            the vehicle, velocity sent, 2 sigma; 1
/estimate          JSON (ESTIMATE_SCHEMA)          the estimate with its sigmas; 1
/setpoint          JSON (SETPOINT_SCHEMA)          asked and sent, speed, clearance; 1 per
                                                   decision record (also without estimate)
/plan              foxglove.SceneUpdate, local_ned path, subgoal, goals; 1 with a planner
/shield            foxglove.Log                    each decision the shield changed
/shield/markers    foxglove.SceneUpdate            the same, as a label over the vehicle
/map               foxglove.Grid, local_ned        the online map, every ``map_period_s``
/events            foxglove.Log                    every event record of the flight log
/layout            foxglove.SceneUpdate            the floor drawing, when one is given
=================  ==============================  ===================================

Every message is stamped on the vehicle clock (the record's ``t_s``); log times never go
backwards (an event stamped a little before the decision just logged takes its time).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.recording import messages as m
from autonomy.recording.frames import encode_frame

_END = encode_frame(None)  # the worker's end of input
MAP_STALE_S = 0.2
"""A map handed over this long ago (wall s) may already be updated by the next decision."""


@dataclass(frozen=True)
class _MapRef:
    handed_s: float  # time.monotonic() at the hand-off
    t_s: float
    log_odds: np.ndarray  # the navigator's own array: read, not copied, by the loop
    rest: tuple

log = logging.getLogger("uavnav.recording")

ESTIMATE_SCHEMA: dict[str, Any] = {
    "title": "uavnav.Estimate",
    "description": "the runtime's estimate, local NED: m, m/s, rad (yaw clockwise from north)",
    "type": "object",
    "properties": {k: {"type": "number"} for k in (
        "t_s", "north_m", "east_m", "v_north_m_s", "v_east_m_s", "speed_m_s", "yaw_rad",
        "yaw_rate_rad_s", "sigma_position_m", "sigma_velocity_m_s", "goal_distance_m")},
}
_FRD = {"type": "object", "properties": {k: {"type": "number"} for k in (
    "forward_m_s", "right_m_s", "yaw_rate_rad_s")}}
SETPOINT_SCHEMA: dict[str, Any] = {
    "title": "uavnav.Setpoint",
    "description": "one decision: the policy's setpoint (asked) and what was sent (body FRD, "
                   "m/s, rad/s clockwise), the shield's action, the nearest range of the scan",
    "type": "object",
    "properties": {
        "t_s": {"type": "number"}, "action": {"type": "integer"},
        "asked": _FRD, "sent": _FRD,
        "speed_asked_m_s": {"type": "number"}, "speed_sent_m_s": {"type": "number"},
        "clearance_m": {"type": "number"},
        "safety_action": {"type": "string"},
        "interventions": {"type": "array", "items": {"type": "string"}},
        "goal_index": {"type": "integer"},
    },
}

_WARNING_EVENTS = ("unreachable", "lost", "failsafe", "stall", "timeout", "hold", "collision")


@dataclass(frozen=True)
class RecorderConfig:
    """mcap_path: write an MCAP file here (None: none). view_port: serve the live view on
    this TCP port (None: no server; 0: any free port, see :attr:`Recorder.view_url`) bound to
    ``view_host`` (loopback by default). map_period_s: vehicle seconds between two maps.
    layout_period_s: the layout is sent again this often (a viewer that joins late gets it).
    queue_size: items waiting for the worker before one is dropped. backlog_size: messages
    the live server buffers per client (the oldest goes first). worker: "process" converts
    and writes in a child process (the loop only hands over the item: no contention for
    Python's GIL), "inline" in the caller (offline conversion, tests).
    start_timeout_s: wall seconds the worker may take to open its sinks."""

    mcap_path: Path | str | None = None
    view_port: int | None = None
    view_host: str = "127.0.0.1"
    map_period_s: float = 1.0
    layout_period_s: float = 5.0
    queue_size: int = 256
    backlog_size: int = 1024
    worker: str = "process"
    vehicle_radius_m: float = 0.3
    start_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if self.mcap_path is None and self.view_port is None:
            raise ValueError("RecorderConfig needs an mcap_path, a view_port or both")
        if self.view_port is not None and not (0 <= int(self.view_port) <= 65535):
            raise ValueError(f"RecorderConfig.view_port {self.view_port} is not a TCP port "
                             "(0-65535; 0 = any free port)")
        for name in ("map_period_s", "layout_period_s", "start_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RecorderConfig.{name} must be > 0, got {v}")
        if self.queue_size < 1 or self.backlog_size < 1:
            raise ValueError("RecorderConfig.queue_size and backlog_size must be >= 1")
        if self.worker not in ("process", "inline"):
            raise ValueError(f"RecorderConfig.worker must be 'process' or 'inline', got "
                             f"{self.worker!r}")


class Recorder:
    """See the module docstring. ``goals_ne_m`` are drawn until an ``offboard started``
    event names them; ``layout`` (see :func:`messages.layout_scene`) is the floor's drawing.
    Use as a context manager, or call :meth:`close`: it drains the queue and finishes the
    MCAP file. A sink that cannot be opened (a busy port, an unwritable path) raises
    ValueError here, before the flight."""

    def __init__(self, config: RecorderConfig, goals_ne_m=(), layout: dict | None = None
                 ) -> None:
        self.config = config
        self.counts: Counter[str] = Counter()
        self.dropped = 0
        self._map_due_s = -math.inf
        self._closed = False
        self._port: int | None = None
        goals = [list(map(float, g)) for g in goals_ne_m]
        self._inline: _Writer | None = None
        self._proc = None
        self._maps = None  # shared_map.MapWriter, made at the first map
        if config.worker == "inline":
            self._inline = _Writer(config, goals, layout)
            self._port = self._inline.port
            return
        import subprocess
        import sys

        from autonomy.recording.frames import read_frame, write_frame

        self._proc = subprocess.Popen([sys.executable, "-m", "autonomy.recording.worker"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._pending: deque = deque()
        self._wake = threading.Condition()
        self._done: dict[str, int] | None = None
        write_frame(self._proc.stdin, (config, goals, layout))
        reply: list = []
        reader = threading.Thread(target=lambda: reply.append(read_frame(self._proc.stdout)),
                                  daemon=True)
        reader.start()
        reader.join(config.start_timeout_s)
        if not reply or reply[0] is None:
            self._proc.kill()
            self._proc.wait()
            raise ValueError("the recorder's worker did not start within "
                             f"{config.start_timeout_s:g} s" if not reply else
                             "the recorder's worker exited at start (see its error above)")
        kind, value = reply[0]
        if kind == "error":
            self._proc.wait(10)
            raise ValueError(value)
        self._port = value
        self._feeder = threading.Thread(target=self._feed, name="uavnav-recorder-feed",
                                        daemon=True)
        self._feeder.start()

    # ------------------------------------------------------------ the loop's side
    @property
    def view_url(self) -> str | None:
        """ws://HOST:PORT of the live view (None without one)."""
        if self._port is None:
            return None
        return f"ws://{self.config.view_host}:{self._port}"

    def record(self, record: dict[str, Any]) -> None:
        """A flight-log record (decision or event); returns at once."""
        self._put(("record", record))

    def wants_map(self, t_s: float) -> bool:
        """True when a map is due at vehicle time ``t_s`` (every ``map_period_s``)."""
        return t_s >= self._map_due_s

    def map_state(self, t_s: float, log_odds: np.ndarray, origin_ne_m, resolution_m: float,
                  free_below: float, occupied_above: float) -> None:
        """The online map at ``t_s``: its log-odds grid (rows north, columns east). The
        feeder thread copies it into shared memory (:mod:`autonomy.recording.shared_map`;
        numpy releases the GIL for the copy) at once, well before the next decision updates
        the map; the worker classifies the cells. A map the feeder reaches later than
        ``MAP_STALE_S`` after the hand-off may be half updated: it is dropped (counted)."""
        self._map_due_s = t_s + self.config.map_period_s
        rest = (np.array(origin_ne_m, dtype=float), float(resolution_m), float(free_below),
                float(occupied_above))
        if self._inline is not None:
            self._put(("map", (t_s, np.asarray(log_odds), *rest)))
            return
        if self._closed:
            raise RuntimeError("the recorder is closed")
        self._enqueue(_MapRef(time.monotonic(), t_s, log_odds, rest))

    def map_snapshot(self, t_s: float, snapshot: dict[str, Any]) -> None:
        """A flight log's ``planner map`` snapshot (:meth:`Navigator.snapshot`)."""
        self._map_due_s = t_s + self.config.map_period_s
        self._put(("snapshot", (t_s, snapshot)))

    def _put(self, item) -> None:
        if self._closed:
            raise RuntimeError("the recorder is closed")
        if self._inline is not None:
            self._inline.handle(item)
            return
        # pickled here, not on the feeder thread: a feeder that pickles holds the GIL the
        # loop needs next; writing the bytes releases it
        self._enqueue(encode_frame(item))

    def _enqueue(self, frame: bytes | _MapRef) -> None:
        """Hand ``frame`` to the feeder, or drop and count it when the queue is full."""
        with self._wake:
            if len(self._pending) >= self.config.queue_size:
                self.dropped += 1
                return
            self._pending.append(frame)
            self._wake.notify()

    def _feed(self) -> None:
        """The feeder thread: writes the pickled items to the worker's stdin (the write
        releases the GIL; a slow worker blocks this thread, never the loop)."""
        stdin = self._proc.stdin
        while True:
            with self._wake:
                while not self._pending:
                    self._wake.wait()
                frame = self._pending.popleft()
            if isinstance(frame, _MapRef):
                frame = self._map_frame(frame)
                if frame is None:
                    continue
            try:
                stdin.write(frame)
                stdin.flush()
            except (BrokenPipeError, OSError):
                log.error("recorder: the worker is gone; the rest of the flight is not recorded")
                return
            if frame is _END:
                return

    def _map_frame(self, ref: _MapRef) -> bytes | None:
        """On the feeder thread: the map into shared memory, and the frame that names it."""
        if time.monotonic() - ref.handed_s > MAP_STALE_S:
            self.dropped += 1
            return None
        if self._maps is None:
            from autonomy.recording.shared_map import MapWriter

            self._maps = MapWriter()
        name, shape, seq = self._maps.write(ref.log_odds)
        return encode_frame(("map_shared", (ref.t_s, name, shape, seq, *ref.rest)))

    def close(self) -> None:
        """Drain the queue, stop the live server and finish the MCAP file; the worker's
        message counts per topic land in :attr:`counts`."""
        if self._closed:
            return
        self._closed = True
        if self._inline is not None:
            self.counts.update(self._inline.close())
            return
        from autonomy.recording.frames import read_frame

        with self._wake:
            self._pending.append(_END)
            self._wake.notify()
        self._feeder.join(60)
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        reply: list = []
        reader = threading.Thread(target=lambda: reply.append(read_frame(self._proc.stdout)),
                                  daemon=True)
        reader.start()
        reader.join(60)
        if reply and reply[0] is not None and reply[0][0] == "done":
            self.counts.update(reply[0][1])
        else:
            log.error("recorder: the worker did not finish within 60 s; the MCAP file may "
                      "be incomplete")
        try:
            self._proc.wait(10)
        except Exception:
            self._proc.kill()
        if self._maps is not None:
            self._maps.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Writer:
    """Converts items to messages and logs them to its Foxglove context's sinks."""

    def __init__(self, config: RecorderConfig, goals: list, layout: dict | None) -> None:
        import foxglove
        from foxglove import channels as ch

        self.config = config
        self._ctx = foxglove.Context()
        self._writer = None
        self._server = None
        self.counts: Counter[str] = Counter()
        if config.mcap_path is not None:
            path = Path(config.mcap_path)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self._ctx)
            except Exception as exc:
                raise ValueError(f"cannot write the recording {path}: {exc}") from None
        if config.view_port is not None:
            try:
                self._server = foxglove.start_server(
                    name="uavnav", host=config.view_host, port=int(config.view_port),
                    context=self._ctx, message_backlog_size=config.backlog_size)
            except Exception as exc:  # the SDK raises its own error type for a busy port
                if self._writer is not None:
                    self._writer.close()
                raise ValueError(f"cannot serve the live view on {config.view_host}:"
                                 f"{config.view_port}: {exc}; pick another port (--view "
                                 "PORT)") from None
        c = self._ctx
        self._ch = {
            "/tf": ch.FrameTransformsChannel("/tf", context=c),
            "/scan": ch.LaserScanChannel("/scan", context=c),
            "/vehicle": ch.SceneUpdateChannel("/vehicle", context=c),
            "/plan": ch.SceneUpdateChannel("/plan", context=c),
            "/map": ch.GridChannel("/map", context=c),
            "/shield": ch.LogChannel("/shield", context=c),
            "/shield/markers": ch.SceneUpdateChannel("/shield/markers", context=c),
            "/events": ch.LogChannel("/events", context=c),
            "/layout": ch.SceneUpdateChannel("/layout", context=c),
            "/estimate": foxglove.Channel("/estimate", schema=ESTIMATE_SCHEMA, context=c),
            "/setpoint": foxglove.Channel("/setpoint", schema=SETPOINT_SCHEMA, context=c),
        }
        self._goals = goals
        self._goal_index = 0
        self._layout = layout
        self._layout_sent_s = -math.inf
        self._path: list | None = None
        self._last_ns = 0
        self._maps = None  # shared_map.MapReader, made at the first shared map
        self.maps_dropped = 0

    @property
    def port(self) -> int | None:
        return None if self._server is None else int(self._server.port)

    def close(self) -> Counter[str]:
        if self._maps is not None:
            self._maps.close()
        if self._writer is not None:
            self._writer.close()
        if self._server is not None:
            self._server.stop()
        return self.counts

    def _log(self, topic: str, msg: Any, t_s: float) -> None:
        ns = max(int(round(max(t_s, 0.0) * 1e9)), self._last_ns)
        self._last_ns = ns
        self._ch[topic].log(msg, log_time=ns)
        self.counts[topic] += 1

    def handle(self, item) -> None:
        kind, payload = item
        if kind == "record":
            if "event" in payload:
                self._event(payload)
            else:
                self._decision(payload)
        elif kind == "map":
            t_s, lo, origin, res, free_below, occupied_above = payload
            cells = m.occupancy_cells(lo, free_below, occupied_above)
            self._log("/map", m.grid(t_s, cells, origin, res), t_s)
        elif kind == "map_shared":
            t_s, name, shape, seq, origin, res, free_below, occupied_above = payload
            if self._maps is None:
                from autonomy.recording.shared_map import MapReader

                self._maps = MapReader()
            lo = self._maps.read(name, shape, seq)
            if lo is None:  # overwritten by a newer map before it was read: that one comes
                self.maps_dropped += 1
                return
            self._log("/map", m.grid(t_s, m.occupancy_cells(lo, free_below, occupied_above),
                                     origin, res), t_s)
        elif kind == "snapshot":
            t_s, snap = payload
            self._log("/map", m.grid(t_s, m.snapshot_cells(snap), snap["origin_ne_m"],
                                     float(snap["resolution_m"])), t_s)

    def _t(self, rec: dict[str, Any]) -> float:
        t = rec.get("t_s")
        return float(t) if isinstance(t, int | float) and math.isfinite(t) else self._last_ns / 1e9

    def _event(self, rec: dict[str, Any]) -> None:
        t = self._t(rec)
        text = str(rec["event"])
        if text == "planner map" and isinstance(rec.get("map"), dict):
            return  # the map is recorded through map_state / map_snapshot at its own rate
        if rec.get("goals_ne_m"):
            self._goals = [list(map(float, g)) for g in rec["goals_ne_m"]]
        level = "warning" if any(w in text for w in _WARNING_EVENTS) else "info"
        self._log("/events", m.log(t, text, level), t)

    def _decision(self, rec: dict[str, Any]) -> None:
        t = self._t(rec)
        self._goal_index = int(rec.get("goal_index", self._goal_index))
        if self._layout is not None and t - self._layout_sent_s >= self.config.layout_period_s:
            self._layout_sent_s = t
            self._log("/layout", m.layout_scene(t, self._layout), t)
        est = rec.get("estimate")
        asked = list(rec.get("policy_setpoint") or [])  # [forward, yaw rate(, right)]
        asked += [0.0] * (3 - len(asked))  # logs before the holonomic table had no right
        sp = rec.get("setpoint") or [0.0, 0.0]
        sent_fr = rec.get("sent_m_s") or [sp[0], rec.get("right_m_s") or 0.0]
        sent = (float(sent_fr[0]), float(sent_fr[1]), float(sp[1]))
        scan = rec.get("scan")
        if est is not None:
            self._log("/tf", m.frames(t, est), t)
            self._log("/vehicle", m.vehicle(t, est, sent, self.config.vehicle_radius_m), t)
            self._log("/estimate", {
                "t_s": t, **{k: float(v) for k, v in est.items() if v is not None},
                "speed_m_s": math.hypot(est["v_north_m_s"], est["v_east_m_s"]),
                "goal_distance_m": float(rec.get("goal_distance_m") or 0.0)}, t)
        if scan is not None:
            self._log("/scan", m.laser_scan(scan), t)
        clearance = None
        if scan is not None:
            r = np.array(m.scan_ranges_m(scan))
            r = r[np.isfinite(r)]
            clearance = float(r.min()) if r.size else None
        setpoint = {
            "t_s": t,
            "asked": {"forward_m_s": float(asked[0]), "right_m_s": float(asked[2]),
                      "yaw_rate_rad_s": float(asked[1])},
            "sent": {"forward_m_s": sent[0], "right_m_s": sent[1], "yaw_rate_rad_s": sent[2]},
            "speed_asked_m_s": math.hypot(asked[0], asked[2]),
            "speed_sent_m_s": math.hypot(sent[0], sent[1]),
            "safety_action": str(rec.get("safety_action", "")),
            "interventions": list(rec.get("interventions") or []),
            "goal_index": self._goal_index}
        # fields without a value are left out (viewers refuse "null" types in a schema)
        if rec.get("action") is not None:
            setpoint["action"] = int(rec["action"])
        if clearance is not None:
            setpoint["clearance_m"] = clearance
        self._log("/setpoint", setpoint, t)
        planner = rec.get("planner")
        if planner is not None:
            if planner.get("path_ne_m"):
                self._path = planner["path_ne_m"]
            if planner.get("status") not in (None, "path"):
                self._path = None if planner.get("subgoal_ne_m") is None else self._path
            self._log("/plan", m.plan(t, self._path, planner.get("subgoal_ne_m"), self._goals,
                                      self._goal_index), t)
        inter = list(rec.get("interventions") or [])
        if inter:
            reasons = [str(r) for r in rec.get("reasons") or []]
            self._log("/shield", m.log(t, f"{rec.get('safety_action')}: {', '.join(inter)}"
                                       + (f" ({'; '.join(reasons)})" if reasons else ""),
                                       "warning", "shield"), t)
            self._log("/shield/markers", m.shield_marker(t, inter), t)


def record_flight_log(records: list[dict[str, Any]], mcap_path: Path | str,
                      layout: dict | None = None, map_period_s: float = 1.0) -> Counter[str]:
    """Write a flight log's records (decisions, events and its ``planner map`` snapshots)
    to an MCAP file; returns the messages written per topic."""
    rec = Recorder(RecorderConfig(mcap_path=mcap_path, worker="inline",
                                  map_period_s=map_period_s), layout=layout)
    with rec:
        for r in records:
            if r.get("event") == "planner map" and isinstance(r.get("map"), dict):
                rec.map_snapshot(float(r["t_s"]), r["map"])
            else:
                rec.record(r)
    return rec.counts
