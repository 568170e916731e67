"""pymavlink backend: pymavlink's MAVLink 2 codec with our own asyncio transport.

URLs (see ``parse_url``):

* ``udpin://HOST:PORT`` — bind HOST:PORT (``0.0.0.0:14540`` is PX4 SITL's offboard API
  port) and reply to the address the autopilot's own frames come from (before its first
  heartbeat: whoever spoke last), so a bridge, a camera or a relay speaking as the same
  system from another address never receives the commands in the autopilot's stead;
* ``udpout://HOST:PORT`` — send to HOST:PORT from an ephemeral port;
* ``serial://DEVICE:BAUD`` — e.g. ``serial:///dev/ttyACM0:921600``; needs pyserial.

The link sends a 1 Hz HEARTBEAT as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER,
component 191), retries commands like MAVSDK (0.5 s timeout, 3 retries, IN_PROGRESS extends
the wait to 3 s), optionally signs outgoing frames (MAVLink 2 signing, 32-byte key) and
then refuses unsigned incoming ones, and streams the current offboard setpoint from its own
asyncio task (default 25 Hz) that never waits for anything else in the loop.

Every received frame can be recorded to a ``.tlog`` (8-byte big-endian microseconds since
the Unix epoch, then the raw frame) that pymavlink's tools read.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autonomy.link.base import (  # noqa: E402
    PX4_MODE_HOLD,
    PX4_MODE_OFFBOARD,
    CommandError,
    ConnectionTimeoutError,
    LinkClosedError,
    LinkError,
    ParamError,
    TelemetryHub,
    VehicleLink,
    VelocityBodySetpoint,
)
from autonomy.link.topology import ROLE_AUTOPILOT  # noqa: E402

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_FRAME_BODY_NED = 8
TYPE_MASK_VELOCITY_YAW_RATE = 1479  # ignore position, acceleration, yaw (MAVSDK set_velocity_body)
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 3
IN_PROGRESS_TIMEOUT_S = 3.0
_FINAL = {0, 1, 2, 3, 4, 6}
_IN_PROGRESS = 5
_NAN = float("nan")


@dataclass(frozen=True)
class LinkUrl:
    """A parsed connection URL: scheme udpin/udpout/serial, host (or device), port (or baud)."""

    scheme: str
    host: str
    port: int


def parse_url(url: str) -> LinkUrl:
    """Parse ``udpin://HOST:PORT``, ``udpout://HOST:PORT`` or ``serial://DEVICE:BAUD``."""
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(
            f"connection URL {url!r} is not SCHEME://ADDRESS; use udpin://0.0.0.0:14540, "
            "udpout://HOST:PORT or serial:///dev/ttyACM0:921600")
    scheme, rest = url.split("://", 1)
    if scheme not in ("udpin", "udpout", "serial"):
        raise ValueError(
            f"connection URL scheme {scheme!r} is not supported; use udpin, udpout or serial")
    host, sep, num = rest.rpartition(":")
    if not sep or not host:
        what = "DEVICE:BAUD" if scheme == "serial" else "HOST:PORT"
        raise ValueError(f"connection URL {url!r} needs {scheme}://{what}")
    try:
        value = int(num)
    except ValueError:
        raise ValueError(f"connection URL {url!r}: {num!r} is not a number") from None
    lowest = 0 if scheme == "udpin" else 1  # udpin port 0: any free port (tests)
    if scheme != "serial" and not lowest <= value < 65536:
        raise ValueError(f"connection URL {url!r}: port {value} is outside {lowest}..65535")
    if scheme == "serial" and value <= 0:
        raise ValueError(f"connection URL {url!r}: baud rate must be positive")
    return LinkUrl(scheme, host, value)


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_data: Callable[[bytes, Any], None]) -> None:
        self.on_data = on_data

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data, addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        pass


class _Writer:
    """File-like sink pymavlink's ``MAVLink`` writes packed frames to."""

    def __init__(self, link: PymavlinkLink) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link._send_bytes(bytes(buf))


class PymavlinkLink(TelemetryHub, VehicleLink):
    """MAVLink 2 link to one PX4-like autopilot; see the module docstring.

    target_system: the autopilot's system id; 0 = take it from the first autopilot heartbeat
    (the component whose HEARTBEAT has autopilot != INVALID; component 1 on PX4). Commands
    go to that component, at the address its frames come from; see
    :mod:`autonomy.link.topology` for what is read from whom. setpoint_rate_hz: offboard
    stream rate (>= 20). signing_key: 32 bytes.
    tlog_path: record every received frame there.
    """

    def __init__(self, url: str, *, system_id: int = 1,
                 component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER, target_system: int = 0,
                 setpoint_rate_hz: float = 25.0, signing_key: bytes | None = None,
                 tlog_path: str | Path | None = None) -> None:
        self.url = parse_url(url)
        if not 1 <= system_id <= 255 or not 1 <= component_id <= 255:
            raise ValueError("system_id and component_id must be in 1..255")
        if not (math.isfinite(setpoint_rate_hz) and setpoint_rate_hz >= 20.0):
            raise ValueError(
                f"setpoint_rate_hz must be >= 20 (PX4 needs a steady stream), got {setpoint_rate_hz}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        self.mav = mavlink2.MAVLink(_Writer(self), srcSystem=system_id, srcComponent=component_id)
        if signing_key is not None:
            self.mav.signing.secret_key = bytes(signing_key)
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100000)
            self.mav.signing.sign_outgoing = True
        self.target_system = int(target_system)
        self.target_component = 1
        self.setpoint_period_s = 1.0 / float(setpoint_rate_hz)
        self._tlog_path = Path(tlog_path) if tlog_path is not None else None
        self._tlog: BinaryIO | None = None
        self._transport: Any = None
        self._serial: Any = None
        self._serial_thread: threading.Thread | None = None
        self._peer: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._init_telemetry(target_system)
        self._acks: dict[int, list[asyncio.Future]] = {}
        self._param_waiters: dict[str, list[asyncio.Future]] = {}
        self._tasks: list[asyncio.Task] = []
        self._stream_task: asyncio.Task | None = None
        self._setpoint = VelocityBodySetpoint()
        self._setpoints_sent = 0
        self._closed = False
        self._connected = asyncio.Event()
        self.bad_frames = 0

    # ---------------------------------------------------------------- transport
    async def connect(self, timeout_s: float = 10.0) -> None:
        self._loop = asyncio.get_running_loop()
        u = self.url
        if u.scheme == "udpin":
            self._transport, _ = await self._loop.create_datagram_endpoint(
                lambda: _Udp(self._on_data), local_addr=(u.host, u.port))
        elif u.scheme == "udpout":
            self._peer = (u.host, u.port)
            self._transport, _ = await self._loop.create_datagram_endpoint(
                lambda: _Udp(self._on_data), remote_addr=(u.host, u.port))
        else:
            self._open_serial(u)
        if self._tlog_path is not None:
            self._tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = self._tlog_path.open("wb")
        self._tasks.append(asyncio.create_task(self._heartbeat_loop(), name="link-heartbeat"))
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        except TimeoutError:
            await self.close()
            raise ConnectionTimeoutError(
                f"no autopilot heartbeat on {u.scheme}://{u.host}:{u.port} within {timeout_s} s; "
                "is the vehicle (or simulator) running and sending to this address?") from None

    def _open_serial(self, u: LinkUrl) -> None:
        try:
            import serial  # type: ignore[import-not-found]
        except ImportError:
            raise LinkError(
                "serial:// URLs need pyserial, which is not installed; install it "
                "(pip install pyserial) or connect over UDP") from None
        try:
            self._serial = serial.Serial(u.host, u.port, timeout=0.05)
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open serial port {u.host} at {u.port} baud: {exc}") from None
        loop = self._loop
        assert loop is not None

        def reader() -> None:
            while not self._closed:
                try:
                    data = self._serial.read(512)
                except (OSError, TypeError):
                    break
                if data:
                    loop.call_soon_threadsafe(self._on_data, data, None)

        self._serial_thread = threading.Thread(target=reader, name="link-serial", daemon=True)
        self._serial_thread.start()

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        tasks = [t for t in [*self._tasks, self._stream_task] if t is not None]
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        self._stream_task = None
        if self._transport is not None:
            self._transport.close()
        if self._serial is not None:
            self._serial.close()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def _send_bytes(self, buf: bytes) -> None:
        if self._closed:
            return
        if self._serial is not None:
            self._serial.write(buf)
        elif self._transport is not None and self._peer is not None:
            if self.url.scheme == "udpout":
                self._transport.sendto(buf)
            else:  # udpin: the autopilot's address (topology), the last sender before it
                self._transport.sendto(buf, self.topology.autopilot_address or self._peer)

    def _on_data(self, data: bytes, addr: Any) -> None:
        if self._closed:
            return
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink2.MAVError:
            self.bad_frames += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_frames += 1
                continue
            if self.url.scheme == "udpin" and addr is not None:
                self._peer = addr  # the last sender: where to send until the autopilot is known
            self._handle(msg, addr)

    def _handle(self, msg: Any, addr: Any = None) -> None:
        """One received message: recorded to the tlog (every frame, as received), then
        routed by its source (:meth:`TelemetryHub._ingest`). Commands go to the address the
        autopilot's own frames come from, never to another component's."""
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(msg.get_msgbuf()))
        role = self._ingest(msg, addr, (msg.get_seq(), msg.get_crc()))
        if role != ROLE_AUTOPILOT:
            return
        self.target_system = self.topology.target_system
        if not self._connected.is_set():
            self.target_component = self.topology.autopilot_component or 1
            self._connected.set()

    def _on_autopilot_message(self, msg: Any) -> None:
        name = msg.get_type()
        if name == "COMMAND_ACK":
            if not _addressed_to(msg, self.mav.srcSystem, self.mav.srcComponent):
                return  # the autopilot answering a GCS or another onboard computer
            for fut in self._acks.get(msg.command, []):
                if not fut.done():
                    fut.set_result(msg)
        elif name == "PARAM_VALUE":
            pid = _param_id(msg.param_id)
            for fut in self._param_waiters.get(pid, []):
                if not fut.done():
                    fut.set_result(msg)

    async def _heartbeat_loop(self) -> None:
        while True:
            self.mav.heartbeat_send(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink2.MAV_STATE_ACTIVE)
            await asyncio.sleep(1.0)

    # ---------------------------------------------------------------- telemetry
    # ---------------------------------------------------------------- commands
    def _require_open(self) -> None:
        if self._closed or self._loop is None:
            raise LinkClosedError("the link is not connected: call connect() first")

    async def command_long(self, command: int, *params: float, what: str = "") -> Any:
        """Send COMMAND_LONG and wait for its final COMMAND_ACK, retrying like MAVSDK.

        Raises CommandError(result) for anything but ACCEPTED, CommandError(None) when no
        answer came after ``COMMAND_RETRIES`` retries of ``COMMAND_TIMEOUT_S`` each.
        """
        self._require_open()
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        fut_list = self._acks.setdefault(command, [])
        try:
            for attempt in range(COMMAND_RETRIES + 1):
                fut = self._loop.create_future()  # type: ignore[union-attr]
                fut_list.append(fut)
                self.mav.command_long_send(self.target_system, self.target_component, command,
                                           attempt, *p)
                timeout = COMMAND_TIMEOUT_S
                while True:
                    try:
                        ack = await asyncio.wait_for(asyncio.shield(fut), timeout)
                    except TimeoutError:
                        break
                    fut_list.remove(fut)
                    if ack.result == _IN_PROGRESS:
                        fut = self._loop.create_future()  # type: ignore[union-attr]
                        fut_list.append(fut)
                        timeout = IN_PROGRESS_TIMEOUT_S
                        continue
                    if ack.result == 0:
                        return ack
                    raise CommandError(command, int(ack.result), what)
                if fut in fut_list:
                    fut_list.remove(fut)
                if timeout == IN_PROGRESS_TIMEOUT_S:
                    break  # IN_PROGRESS then silence: do not resend a running command
            raise CommandError(command, None, what)
        finally:
            if not fut_list:
                self._acks.pop(command, None)

    async def set_px4_mode(self, main: int, sub: int = 0) -> None:
        await self.command_long(mavlink2.MAV_CMD_DO_SET_MODE,
                                mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                                what=f"set mode {main}/{sub}")

    async def arm(self) -> None:
        await self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")

    async def disarm(self) -> None:
        await self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, what="disarm")

    async def takeoff(self) -> None:
        await self.command_long(mavlink2.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, _NAN, _NAN, _NAN, _NAN,
                                what="takeoff")

    async def land(self) -> None:
        await self.command_long(mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, _NAN, _NAN, _NAN, _NAN,
                                what="land")

    async def hold(self) -> None:
        await self.set_px4_mode(*PX4_MODE_HOLD)

    # ---------------------------------------------------------------- offboard
    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float) -> None:
        """Set the streamed setpoint. While the stream runs, a changed setpoint also goes out
        at once (so a decision reaches the vehicle without waiting for the next tick); the
        periodic stream keeps its own schedule."""
        new = VelocityBodySetpoint(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s)
        changed = new != self._setpoint
        self._setpoint = new
        if changed and self._stream_task is not None and not self._stream_task.done():
            self._transmit_setpoint()

    @property
    def setpoint(self) -> VelocityBodySetpoint:
        return self._setpoint

    @property
    def setpoints_sent(self) -> int:
        return self._setpoints_sent

    def _send_setpoint(self) -> None:
        """One periodic tick of the setpoint stream."""
        self._transmit_setpoint()

    def send_setpoint_now(self) -> None:
        """Send the current setpoint once, now, outside the stream's schedule (a lockstep
        client starts each simulator run with one; the stream keeps its own schedule)."""
        self._require_open()
        self._transmit_setpoint()

    def _transmit_setpoint(self) -> None:
        sp = self._setpoint
        t_ms = int((self._vehicle_time_s or 0.0) * 1000.0) & 0xFFFFFFFF
        self.mav.set_position_target_local_ned_send(
            t_ms, self.target_system, self.target_component, MAV_FRAME_BODY_NED,
            TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0,
            sp.forward_m_s, sp.right_m_s, sp.down_m_s, 0.0, 0.0, 0.0, 0.0, sp.yaw_rate_rad_s)
        self._setpoints_sent += 1

    async def _stream_loop(self) -> None:
        period = self.setpoint_period_s
        next_t = time.monotonic()
        while True:
            self._send_setpoint()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (loop was blocked): restart the schedule
                next_t = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def start_setpoint_stream(self) -> None:
        """Start streaming the current setpoint (idempotent)."""
        self._require_open()
        if self._stream_task is None or self._stream_task.done():
            self._stream_task = asyncio.create_task(self._stream_loop(), name="link-setpoints")

    async def stop_setpoint_stream(self) -> None:
        if self._stream_task is not None:
            self._stream_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._stream_task
            self._stream_task = None

    async def start_offboard(self) -> None:
        self.start_setpoint_stream()
        # PX4 needs setpoints flowing (>= 2 Hz) before it accepts OFFBOARD: send a few first.
        start = self._setpoints_sent
        while self._setpoints_sent - start < 5:
            await asyncio.sleep(self.setpoint_period_s)
        await self.set_px4_mode(*PX4_MODE_OFFBOARD)

    async def stop_offboard(self) -> None:
        try:
            await self.hold()
        finally:
            await self.stop_setpoint_stream()

    # ---------------------------------------------------------------- params
    async def _param_exchange(self, name: str, send: Callable[[], None]) -> Any:
        self._require_open()
        if not name or len(name) > 16:
            raise ParamError(f"parameter name {name!r} must be 1..16 characters")
        waiters = self._param_waiters.setdefault(name, [])
        try:
            for _ in range(COMMAND_RETRIES + 1):
                fut = self._loop.create_future()  # type: ignore[union-attr]
                waiters.append(fut)
                send()
                try:
                    return await asyncio.wait_for(fut, 1.0)
                except TimeoutError:
                    continue
                finally:
                    if fut in waiters:
                        waiters.remove(fut)
            raise ParamError(f"no PARAM_VALUE for {name!r}: the autopilot did not answer")
        finally:
            if not waiters:
                self._param_waiters.pop(name, None)

    async def _read_param_msg(self, name: str) -> Any:
        return await self._param_exchange(name, lambda: self.mav.param_request_read_send(
            self.target_system, self.target_component, name.encode(), -1))

    async def get_param(self, name: str) -> float:
        return _param_decode(await self._read_param_msg(name))

    async def set_param(self, name: str, value: float) -> float:
        current = await self._read_param_msg(name)
        ptype = current.param_type
        wire = _param_encode(value, ptype)
        reply = await self._param_exchange(name, lambda: self.mav.param_set_send(
            self.target_system, self.target_component, name.encode(), wire, ptype))
        got = _param_decode(reply)
        if not math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-6):
            raise ParamError(f"set {name} = {value} was not applied (autopilot reports {got})")
        return got


_INT_TYPES = {
    mavlink2.MAV_PARAM_TYPE_UINT8: "<B", mavlink2.MAV_PARAM_TYPE_INT8: "<b",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<H", mavlink2.MAV_PARAM_TYPE_INT16: "<h",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I", mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}


def _addressed_to(msg: Any, system_id: int, component_id: int) -> bool:
    """A COMMAND_ACK's (MAVLink 2 extension) target is us, or unset (0: MAVLink 1 senders)."""
    ts = int(getattr(msg, "target_system", 0) or 0)
    tc = int(getattr(msg, "target_component", 0) or 0)
    return ts in (0, system_id) and tc in (0, component_id)


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


def _param_decode(msg: Any) -> float:
    """PX4 encodes integer parameters bytewise in the float field."""
    fmt = _INT_TYPES.get(msg.param_type)
    if fmt is None:
        return float(msg.param_value)
    raw = struct.pack("<f", msg.param_value)
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, raw[:size])[0])


def _param_encode(value: float, ptype: int) -> float:
    fmt = _INT_TYPES.get(ptype)
    if fmt is None:
        return float(value)
    if float(value) != int(value):
        raise ParamError(f"parameter is an integer (MAVLink type {ptype}); got {value}")
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]
