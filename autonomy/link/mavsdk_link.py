"""MAVSDK backend: the mavsdk 4.x native binding (MAVSDK's C++ core inside this process).

MAVSDK owns the connection (its own UDP/TCP/serial transport, heartbeats, command retries,
parameter protocol, offboard setpoint stream); this module maps it onto :class:`VehicleLink`.

What the runtime gets, capability by capability:

* **telemetry** — MAVSDK's Telemetry plugin gives position/velocity NED without the
  vehicle's ``time_boot_ms``, a single latest DISTANCE_SENSOR reading regardless of its
  orientation, and no OBSTACLE_DISTANCE at all. The runtime needs the vehicle clock on every
  measurement and the full 72-sector scan, so the link reads the timestamped messages
  through MAVSDK's **MavlinkDirect** plugin instead: one subscription per name in
  ``messages`` (default :data:`DEFAULT_MESSAGES`: HEARTBEAT, EXTENDED_SYS_STATE,
  LOCAL_POSITION_NED, ATTITUDE, OBSTACLE_DISTANCE, DISTANCE_SENSOR, STATUSTEXT). Each
  message arrives as JSON and is rebuilt as the same pymavlink message object the pymavlink
  backend produces (``get_type()``, ``get_srcSystem()``, fields as attributes; JSON ``null``
  = NaN), so estimator, observation and shield see identical inputs from either backend.
  Messages of other names are not delivered (pass ``messages=`` to widen the set).
* **action** — ``Action.arm/disarm/takeoff/land/hold`` (takeoff to MIS_TAKEOFF_ALT);
  ``command_long`` sends any COMMAND_LONG through ``MavlinkDirect.send_command`` (MAVSDK
  retries it and waits for the final COMMAND_ACK).
* **offboard** — ``Offboard.set_velocity_body`` (yaw rate converted to deg/s). MAVSDK sends
  each new setpoint at once and then resends it every 50 ms (20 Hz) from its own thread;
  ``start_offboard`` lets a few resends go out before ``Offboard.start`` (PX4 refuses OFFBOARD
  without a running stream); ``stop_offboard`` is ``Offboard.stop`` (switches to Hold).
* **params** — ``Param.get/set_param_float``, falling back to the ``_int`` calls when the
  autopilot reports an integer parameter.

Errors: MAVSDK results become :class:`MavsdkCommandError` (a :class:`CommandError`: ``result``
is the closest ``MAV_RESULT`` — COMMAND_DENIED* -> 2 DENIED, UNSUPPORTED -> 3, FAILED -> 4,
TIMEOUT and everything local -> None — and ``mavsdk_result`` the MAVSDK result name) or
:class:`MavsdkParamError` (a :class:`ParamError` with ``mavsdk_result``).

Differences from the pymavlink backend: no MAVLink 2 signing (refused with a message); the
setpoint stream rate is MAVSDK's fixed 20 Hz; ``setpoints_sent`` is counted from MAVSDK's
documented schedule (one send per update plus one per 50 ms until the next), since MAVSDK
does not report its resends; ``tlog_path`` records the subscribed messages re-encoded by
pymavlink (MAVLink 2, unsigned, the recorder's sequence numbers), not the raw datagrams.

Thread model: MAVSDK calls the subscription callbacks on its own thread; they only stamp the
arrival time and hand the message to the event loop (``call_soon_threadsafe``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import struct
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autonomy.link.base import (  # noqa: E402
    CommandError,
    ConnectionTimeoutError,
    LinkClosedError,
    LinkError,
    ParamError,
    TelemetryHub,
    VehicleLink,
    VelocityBodySetpoint,
)
from autonomy.link.frames import split_frames  # noqa: E402
from autonomy.link.pymavlink_link import parse_url  # noqa: E402
from autonomy.link.topology import ROLE_AUTOPILOT, ROLE_RANGE, LinkTopology  # noqa: E402

DEFAULT_MESSAGES = ("HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "ATTITUDE",
                    "OBSTACLE_DISTANCE", "DISTANCE_SENSOR", "STATUSTEXT")
MAVSDK_SETPOINT_PERIOD_S = 0.05  # MAVSDK's offboard resend interval (SEND_INTERVAL_S)
SETPOINT_LEAD_S = 0.25  # stream this long before asking for OFFBOARD
_SCHEMES = ("udpin", "udpout", "serial", "tcpin", "tcpout")

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400

# MAVSDK result name -> closest MAV_RESULT (None: no final answer from the vehicle).
_MAV_RESULT_OF = {
    "COMMAND_DENIED": 2, "COMMAND_DENIED_LANDED_STATE_UNKNOWN": 2,
    "COMMAND_DENIED_NOT_LANDED": 2, "UNSUPPORTED": 3, "FAILED": 4,
}


class MavsdkCommandError(CommandError):
    """A MAVSDK action/offboard request failed. ``result``: closest MAV_RESULT or None;
    ``mavsdk_result``: MAVSDK's result name (e.g. "COMMAND_DENIED", "NO_SETPOINT_SET")."""

    def __init__(self, command: int, mavsdk_result: str, what: str) -> None:
        super().__init__(command, _MAV_RESULT_OF.get(mavsdk_result), what)
        self.mavsdk_result = mavsdk_result
        self.args = (f"{what} failed: MAVSDK {mavsdk_result}",)


class MavsdkParamError(ParamError):
    """A MAVSDK parameter request failed; ``mavsdk_result`` is MAVSDK's result name."""

    def __init__(self, name: str, mavsdk_result: str, action: str) -> None:
        super().__init__(f"{action} parameter {name!r} failed: MAVSDK {mavsdk_result}")
        self.param = name
        self.mavsdk_result = mavsdk_result


def check_mavsdk_url(url: str) -> str:
    """Validate a connection URL for MAVSDK (udpin/udpout/serial/tcpin/tcpout) and return it.

    MAVSDK rejects an empty bind host (``udpin://:14540``): use ``udpin://0.0.0.0:14540``.
    """
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"connection URL {url!r} is not SCHEME://ADDRESS; use "
                         "udpin://0.0.0.0:14540, udpout://HOST:PORT or serial:///dev/ttyACM0:921600")
    scheme, rest = url.split("://", 1)
    if scheme not in _SCHEMES:
        raise ValueError(f"connection URL scheme {scheme!r} is not supported by the mavsdk "
                         f"backend; use one of {', '.join(_SCHEMES)}")
    if rest.startswith(":"):
        raise ValueError(f"connection URL {url!r} has no host; MAVSDK needs one, e.g. "
                         f"{scheme}://0.0.0.0{rest}")
    if scheme in ("tcpin", "tcpout"):
        parse_url("udpout://" + rest)  # same HOST:PORT rules
    else:
        parsed = parse_url(url)
        if scheme == "udpin" and parsed.port == 0:
            raise ValueError(f"connection URL {url!r}: MAVSDK needs a fixed port, not 0")
    return url


def _mavsdk_modules() -> dict[str, Any]:
    """Import the mavsdk 4.x native binding (clear error when missing or too old)."""
    try:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
        from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
        from mavsdk.asyncio.plugins.mavlink_direct import (
            MavlinkDirectAsync,
            MavlinkDirectError,
            MavlinkMessage,
        )
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.param import ParamError as MParamError
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard, OffboardError, VelocityBodyYawspeed
    except ImportError as exc:
        raise LinkError(
            f"the mavsdk backend needs the mavsdk 4.x package (native binding): {exc}; "
            "install mavsdk>=4 or use --backend pymavlink") from None
    return dict(ComponentType=ComponentType, Configuration=Configuration, Mavsdk=Mavsdk,
                MavsdkConnectionError=MavsdkConnectionError, ActionAsync=ActionAsync,
                ActionError=ActionError, MavlinkDirectAsync=MavlinkDirectAsync,
                MavlinkDirectError=MavlinkDirectError, MavlinkMessage=MavlinkMessage,
                ParamAsync=ParamAsync, MParamError=MParamError, MavlinkDirect=MavlinkDirect,
                Offboard=Offboard, OffboardError=OffboardError,
                VelocityBodyYawspeed=VelocityBodyYawspeed)


def decode_direct_message(name: str, system_id: int, component_id: int,
                          fields_json: str) -> Any:
    """Rebuild a MavlinkDirect JSON message as a pymavlink MAVLink 2 message object.

    JSON ``null`` (MAVSDK's NaN/inf) becomes NaN; missing extension fields take pymavlink's
    defaults; the header carries ``system_id``/``component_id``. Raises ValueError for a
    message the common dialect does not know.
    """
    fields = json.loads(fields_json)
    msg_id = fields.get("message_id")
    cls = mavlink2.mavlink_map.get(msg_id) if msg_id is not None else None
    if cls is None or cls.msgname != name:
        raise ValueError(f"MAVLink message {name!r} (id {msg_id}) is not in the common dialect")
    kwargs = {}
    for fname, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths,
                                  strict=True):
        if fname not in fields:
            continue
        v = fields[fname]
        if ftype == "char":
            v = (v or "").encode("latin-1", "replace")
        elif ftype in ("float", "double"):
            v = [math.nan if x is None else x for x in v] if alen else \
                (math.nan if v is None else v)
        elif alen and isinstance(v, list):
            v = [0 if x is None else x for x in v]
        elif v is None:
            v = 0
        kwargs[fname] = v
    msg = cls(**kwargs)
    msg._header = mavlink2.MAVLink_header(msg_id, srcSystem=int(system_id),
                                          srcComponent=int(component_id))
    return msg


class _RawUdp(asyncio.DatagramProtocol):
    def __init__(self, owner: RawUdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        pass


class RawUdpTransport:
    """The UDP side of a MAVSDK ``raw://`` connection, so that MAVSDK talks to the autopilot
    and not to every address its system speaks from.

    MAVSDK's own UDP connection sends each outgoing message to every remote address a
    message of the target system came from (MAVSDK ``udp_connection.cpp``, "Send the message
    to all the remotes"): with a bridge, a camera or a relay speaking as system 1 from its
    own port, commands and setpoints go to them too, and a relaying one delivers them to the
    autopilot twice. Here the link owns the socket: every received frame's header is read
    (:mod:`autonomy.link.frames`), second copies of a frame are dropped
    (:meth:`LinkTopology.is_duplicate`), the rest go to MAVSDK
    (``pass_received_raw_bytes``), and MAVSDK's outgoing bytes go to the address the
    autopilot's frames come from (before the first autopilot heartbeat: whoever spoke last;
    ``udpout``: the fixed address). MAVSDK calls the send callback on its own thread; the
    datagram is handed to the event loop (``call_soon_threadsafe``)."""

    def __init__(self, url: str, topology: LinkTopology) -> None:
        self.url = parse_url(url)
        self.topology = topology
        self._transport: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mavsdk: Any = None
        self._peer: Any = None  # the last sender (used until the autopilot is known)
        self.sent = 0
        self.junk_bytes = 0

    async def open(self, loop: asyncio.AbstractEventLoop, mavsdk: Any) -> None:
        self._loop = loop
        self._mavsdk = mavsdk
        u = self.url
        if u.scheme == "udpin":
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _RawUdp(self), local_addr=(u.host, u.port))
        else:
            self._peer = (u.host, u.port)
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _RawUdp(self), remote_addr=(u.host, u.port))
        mavsdk.subscribe_raw_bytes_to_be_sent(self._to_send)  # released by Mavsdk.destroy

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def _to_send(self, data: bytes) -> None:  # MAVSDK's thread
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._send, data)

    def _send(self, data: bytes) -> None:
        if self._transport is None:
            return
        if self.url.scheme == "udpout":
            self._transport.sendto(data)
        else:
            peer = self.topology.autopilot_address or self._peer
            if peer is None:
                return
            self._transport.sendto(data, peer)
        self.sent += 1

    def _received(self, data: bytes, addr: Any) -> None:
        if self._mavsdk is None or self._transport is None:
            return
        frames, junk = split_frames(data)
        self.junk_bytes += junk
        keep: list[bytes] = []
        topo = self.topology
        for f in frames:
            if topo.is_duplicate(f.system_id, f.component_id, (f.seq, f.checksum)):
                continue
            keep.append(data[f.start:f.end])
            hb = f.heartbeat_autopilot()
            cls = mavlink2.mavlink_map.get(f.msg_id)
            name = cls.msgname if cls is not None else ""
            topo.classify(name, f.system_id, f.component_id, mav_type=hb[0] if hb else None,
                          autopilot=hb[1] if hb else None, address=addr)
            self._peer = addr
        if keep:
            self._mavsdk.pass_received_raw_bytes(b"".join(keep))


class MavsdkLink(TelemetryHub, VehicleLink):
    """One autopilot through MAVSDK; see the module docstring.

    url: MAVSDK connection URL (``udpin://0.0.0.0:14540`` for PX4 SITL / the simulated
    vehicle). messages: MAVLink message names delivered to ``latest``/``subscribe``.
    tlog_path: record the delivered messages there (re-encoded). signing_key must be None.
    raw_transport: for udpin/udpout URLs, carry MAVSDK's bytes over the link's own socket
    (:class:`RawUdpTransport`: copies dropped, commands to the autopilot's address only);
    False = MAVSDK's own UDP connection, which sends to every address system 1 spoke from.
    """

    def __init__(self, url: str, *, messages: Sequence[str] = DEFAULT_MESSAGES,
                 tlog_path: str | Path | None = None, signing_key: bytes | None = None,
                 raw_transport: bool = True) -> None:
        self.url = check_mavsdk_url(url)
        if signing_key is not None:
            raise ValueError("MAVLink signing is not available with the mavsdk backend; "
                             "use --backend pymavlink for a signed link")
        names = tuple(messages)
        unknown = [n for n in names if not hasattr(mavlink2, f"MAVLINK_MSG_ID_{n}")]
        if unknown:
            raise ValueError(f"unknown MAVLink message name(s) {unknown}; use common-dialect "
                             "names such as 'ATTITUDE'")
        self.messages = names
        self._m = _mavsdk_modules()
        self._tlog_path = Path(tlog_path) if tlog_path is not None else None
        self._tlog: BinaryIO | None = None
        self._tlog_codec = mavlink2.MAVLink(None)
        self._mavsdk: Any = None
        self._system: Any = None
        self._action: Any = None
        self._param: Any = None
        self._direct: Any = None
        self._offboard: Any = None
        self._direct_native: Any = None
        self._handles: list[Any] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self.target_system = 0
        self._init_telemetry()
        scheme = self.url.split("://", 1)[0]
        self._raw = RawUdpTransport(self.url, self.topology) \
            if scheme in ("udpin", "udpout") and raw_transport else None
        self._setpoint = VelocityBodySetpoint()
        self._streaming = False
        self._sent_before = 0
        self._last_update_wall = 0.0
        self._closed = False
        self._connected = False
        self.bad_messages = 0
        self.on_setpoint: Callable[[float], None] | None = None
        """Instrumentation hook: called with ``time.perf_counter()`` after each setpoint
        update has been handed to MAVSDK (which sends it at once). None = off."""
        self.last_arrival_s: float | None = None
        """``time.perf_counter()`` at which MAVSDK delivered the newest message."""

    # ---------------------------------------------------------------- lifecycle
    async def connect(self, timeout_s: float = 10.0) -> None:
        if self._connected:
            return
        if self._closed:
            raise LinkClosedError("this link was closed; make a new one")
        m = self._m
        self._loop = asyncio.get_running_loop()
        config = m["Configuration"].create_with_component_type(
            m["ComponentType"].COMPANION_COMPUTER)
        self._mavsdk = m["Mavsdk"](config)
        try:
            if self._raw is not None:
                native = getattr(self._mavsdk, "_mavsdk", None)
                if native is None or not hasattr(native, "pass_received_raw_bytes"):
                    raise LinkError("this mavsdk version has no raw connection; the mavsdk "
                                    "backend needs mavsdk 4.x")
                # socket and send callback first: MAVSDK sends its first heartbeat as soon
                # as the raw connection exists
                await self._raw.open(self._loop, native)
                await self._mavsdk.add_any_connection("raw://")
            else:
                await self._mavsdk.add_any_connection(self.url)
        except (m["MavsdkConnectionError"], OSError) as exc:
            await self.close()
            raise LinkError(f"MAVSDK cannot open {self.url}: {exc}; is the port free and the "
                            "address right?") from None
        system = await self._mavsdk.first_autopilot(timeout_s=float(timeout_s))
        if system is None:
            await self.close()
            raise ConnectionTimeoutError(
                f"no autopilot heartbeat on {self.url} within {timeout_s} s; is the vehicle "
                "(or simulator) running and sending to this address?")
        self._system = system
        self.target_system = await system.get_system_id()
        self._action = m["ActionAsync"](system)
        self._param = m["ParamAsync"](system)
        self._direct = m["MavlinkDirectAsync"](system)
        # The asyncio wrappers run every call on an executor thread; two quick setpoint
        # updates could then overtake each other. Offboard.set_velocity_body and the
        # subscriptions do not block, so the link calls the native plugins directly.
        raw = getattr(system, "_system", None)
        if raw is None:
            await self.close()
            raise LinkError("this mavsdk version hides its native System; the mavsdk "
                            "backend needs mavsdk 4.x")
        self._offboard = m["Offboard"](raw)
        self._direct_native = m["MavlinkDirect"](raw)
        if self._tlog_path is not None:
            self._tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = self._tlog_path.open("wb")
        loop = self._loop
        for name in self.messages:
            def callback(msg: Any, _user_data: Any = None) -> None:
                if self._closed:
                    return
                t = time.perf_counter()
                with contextlib.suppress(RuntimeError):  # loop already closed
                    loop.call_soon_threadsafe(self._on_direct, msg, t)
            self._handles.append(self._direct_native.subscribe_message(name, callback))
        self._connected = True

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._direct_native is not None:
            for h in self._handles:
                with contextlib.suppress(Exception):
                    self._direct_native.unsubscribe_message(h)
        self._handles.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()  # also releases the system and its plugins
            self._mavsdk = None
        if self._raw is not None:
            self._raw.close()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    # ---------------------------------------------------------------- telemetry
    def _on_direct(self, raw: Any, arrival_s: float) -> None:
        if self._closed:
            return
        try:
            msg = decode_direct_message(raw.message_name, raw.system_id, raw.component_id,
                                        raw.fields_json)
        except (ValueError, TypeError, KeyError):
            self.bad_messages += 1
            return
        # with the raw transport every frame was shown to the topology there (duplicates
        # dropped before MAVSDK); MAVSDK's own serial / TCP connection has one route
        role = self._ingest(msg, observed=self._raw is not None)
        if role not in (ROLE_AUTOPILOT, ROLE_RANGE):
            return  # another component's or system's, or a copy (see autonomy.link.topology)
        self.last_arrival_s = arrival_s
        if self._tlog is not None:
            codec = self._tlog_codec
            codec.srcSystem, codec.srcComponent = raw.system_id, raw.component_id
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(msg.pack(codec)))
            codec.seq = (codec.seq + 1) % 256

    # ---------------------------------------------------------------- action
    def _require_open(self) -> None:
        if self._closed or not self._connected:
            raise LinkClosedError("the link is not connected: call connect() first")

    async def _action_call(self, call: Callable[[], Any], command: int, what: str) -> None:
        self._require_open()
        try:
            await call()
        except self._m["ActionError"] as exc:
            raise MavsdkCommandError(command, exc.result.name, what) from None

    async def arm(self) -> None:
        await self._action_call(lambda: self._action.arm(), MAV_CMD_COMPONENT_ARM_DISARM, "arm")

    async def disarm(self) -> None:
        await self._action_call(lambda: self._action.disarm(), MAV_CMD_COMPONENT_ARM_DISARM,
                                "disarm")

    async def takeoff(self) -> None:
        await self._action_call(lambda: self._action.takeoff(), MAV_CMD_NAV_TAKEOFF, "takeoff")

    async def land(self) -> None:
        await self._action_call(lambda: self._action.land(), MAV_CMD_NAV_LAND, "land")

    async def hold(self) -> None:
        await self._action_call(lambda: self._action.hold(), MAV_CMD_DO_SET_MODE, "hold")

    async def command_long(self, command: int, *params: float, what: str = "") -> Any:
        """Send COMMAND_LONG via MavlinkDirect and wait for the final COMMAND_ACK (MAVSDK
        retries). Returns the ack fields (dict); raises CommandError(result) unless ACCEPTED,
        CommandError(None) when no final ack came. Parameters must be finite."""
        self._require_open()
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if len(p) != 7 or not all(math.isfinite(v) for v in p):
            raise ValueError(f"command_long takes up to 7 finite parameters, got {params!r}")
        body = {"target_system": self.target_system, "target_component": 1,
                "command": int(command), "confirmation": 0,
                **{f"param{i + 1}": v for i, v in enumerate(p)}}
        msg = self._m["MavlinkMessage"](
            message_name="COMMAND_LONG", system_id=0, component_id=0,
            target_system_id=self.target_system, target_component_id=1,
            fields_json=json.dumps(body))
        try:
            ack = await self._direct.send_command(msg)
        except self._m["MavlinkDirectError"] as exc:
            if exc.result.name == "TIMEOUT":
                raise CommandError(command, None, what) from None
            raise MavsdkCommandError(command, exc.result.name, what or f"command {command}") \
                from None
        fields = json.loads(ack.fields_json) if getattr(ack, "fields_json", "") else {}
        result = fields.get("result")
        if result is None:
            raise CommandError(command, None, what)
        if int(result) != 0:
            raise CommandError(command, int(result), what)
        return fields

    # ---------------------------------------------------------------- offboard
    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float) -> None:
        sp = VelocityBodySetpoint(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s)
        self._setpoint = sp
        if self._streaming:
            self._push(sp)

    def _push(self, sp: VelocityBodySetpoint) -> None:
        """Hand ``sp`` to MAVSDK: it sends at once and restarts its 50 ms resend timer."""
        now = time.monotonic()
        self._sent_before = self.setpoints_sent + 1
        self._last_update_wall = now
        try:
            self._offboard.set_velocity_body(self._m["VelocityBodyYawspeed"](
                sp.forward_m_s, sp.right_m_s, sp.down_m_s, math.degrees(sp.yaw_rate_rad_s)))
        except self._m["OffboardError"] as exc:
            raise MavsdkCommandError(MAV_CMD_DO_SET_MODE, exc.result.name,
                                     "offboard setpoint") from None
        if self.on_setpoint is not None:
            self.on_setpoint(time.perf_counter())

    @property
    def setpoint(self) -> VelocityBodySetpoint:
        return self._setpoint

    @property
    def setpoints_sent(self) -> int:
        """Setpoints on the wire by MAVSDK's schedule (see the module docstring)."""
        if not self._streaming:
            return self._sent_before
        resends = int((time.monotonic() - self._last_update_wall) / MAVSDK_SETPOINT_PERIOD_S)
        return self._sent_before + resends

    async def start_offboard(self) -> None:
        self._require_open()
        self._last_update_wall = time.monotonic()
        self._streaming = True
        self._push(self._setpoint)
        await asyncio.sleep(SETPOINT_LEAD_S)  # PX4: setpoints flowing before OFFBOARD
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, self._offboard.start)
        except self._m["OffboardError"] as exc:
            raise MavsdkCommandError(MAV_CMD_DO_SET_MODE, exc.result.name,
                                     "start offboard") from None

    async def stop_offboard(self) -> None:
        self._require_open()
        sent = self.setpoints_sent
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, self._offboard.stop)
        except self._m["OffboardError"] as exc:
            raise MavsdkCommandError(MAV_CMD_DO_SET_MODE, exc.result.name,
                                     "stop offboard (hold)") from None
        finally:
            self._streaming = False
            self._sent_before = sent

    # ---------------------------------------------------------------- params
    async def get_param(self, name: str) -> float:
        self._require_open()
        _check_param_name(name)
        err = self._m["MParamError"]
        try:
            return float(await self._param.get_param_float(name))
        except err as exc:
            if exc.result.name not in ("WRONG_TYPE", "TYPE_MISMATCH"):
                raise MavsdkParamError(name, exc.result.name, "get") from None
        try:
            return float(await self._param.get_param_int(name))
        except err as exc:
            raise MavsdkParamError(name, exc.result.name, "get") from None

    async def set_param(self, name: str, value: float) -> float:
        self._require_open()
        _check_param_name(name)
        err = self._m["MParamError"]
        try:
            await self._param.set_param_float(name, float(value))
        except err as exc:
            if exc.result.name not in ("WRONG_TYPE", "TYPE_MISMATCH"):
                raise MavsdkParamError(name, exc.result.name, "set") from None
            if float(value) != int(value):
                raise ParamError(f"parameter {name!r} is an integer; got {value}") from None
            try:
                await self._param.set_param_int(name, int(value))
            except err as exc2:
                raise MavsdkParamError(name, exc2.result.name, "set") from None
        got = await self.get_param(name)
        if not math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-6):
            raise ParamError(f"set {name} = {value} was not applied (autopilot reports {got})")
        return got


def _check_param_name(name: str) -> None:
    if not isinstance(name, str) or not 1 <= len(name) <= 16:
        raise ParamError(f"parameter name {name!r} must be 1..16 characters")
