"""Mission storage and the MAVLink mission protocol (upload, download, clear, set current).

Sans-I/O like the rest of the autopilot: :meth:`MissionProtocol.handle` takes one decoded
message with the simulated time and the link it came from, :meth:`MissionProtocol.poll`
runs the timers; both return a :class:`MissionReply` (messages for links, STATUSTEXTs, and
what changed for the flying side). The flying side (:mod:`simvehicle.autopilot.mission_nav`)
owns the mission's progress (current item); the protocol owns the stored plan.

As PX4's ``MavlinkMissionManager`` (src/modules/mavlink/mavlink_mission.cpp):

* Upload: MISSION_COUNT -> MISSION_REQUEST_INT seq 0 -> MISSION_ITEM_INT 0 -> request 1 ...
  -> MISSION_ACK ACCEPTED after the last item. (PX4 also sends the plan's CRC as
  ``opaque_id``; the MAVLink dialect used here has no such field, so :func:`plan_id` is
  kept for the event log only.) Items arrive
  into a transfer buffer: the stored mission changes only when the last item was accepted,
  so any failure leaves the previous mission as it was. An item whose seq is not the one
  requested is ignored (``handle_mission_item_both``); an unanswered request is sent again
  after ``RETRY_TIMEOUT_S`` (``send``: MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT 250 ms); after
  ``PROTOCOL_TIMEOUT_S`` without a message from the partner the transfer is dropped
  ("Operation timeout", MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT 5 s). A repeated
  MISSION_COUNT before item 0 arrived re-sends request 0; later it is "busy" (ERROR). A
  repeat of the last item after the final ack gets the ACCEPTED ack again.
* count 0 clears (ACCEPTED); count above ``MAX_ITEMS`` -> NO_SPACE; a mission type other
  than mission / fence / rally -> INVALID.
* Download: MISSION_REQUEST_LIST -> MISSION_COUNT (opaque_id) -> MISSION_REQUEST_INT seq ->
  MISSION_ITEM_INT (``current`` = 1 on the current item) ... -> the client's MISSION_ACK.
  A request for the previous seq again is answered again; any other seq aborts with ERROR.
  MISSION_REQUEST (float) is answered with MISSION_ITEM (lat/lon as float degrees).
* MISSION_CLEAR_ALL (mission or all) -> ACCEPTED; MISSION_SET_CURRENT seq -> the new current
  item ("WPM: WP CURR CMD: Not in list" when out of range).
* Geofence and rally plans (mission_type 1 / 2): the simulator stores none. A download
  answers MISSION_COUNT 0, an upload of 0 items (what QGroundControl sends with every
  plan) is ACCEPTED, an upload of items is answered UNSUPPORTED with a STATUSTEXT.

Item checks (``parse_mavlink_mission_item``): frames GLOBAL, GLOBAL_RELATIVE_ALT and their
_INT forms for position items, MISSION for the others; anything else UNSUPPORTED_FRAME.
Commands this simulator flies, plus the camera / gimbal items PX4 accepts and a vehicle
without payload ignores; other commands UNSUPPORTED (PX4 accepts a few more it can fly,
e.g. DO_JUMP: see docs/mavlink.md). Fence and rally items inside a mission: ERROR (as
PX4). Stricter than PX4 (which rejects such plans later in its feasibility check): a
latitude / longitude out of range or not finite -> INVALID_PARAM5_X / INVALID_PARAM6_Y, a
non-finite altitude -> INVALID_PARAM7, DO_CHANGE_SPEED without a finite speed ->
INVALID_PARAM2.

Frames and units of a stored :class:`MissionItem`: ``x`` / ``y`` latitude / longitude in
1e-7 deg (MISSION_ITEM_INT's), ``z`` altitude in m (AMSL for GLOBAL[_INT], above home for
GLOBAL_RELATIVE_ALT[_INT]); param1..4 as sent (NAV_WAYPOINT: hold s, acceptance radius m,
-, yaw deg).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.geo import GLOBAL_FRAMES

M = mavlink2
TYPE_MISSION = M.MAV_MISSION_TYPE_MISSION
TYPE_FENCE = M.MAV_MISSION_TYPE_FENCE
TYPE_RALLY = M.MAV_MISSION_TYPE_RALLY
TYPE_ALL = M.MAV_MISSION_TYPE_ALL

RETRY_TIMEOUT_S = 0.25
"""Resend an unanswered MISSION_REQUEST after this (PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT)."""
PROTOCOL_TIMEOUT_S = 5.0
"""Drop a transfer after this long without a message from the partner (PX4's 5 s)."""
MAX_ITEMS = 2000
"""Largest mission accepted (PX4's dataman NUM_MISSIONS_SUPPORTED)."""

POSITION_COMMANDS = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF,
})
"""Commands with a global position that the simulator flies."""
FLOWN_DO_COMMANDS = frozenset({
    M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_DELAY,
    M.MAV_CMD_CONDITION_DELAY,
})
"""Commands without a position (frame MISSION) that the simulator executes."""
IGNORED_DO_COMMANDS = frozenset({
    M.MAV_CMD_DO_MOUNT_CONTROL, M.MAV_CMD_DO_MOUNT_CONFIGURE, M.MAV_CMD_DO_DIGICAM_CONTROL,
    M.MAV_CMD_DO_TRIGGER_CONTROL, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, M.MAV_CMD_IMAGE_START_CAPTURE,
    M.MAV_CMD_IMAGE_STOP_CAPTURE, M.MAV_CMD_VIDEO_START_CAPTURE, M.MAV_CMD_VIDEO_STOP_CAPTURE,
    M.MAV_CMD_SET_CAMERA_MODE, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, M.MAV_CMD_DO_SET_ROI_NONE,
})
"""Payload commands PX4 accepts and executes on its camera / gimbal; the simulated vehicle
has neither, so they are accepted and skipped (reached at once)."""
FENCE_RALLY_COMMANDS = frozenset({
    M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    M.MAV_CMD_NAV_RALLY_POINT,
})

SEV_CRITICAL = M.MAV_SEVERITY_CRITICAL
SEV_INFO = M.MAV_SEVERITY_INFO


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item, as uploaded (see module doc for frames and units).
    ``is_int``: it came as MISSION_ITEM_INT (else MISSION_ITEM, x/y converted to 1e-7)."""

    seq: int
    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    is_int: bool = True

    @property
    def has_position(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def packed(self) -> bytes:
        """The fields that identify the item (for the plan's opaque id)."""
        return struct.pack("<HHBffffiif", self.seq & 0xFFFF, self.command & 0xFFFF,
                           self.frame & 0xFF, self.param1, self.param2, self.param3,
                           self.param4, self.x, self.y, self.z)


def plan_id(items: tuple[MissionItem, ...]) -> int:
    """The plan's id (what PX4 sends as opaque_id): a CRC32 over its items, never 0 for a
    non-empty plan (0 means "no mission")."""
    if not items:
        return 0
    crc = 0
    for it in items:
        crc = zlib.crc32(it.packed(), crc)
    return crc or 1


class State(Enum):
    IDLE = "idle"
    GETLIST = "getlist"  # receiving a plan (upload)
    SENDLIST = "sendlist"  # sending the plan (download)


@dataclass
class MissionReply:
    """What one step of the protocol produced.

    to_link: (link, message) pairs to send. texts: (severity, text) STATUSTEXTs.
    stored: a new mission plan was stored (the flying side starts over with ``current``).
    set_current: the client picked a new current item.
    """

    to_link: list[tuple[str, Any]] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)
    stored: tuple[MissionItem, ...] | None = None
    current: int = 0
    set_current: int | None = None


def item_from_message(msg: Any) -> MissionItem:
    """A :class:`MissionItem` from MISSION_ITEM_INT or MISSION_ITEM (float lat/lon deg)."""
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    frame = int(msg.frame)
    if is_int:
        x, y = int(msg.x), int(msg.y)
    elif frame in GLOBAL_FRAMES:
        fx, fy = float(msg.x), float(msg.y)
        x = int(round(fx * 1e7)) if math.isfinite(fx) and abs(fx) <= 90.0 else _BAD_LAT
        y = int(round(fy * 1e7)) if math.isfinite(fy) and abs(fy) <= 180.0 else _BAD_LON
    else:
        fx, fy = float(msg.x), float(msg.y)
        x = int(fx) if math.isfinite(fx) and abs(fx) < 2**31 else 0
        y = int(fy) if math.isfinite(fy) and abs(fy) < 2**31 else 0
    return MissionItem(int(msg.seq), frame, int(msg.command), int(msg.autocontinue),
                       float(msg.param1), float(msg.param2), float(msg.param3),
                       float(msg.param4), x, y, float(msg.z), is_int)


_BAD_LAT = 2**31 - 1  # marks a float latitude / longitude that was NaN or out of range
_BAD_LON = 2**31 - 1


def check_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item: ACCEPTED or why not (see module doc)."""
    frame, cmd = item.frame, item.command
    if frame in GLOBAL_FRAMES:
        if cmd in FENCE_RALLY_COMMANDS:
            return M.MAV_MISSION_ERROR
        if cmd not in POSITION_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        if abs(item.x) > 900_000_000:
            return M.MAV_MISSION_INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return M.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z):
            return M.MAV_MISSION_INVALID_PARAM7
        return M.MAV_MISSION_ACCEPTED
    if frame == M.MAV_FRAME_MISSION:
        if cmd in IGNORED_DO_COMMANDS:
            return M.MAV_MISSION_ACCEPTED
        if cmd not in FLOWN_DO_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED and not math.isfinite(item.param2):
            return M.MAV_MISSION_INVALID_PARAM2
        if cmd in (M.MAV_CMD_NAV_DELAY, M.MAV_CMD_CONDITION_DELAY) and not (
                math.isfinite(item.param1) and item.param1 >= 0.0):
            return M.MAV_MISSION_INVALID_PARAM1
        return M.MAV_MISSION_ACCEPTED
    return M.MAV_MISSION_UNSUPPORTED_FRAME


_TYPE_NAMES = {TYPE_FENCE: "Geofence", TYPE_RALLY: "Rally point"}


class MissionProtocol:
    """The stored plan and the transfer state machine of one vehicle (see module doc).

    ``codec``: a pymavlink MAVLink used only to encode replies.
    """

    def __init__(self, codec: Any, time_scale: float = 1.0) -> None:
        self.codec = codec
        self.retry_s = RETRY_TIMEOUT_S * time_scale
        self.timeout_s = PROTOCOL_TIMEOUT_S * time_scale
        """PX4's wall-clock retry and timeout in simulated seconds (``time_scale``: the
        transport's speed factor, so a wall-clock client sees PX4's timing)."""
        self.items: tuple[MissionItem, ...] = ()
        self.opaque_id = 0
        self.state = State.IDLE
        self._partner: tuple[str, int, int] | None = None  # (link, sysid, compid)
        self._type = TYPE_MISSION
        self._count = 0
        self._seq = 0  # upload: next expected item; download: next expected request
        self._buffer: list[MissionItem] = []
        self._transfer_current = -1
        self._last_sent_s = 0.0
        self._last_recv_s = 0.0
        self._last_request: tuple[str, Any] | None = None
        self._last_upload: tuple[tuple[str, int, int], int, int] | None = None
        """(partner, items count, opaque id) of the last completed upload (duplicate
        final items get its ack again)."""

    # ------------------------------------------------------------------ helpers
    @property
    def count(self) -> int:
        return len(self.items)

    def _ack(self, out: MissionReply, dest: tuple[str, int, int], result: int,
             mission_type: int | None = None) -> None:
        link, sysid, compid = dest
        mtype = self._type if mission_type is None else mission_type
        out.to_link.append((link, self.codec.mission_ack_encode(sysid, compid, result, mtype)))

    def _request(self, out: MissionReply, now_s: float) -> None:
        link, sysid, compid = self._partner
        msg = self.codec.mission_request_int_encode(sysid, compid, self._seq, self._type)
        self._last_request = (link, msg)
        self._last_sent_s = now_s
        out.to_link.append((link, msg))

    def _idle(self) -> None:
        self.state = State.IDLE
        self._buffer = []
        self._last_request = None

    @staticmethod
    def _source(msg: Any, link: str) -> tuple[str, int, int]:
        return link, int(msg.get_srcSystem()), int(msg.get_srcComponent())

    # ------------------------------------------------------------------ entry points
    def handle(self, msg: Any, now_s: float, link: str, current_seq: int) -> MissionReply:
        """One decoded mission-protocol message; ``current_seq`` is the flying side's
        current item (downloads mark it)."""
        out = MissionReply()
        kind = msg.get_type()
        src = self._source(msg, link)
        if self._partner is not None and src == self._partner:
            self._last_recv_s = now_s
        if kind == "MISSION_COUNT":
            self._on_count(msg, src, now_s, out)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(msg, src, now_s, out)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(msg, src, now_s, out)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(msg, src, now_s, out, current_seq)
        elif kind == "MISSION_ACK":
            self._on_ack(msg, src, out)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear(msg, src, out)
        elif kind == "MISSION_SET_CURRENT":
            self.set_current(int(msg.seq), out)
        return out

    def poll(self, now_s: float) -> MissionReply:
        """Retries and timeouts (PX4's ``MavlinkMissionManager::send``)."""
        out = MissionReply()
        if self.state is State.IDLE:
            return out
        if now_s - self._last_recv_s > self.timeout_s:
            out.texts.append((SEV_CRITICAL, "Operation timeout"))
            self._idle()
        elif self.state is State.GETLIST and now_s - self._last_sent_s > self.retry_s:
            self._request(out, now_s)
        return out

    def next_timer_s(self) -> float:
        if self.state is State.IDLE:
            return math.inf
        t = self._last_recv_s + self.timeout_s + 1e-6
        if self.state is State.GETLIST:
            t = min(t, self._last_sent_s + self.retry_s + 1e-6)
        return t

    def set_current(self, seq: int, out: MissionReply) -> bool:
        """MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT: True when accepted."""
        if self.state is not State.IDLE:
            out.texts.append((SEV_CRITICAL, "WPM: IGN WP CURR CMD: Busy"))
            return False
        if not 0 <= seq < self.count:
            out.texts.append((SEV_CRITICAL, "WPM: WP CURR CMD: Not in list"))
            return False
        out.set_current = seq
        return True

    # ------------------------------------------------------------------ upload
    def _on_count(self, msg: Any, src, now_s: float, out: MissionReply) -> None:
        mtype = int(getattr(msg, "mission_type", TYPE_MISSION))
        count = int(msg.count)
        if self.state is State.GETLIST:
            if src != self._partner:
                self._ack(out, src, M.MAV_MISSION_ERROR, mtype)
            elif self._seq == 0:  # our first request was lost: ask again
                self._request(out, now_s)
            else:
                out.texts.append((SEV_CRITICAL, "WPM: REJ. CMD: Busy"))
                self._ack(out, src, M.MAV_MISSION_ERROR)
            return
        if self.state is State.SENDLIST:
            out.texts.append((SEV_CRITICAL, "WPM: IGN MISSION_COUNT: Busy"))
            self._ack(out, src, M.MAV_MISSION_ERROR, mtype)
            return
        if mtype not in (TYPE_MISSION, TYPE_FENCE, TYPE_RALLY):
            self._ack(out, src, M.MAV_MISSION_INVALID, mtype)
            return
        if mtype != TYPE_MISSION:
            if count == 0:
                self._ack(out, src, M.MAV_MISSION_ACCEPTED, mtype)
            else:
                out.texts.append((SEV_CRITICAL,
                                  f"{_TYPE_NAMES[mtype]} upload is not supported by the simulator"))
                self._ack(out, src, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if count > MAX_ITEMS:
            self._ack(out, src, M.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self._store((), -1, out)
            self._last_upload = None
            self._ack(out, src, M.MAV_MISSION_ACCEPTED, mtype)
            return
        self.state = State.GETLIST
        self._partner = src
        self._type = mtype
        self._count = count
        self._seq = 0
        self._buffer = []
        self._transfer_current = -1
        self._last_recv_s = now_s
        self._request(out, now_s)

    def _on_item(self, msg: Any, src, now_s: float, out: MissionReply) -> None:
        mtype = int(getattr(msg, "mission_type", TYPE_MISSION))
        seq = int(msg.seq)
        if self.state is not State.GETLIST:
            last = self._last_upload
            if self.state is State.IDLE and last is not None and last[0] == src \
                    and seq == last[1] - 1:
                self._ack(out, src, M.MAV_MISSION_ACCEPTED, TYPE_MISSION)
                return
            what = "No transfer" if self.state is State.IDLE else "Busy"
            out.texts.append((SEV_CRITICAL, f"IGN MISSION_ITEM: {what}"))
            self._ack(out, src, M.MAV_MISSION_ERROR, mtype)
            return
        if src != self._partner:
            out.texts.append((SEV_CRITICAL, "REJ. MIS ITEM: partner id mismatch"))
            return
        if mtype != self._type:
            self._ack(out, src, M.MAV_MISSION_ERROR, mtype)
            return
        if seq != self._seq:
            return  # not the item we asked for: ignored, the request is repeated
        item = item_from_message(msg)
        result = check_item(item)
        if result != M.MAV_MISSION_ACCEPTED:
            out.texts.append((SEV_CRITICAL, "IGN MISSION_ITEM: Invalid item"))
            self._ack(out, src, result)
            self._idle()
            return
        self._buffer.append(item)
        if int(msg.current):
            self._transfer_current = seq
        self._seq = seq + 1
        if self._seq < self._count:
            self._request(out, now_s)
            return
        items = tuple(self._buffer)
        self._idle()
        self._store(items, self._transfer_current, out)
        self._last_upload = (src, len(items), self.opaque_id)
        self._ack(out, src, M.MAV_MISSION_ACCEPTED, TYPE_MISSION)

    def _store(self, items: tuple[MissionItem, ...], current: int, out: MissionReply) -> None:
        self.items = items
        self.opaque_id = plan_id(items)
        out.stored = items
        out.current = current if 0 <= current < len(items) else 0

    # ------------------------------------------------------------------ download
    def _on_request_list(self, msg: Any, src, now_s: float, out: MissionReply) -> None:
        mtype = int(getattr(msg, "mission_type", TYPE_MISSION))
        if self.state is State.SENDLIST and self._seq == self._count:
            self._idle()  # everything was sent; the client never acked: start over
        if self.state is State.GETLIST or (
                self.state is State.SENDLIST and (src != self._partner or mtype != self._type)):
            out.texts.append((SEV_INFO, "Mission download request ignored, already active"))
            return
        count = self.count if mtype == TYPE_MISSION else 0
        self.state = State.SENDLIST
        self._partner = src
        self._type = mtype
        self._count = count
        self._seq = 0
        self._last_recv_s = now_s
        self._last_sent_s = now_s
        link, sysid, compid = src
        out.to_link.append((link, self.codec.mission_count_encode(sysid, compid, count, mtype)))
        if count == 0:
            self._idle()  # nothing to send: the client's ack is all that can follow

    def _on_request(self, msg: Any, src, now_s: float, out: MissionReply,
                    current_seq: int) -> None:
        if self.state is not State.SENDLIST:
            if self.state is State.GETLIST:
                out.texts.append((SEV_CRITICAL, "WPM: REJ. CMD: Busy"))
            return  # PX4 ignores requests outside a transfer (buggy OSDs send them)
        if src != self._partner:
            out.texts.append((SEV_CRITICAL, "WPM: REJ. CMD: partner id mismatch"))
            return
        if int(getattr(msg, "mission_type", TYPE_MISSION)) != self._type:
            return
        seq = int(msg.seq)
        if seq == self._seq and seq < self._count:
            self._seq += 1
        elif seq != self._seq - 1:
            self._idle()
            self._ack(out, src, M.MAV_MISSION_ERROR)
            out.texts.append((SEV_CRITICAL, "WPM: REJ. CMD: Req. WP was unexpected"))
            return
        self._last_sent_s = now_s
        item = self.items[seq]
        link, sysid, compid = src
        current = 1 if seq == current_seq else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            reply = self.codec.mission_item_int_encode(
                sysid, compid, seq, item.frame, item.command, current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
                self._type)
        else:
            scale = 1e-7 if item.has_position else 1.0
            reply = self.codec.mission_item_encode(
                sysid, compid, seq, item.frame, item.command, current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4, item.x * scale,
                item.y * scale, item.z, self._type)
        out.to_link.append((link, reply))

    def _on_ack(self, msg: Any, src, out: MissionReply) -> None:
        if src != self._partner:
            return
        if self.state is State.SENDLIST:
            self._idle()  # accepted or not, the download is over
        elif self.state is State.GETLIST and int(msg.type) == M.MAV_MISSION_OPERATION_CANCELLED:
            self._idle()

    def _on_clear(self, msg: Any, src, out: MissionReply) -> None:
        mtype = int(getattr(msg, "mission_type", TYPE_MISSION))
        if self.state is not State.IDLE:
            out.texts.append((SEV_CRITICAL, "WPM: IGN CLEAR CMD: Busy"))
            return
        if mtype in (TYPE_MISSION, TYPE_ALL):
            self._store((), -1, out)
            self._last_upload = None
        self._ack(out, src, M.MAV_MISSION_ACCEPTED, mtype)
