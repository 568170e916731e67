"""asyncio UDP transport around the sans-I/O autopilot core: links, clock, signing, faults.

One :class:`VehicleEndpoint` puts one simulated vehicle on the network where PX4 SITL
instance ``i`` stands (:class:`PortPlan`):

* API (onboard) link: bound to local port ``14580 + i``, sends to ``127.0.0.1:14540 + i``;
* ground-station link: bound to local port ``18570 + i``, sends to ``127.0.0.1:14550``.

Like PX4's UDP links, each link starts by sending to that default remote address and latches
on to the source address of the first datagram it receives ("partner IP"); from then on it
sends only there (set ``PortPlan.relatch_peer`` to follow the latest sender instead).

Each link owns a pymavlink MAVLink 2 codec (own sequence numbers, the vehicle's system and
component id). Parsing is per datagram and never raises: malformed, truncated or random
bytes are counted in :class:`LinkStats` and skipped. A datagram carries whole frames, so a
partial frame at its end is discarded rather than joined with the next datagram.

Signing (:class:`SigningConfig`): outgoing frames are signed; incoming frames that are
unsigned or carry a bad signature are dropped and counted, except the few message types PX4
accepts unsigned (HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION).

Clock (:class:`SimClock`): simulated time = ``speed_factor`` x wall time since start. The
endpoint wakes at the core's next timer mapped to an absolute wall-clock deadline, so timing
never drifts. When the process cannot keep up (the deadline was missed by more than
``max_lag_s`` wall seconds) the clock slips: simulated time resumes from the missed deadline,
so the vehicle runs slower than asked instead of skipping time. Slips are counted.
"""

from __future__ import annotations

import asyncio
import math
import re
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.faults import FaultInjector, LinkFaults

LINK_API = "api"
LINK_GCS = "gcs"

MAVLINK_SIGNING_EPOCH_UNIX_S = 1420070400
"""MAVLink 2 signing timestamps count 10 us units from 2015-01-01 00:00:00 UTC."""

PX4_UNSIGNED_ALLOWED_MSG_IDS = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink2.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink2.MAVLINK_MSG_ID_COLLISION,
    }
)
"""Message ids PX4 accepts without a valid signature when signing is on."""

_PARSER_RESET_EXPECTED = mavlink2.HEADER_LEN_V1 + 2
_MAX_CATCH_UP = 5000  # due times served per wake-up before yielding to the event loop


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class PortPlan:
    """UDP ports of every instance, PX4 SITL layout by default.

    Instance ``i`` binds ``bind_host:api_local_base + i`` and sends to
    ``remote_host:api_remote_base + i`` (API link); its ground-station link binds
    ``bind_host:gcs_local_base + i`` and sends to ``remote_host:gcs_remote_port`` (the same
    port for every instance, as in PX4). ``gcs_enabled=False`` opens no ground-station link.
    """

    api_local_base: int = 14580
    api_remote_base: int = 14540
    gcs_local_base: int = 18570
    gcs_remote_port: int = 14550
    remote_host: str = "127.0.0.1"
    bind_host: str = "0.0.0.0"
    gcs_enabled: bool = True
    relatch_peer: bool = False

    def __post_init__(self) -> None:
        for name in ("api_local_base", "api_remote_base", "gcs_local_base", "gcs_remote_port"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 65535):
                raise ValueError(f"PortPlan.{name} must be a UDP port in 1..65535, got {v!r}")

    def check_instances(self, count: int) -> None:
        """Raise ValueError when ``count`` instances would need ports above 65535."""
        top = max(self.api_local_base, self.api_remote_base, self.gcs_local_base) + count - 1
        if top > 65535:
            raise ValueError(
                f"{count} instances need UDP ports up to {top}, above 65535: lower the port "
                "bases or run fewer instances"
            )

    def api_local(self, instance: int) -> tuple[str, int]:
        return (self.bind_host, self.api_local_base + instance)

    def api_remote(self, instance: int) -> tuple[str, int]:
        return (self.remote_host, self.api_remote_base + instance)

    def gcs_local(self, instance: int) -> tuple[str, int]:
        return (self.bind_host, self.gcs_local_base + instance)

    def gcs_remote(self, instance: int) -> tuple[str, int]:
        return (self.remote_host, self.gcs_remote_port)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 message signing of a link.

    key: the 32-byte shared secret. link_id: the signing link id stamped on outgoing frames.
    allowed_unsigned_msg_ids: message ids accepted without a valid signature.
    """

    key: bytes
    link_id: int = 0
    allowed_unsigned_msg_ids: frozenset[int] = PX4_UNSIGNED_ALLOWED_MSG_IDS

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise ValueError(
                "SigningConfig.key must be exactly 32 bytes (a MAVLink 2 secret key); "
                "parse a 64-hex-digit string with parse_signing_key()"
            )
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise ValueError(f"SigningConfig.link_id must be in 0..255, got {self.link_id!r}")


def parse_signing_key(text: str) -> bytes:
    """A MAVLink 2 secret key from 64 hex digits (an optional ``0x`` prefix is allowed)."""
    s = text.strip()
    if s.lower().startswith("0x"):
        s = s[2:]
    if not re.fullmatch(r"[0-9a-fA-F]{64}", s):
        raise ValueError(
            f"signing key must be 64 hex digits (32 bytes), got {len(s)} characters"
            + ("" if re.fullmatch(r"[0-9a-fA-F]*", s) else " with non-hex characters")
            + "; generate one with: python -c \"import secrets; print(secrets.token_hex(32))\""
        )
    return bytes.fromhex(s)


def signing_timestamp_now() -> int:
    """Current MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int(max(time.time() - MAVLINK_SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


# ------------------------------------------------------------------------------ clock


class SimClock:
    """Maps wall-clock seconds to simulated seconds: ``sim = speed_factor * wall``.

    Pure arithmetic on the wall times it is given (the endpoint passes its event loop's
    monotonic clock). ``rebase`` makes the clock slip: from ``wall_s`` on, simulated time
    continues from ``sim_s``.
    """

    def __init__(self, speed_factor: float, wall_start_s: float, sim_start_s: float = 0.0):
        if not (isinstance(speed_factor, int | float) and math.isfinite(speed_factor)):
            raise ValueError(f"speed factor must be a finite number, got {speed_factor!r}")
        if speed_factor <= 0:
            raise ValueError(f"speed factor must be > 0 (1 = real time), got {speed_factor!r}")
        self.speed_factor = float(speed_factor)
        self._wall0 = float(wall_start_s)
        self._sim0 = float(sim_start_s)
        self.wall_start_s = float(wall_start_s)
        self.slips = 0
        self.slipped_sim_s = 0.0

    def sim_at(self, wall_s: float) -> float:
        return self._sim0 + (wall_s - self._wall0) * self.speed_factor

    def wall_at(self, sim_s: float) -> float:
        return self._wall0 + (sim_s - self._sim0) / self.speed_factor

    def rebase(self, sim_s: float, wall_s: float) -> None:
        self.slipped_sim_s += max(self.sim_at(wall_s) - sim_s, 0.0)
        self._sim0, self._wall0 = float(sim_s), float(wall_s)
        self.slips += 1

    def achieved_speed_factor(self, wall_s: float) -> float:
        """Simulated seconds per wall second since the start, slips included."""
        elapsed = wall_s - self.wall_start_s
        return self.sim_at(wall_s) / elapsed if elapsed > 0 else self.speed_factor


# ------------------------------------------------------------------------------ links


@dataclass
class LinkStats:
    """Counters of one link. ``bad_frames``: bytes that did not decode to a message
    (garbage, bad CRC, truncated frames); ``rejected_unsigned`` / ``rejected_bad_signature``:
    frames dropped by signing; ``dropped_wrong_target``: not for this system."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    send_errors: int = 0


def _new_codec(system_id: int, component_id: int, signing: SigningConfig | None) -> Any:
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    if signing is not None:
        allowed = signing.allowed_unsigned_msg_ids
        mav.signing.secret_key = bytes(signing.key)
        mav.signing.sign_outgoing = True
        mav.signing.link_id = signing.link_id
        mav.signing.timestamp = signing_timestamp_now()
        mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
    return mav


class MavlinkCodec:
    """Per-link MAVLink 2 packing and robust per-datagram parsing (no I/O)."""

    def __init__(self, system_id: int, component_id: int, signing: SigningConfig | None,
                 stats: LinkStats) -> None:
        self.mav = _new_codec(system_id, component_id, signing)
        self.signing = signing
        self.stats = stats

    def pack(self, msg: Any) -> bytes:
        """Encode ``msg`` with this link's next sequence number (signed if configured)."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def parse(self, datagram: bytes) -> list[Any]:
        """Decoded messages of one datagram; never raises. Bad input is only counted."""
        mav = self.mav
        st = self.stats
        out: list[Any] = []
        chunk: bytes = datagram
        # Every call consumes >= 1 byte or returns None, so this bound is never the limit
        # for well-behaved input; it guarantees termination for anything else.
        for _ in range(len(datagram) + 2):
            try:
                m = mav.parse_char(chunk)
            except Exception:  # noqa: BLE001 - any codec failure is a bad frame
                st.bad_frames += 1
                chunk = b""
                continue
            chunk = b""
            if m is None:
                break
            if isinstance(m, mavlink2.MAVLink_bad_data):
                self._count_bad(m)
            elif isinstance(m, mavlink2.MAVLink_unknown):
                st.unknown_messages += 1
            else:
                out.append(m)
        if mav.buf_len() > 0:  # a truncated frame at the end of the datagram
            st.bad_frames += 1
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = _PARSER_RESET_EXPECTED
        mav.have_prefix_error = False
        st.messages_in += len(out)
        return out

    def _count_bad(self, m: Any) -> None:
        if getattr(m, "reason", "") == "Invalid signature":
            data = bytes(m.data)
            signed = len(data) > 2 and data[0] == mavlink2.PROTOCOL_MARKER_V2 and (
                data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
            )
            if signed:
                self.stats.rejected_bad_signature += 1
            else:
                self.stats.rejected_unsigned += 1
        else:
            self.stats.bad_frames += 1


class _FaultGate:
    """Runs datagrams (or (datagram, address) pairs) through a FaultInjector on the event
    loop's clock."""

    def __init__(self, injector: FaultInjector, deliver: Callable[[Any], None],
                 loop: asyncio.AbstractEventLoop) -> None:
        self.injector = injector
        self._deliver = deliver
        self._loop = loop
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf

    def push(self, item: Any) -> None:
        self.injector.submit(item, self._loop.time())
        self._release()

    def _on_timer(self) -> None:
        self._timer = None
        self._timer_at = math.inf
        self._release()

    def _release(self) -> None:
        for d in self.injector.release(self._loop.time()):
            self._deliver(d)
        nxt = self.injector.next_due_s()
        if nxt < self._timer_at:
            if self._timer is not None:
                self._timer.cancel()
            self._timer = self._loop.call_at(nxt, self._on_timer)
            self._timer_at = nxt

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


class UdpLink(asyncio.DatagramProtocol):
    """One MAVLink UDP link: socket, codec, partner-address latch, signing and faults.

    ``on_messages(link_name, messages)`` is called on the event loop for each datagram
    that decoded to at least one message. ``on_datagram(link_name, data)``, when given, sees
    every raw datagram first (after the incoming fault model). With ``remote_addr=None``
    nothing is sent until a peer has spoken.
    """

    def __init__(
        self,
        name: str,
        local_addr: tuple[str, int],
        remote_addr: tuple[str, int] | None,
        *,
        system_id: int,
        component_id: int,
        on_messages: Callable[[str, list[Any]], None],
        signing: SigningConfig | None = None,
        faults_in: FaultInjector | None = None,
        faults_out: FaultInjector | None = None,
        relatch_peer: bool = False,
        on_datagram: Callable[[str, bytes], None] | None = None,
    ) -> None:
        self.name = name
        self.local_addr = local_addr
        self.peer = remote_addr
        self.peer_latched = False
        self.relatch_peer = relatch_peer
        self.stats = LinkStats()
        self.codec = MavlinkCodec(system_id, component_id, signing, self.stats)
        self._on_messages = on_messages
        self._on_datagram = on_datagram
        self._faults_in = faults_in
        self._faults_out = faults_out
        self._gate_in: _FaultGate | None = None
        self._gate_out: _FaultGate | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self._sock: socket.socket | None = None
        self._via_transport = False  # the socket was full: queue in asyncio until drained
        self._mirrors: list[Callable[[bytes], None]] = []
        self._closed = False

    async def open(self, loop: asyncio.AbstractEventLoop) -> None:
        """Bind the local socket. Raises OSError with the port in the message if taken."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(self.local_addr)
            sock.setblocking(False)
            await loop.create_datagram_endpoint(lambda: self, sock=sock)
        except OSError as e:
            sock.close()
            raise OSError(
                e.errno,
                f"cannot bind the {self.name} link to UDP {self.local_addr[0]}:"
                f"{self.local_addr[1]} ({e.strerror}); is another simulator or PX4 SITL "
                "running on this port? choose other ports or instance numbers",
            ) from e
        self._sock = sock
        if self._faults_in is not None:
            self._gate_in = _FaultGate(self._faults_in, self._receive, loop)
        if self._faults_out is not None:
            self._gate_out = _FaultGate(self._faults_out, self._sendto_peer, loop)

    # asyncio.DatagramProtocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._closed:
            return
        if self._gate_in is not None:
            self._gate_in.push((bytes(data), addr))
        else:
            self._receive((data, addr))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable and similar: nobody listens yet; keep going.
        self.stats.send_errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self._closed = True

    # receive / send
    def _receive(self, item: tuple[bytes, tuple[str, int]]) -> None:
        data, addr = item
        if self._closed:
            return
        if not self.peer_latched or self.relatch_peer:
            self.peer = (addr[0], addr[1])
            self.peer_latched = True
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        if self._on_datagram is not None:
            self._on_datagram(self.name, data)
        msgs = self.codec.parse(data)
        if msgs:
            self._on_messages(self.name, msgs)

    def inject(self, datagram: bytes) -> None:
        """Take ``datagram`` as if it had arrived, without moving the peer: what another
        component on the vehicle's bus or a second route hands the vehicle."""
        if self._closed:
            return
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(datagram)
        msgs = self.codec.parse(datagram)
        if msgs:
            self._on_messages(self.name, msgs)

    def add_mirror(self, callback: Callable[[bytes], None]) -> None:
        """Call ``callback(datagram)`` with every datagram sent to the peer (a second route)."""
        self._mirrors.append(callback)

    def send_one(self, msg: Any) -> None:
        """Pack ``msg`` and send it as one datagram to the current peer."""
        if self._closed or self.transport is None:
            return
        buf = self.codec.pack(msg)
        if self._gate_out is not None:
            self._gate_out.push(buf)
        else:
            self._sendto_peer(buf)
        self.stats.messages_out += 1

    def send(self, msgs: Iterable[Any]) -> None:
        """Pack and send each message as one datagram to the current peer."""
        if self._closed or self.transport is None:
            return
        pack = self.codec.pack
        out = self._gate_out.push if self._gate_out is not None else self._sendto_peer
        n = 0
        for m in msgs:
            out(pack(m))
            n += 1
        self.stats.messages_out += n

    def send_raw(self, datagram: bytes) -> None:
        """Send already-encoded bytes (through the outgoing fault model, if any)."""
        if self._closed or self.transport is None:
            return
        if self._gate_out is not None:
            self._gate_out.push(datagram)
        else:
            self._sendto_peer(datagram)

    def _sendto_peer(self, datagram: bytes) -> None:
        if self._closed or self.transport is None or self.peer is None:
            return
        try:
            # Straight to the socket (cheaper than the transport's checks); if it is full,
            # let asyncio queue datagrams until its buffer has drained, to keep the order.
            if self._via_transport and self.transport.get_write_buffer_size() == 0:
                self._via_transport = False
            if self._via_transport or self._sock is None:
                self.transport.sendto(datagram, self.peer)
            else:
                try:
                    self._sock.sendto(datagram, self.peer)
                except (BlockingIOError, InterruptedError):
                    self._via_transport = True
                    self.transport.sendto(datagram, self.peer)
        except OSError:
            self.stats.send_errors += 1
            return
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(datagram)
        for mirror in self._mirrors:
            mirror(datagram)

    def fault_stats(self) -> dict[str, dict[str, int] | None]:
        """Counters of the incoming ("in") and outgoing ("out") fault models (None: off)."""
        return {
            d: (vars(g.injector.stats).copy() if g is not None else None)
            for d, g in (("in", self._gate_in), ("out", self._gate_out))
        }

    def close(self) -> None:
        self._closed = True
        for gate in (self._gate_in, self._gate_out):
            if gate is not None:
                gate.close()
        if self.transport is not None:
            self.transport.close()


# --------------------------------------------------------------------------- vehicle


class AutopilotCore(Protocol):
    """What the endpoint needs from the sans-I/O autopilot (simvehicle.autopilot)."""

    def handle(self, msg: Any, now_s: float, link: str = ...) -> Any: ...
    def poll(self, now_s: float) -> list[tuple[str | None, Any]]: ...
    def next_timer_s(self) -> float: ...
    def events(self) -> list[str]: ...


EventLogger = Callable[[int, float, str], None]
"""Called with (instance, simulated time s, state-change line)."""


@dataclass(frozen=True)
class EndpointConfig:
    """Transport settings shared by all instances.

    speed_factor: simulated seconds per wall second. max_lag_s: wall seconds a deadline may
    be missed by before the clock slips (None: never slip, simulated time stays
    speed_factor x wall time and the core catches up in bigger steps).
    faults_in / faults_out: fault models of datagrams arriving at / leaving the vehicle on
    every link (None: perfect). fault_seed: seeds all injectors (per instance, link and
    direction independently).
    """

    ports: PortPlan = field(default_factory=PortPlan)
    speed_factor: float = 1.0
    max_lag_s: float | None = 0.1
    signing: SigningConfig | None = None
    faults_in: LinkFaults | None = None
    faults_out: LinkFaults | None = None
    fault_seed: int = 0

    def __post_init__(self) -> None:
        SimClock(self.speed_factor, 0.0)  # validates the speed factor
        if self.max_lag_s is not None and not (
            math.isfinite(self.max_lag_s) and self.max_lag_s > 0
        ):
            raise ValueError(f"max_lag_s must be > 0 s or None, got {self.max_lag_s!r}")


class VehicleEndpoint:
    """One simulated vehicle on UDP: the autopilot core, its links and its timer.

    The core is only touched from the event loop thread. Call :meth:`start` in a running
    loop and :meth:`close` when done (closes the sockets).
    """

    def __init__(
        self,
        core: AutopilotCore,
        instance: int,
        config: EndpointConfig,
        *,
        system_id: int,
        component_id: int = 1,
        on_event: EventLogger | None = None,
    ) -> None:
        self.core = core
        self.instance = instance
        self.config = config
        self.system_id = system_id
        self.component_id = component_id
        self.on_event = on_event
        self.on_sent: Callable[[list[tuple[str | None, Any]]], None] | None = None  # a view
        self.links: dict[str, UdpLink] = {}
        self.clock: SimClock | None = None
        self.timer_guard_hits = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._deadline_sim: float | None = None
        self._last_now = 0.0
        self._closed = False

    # lifecycle
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._loop = loop
        cfg = self.config
        ports = cfg.ports
        i = self.instance
        plan = [(LINK_API, ports.api_local(i), ports.api_remote(i))]
        if ports.gcs_enabled:
            plan.append((LINK_GCS, ports.gcs_local(i), ports.gcs_remote(i)))
        seeds = np.random.SeedSequence([cfg.fault_seed, i]).spawn(2 * len(plan))
        try:
            for k, (name, local, remote) in enumerate(plan):
                link = UdpLink(
                    name, local, remote,
                    system_id=self.system_id,
                    component_id=self.component_id,
                    on_messages=self._on_messages,
                    signing=cfg.signing,
                    faults_in=_injector(cfg.faults_in, seeds[2 * k]),
                    faults_out=_injector(cfg.faults_out, seeds[2 * k + 1]),
                    relatch_peer=ports.relatch_peer,
                )
                await link.open(loop)
                self.links[name] = link
        except BaseException:
            self.close()
            raise
        self.clock = SimClock(cfg.speed_factor, loop.time())
        self._poll_at(0.0)
        self._schedule(0.0)

    def close(self) -> None:
        self._closed = True
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for link in self.links.values():
            link.close()

    # time
    def sim_now(self) -> float:
        """Current simulated time (s); never goes backwards."""
        assert self.clock is not None and self._loop is not None
        return max(self.clock.sim_at(self._loop.time()), self._last_now)

    def achieved_speed_factor(self) -> float:
        assert self.clock is not None and self._loop is not None
        return self.clock.achieved_speed_factor(self._loop.time())

    # core driving
    def _on_messages(self, link: str, msgs: list[Any]) -> None:
        if self._closed:
            return
        now = self.sim_now()
        caught_up = self._catch_up(now)
        for m in msgs:
            self.core.handle(m, now, link)
        self._poll_at(now)
        self._schedule(now, immediately=not caught_up)

    def _tick(self) -> None:
        self._timer = None
        if self._closed:
            return
        assert self.clock is not None and self._loop is not None
        wall = self._loop.time()
        now = self.clock.sim_at(wall)
        deadline = self._deadline_sim
        lag = self.config.max_lag_s
        if deadline is not None and lag is not None and wall - self.clock.wall_at(deadline) > lag:
            self.clock.rebase(deadline, wall)
            now = deadline
        now = max(now, self._last_now)
        self._schedule(now, immediately=not self._catch_up(now))

    def _catch_up(self, now: float) -> bool:
        """Serve every timer due by ``now`` at its own simulated time, in order.

        The event loop wakes at most about once per millisecond; at 50x that is 50 ms of
        simulated time, in which a 100 Hz stream is due five times. Serving each due time
        separately keeps every stream at its rate and every message at its own
        time_boot_ms (they leave in a burst). False if the work was cut short (the caller
        resumes at once).
        """
        core = self.core
        for _ in range(_MAX_CATCH_UP):
            nxt = float(core.next_timer_s())
            if not nxt <= now:  # also stops on NaN
                return True
            self._poll_at(max(nxt, self._last_now))
        return False

    def _poll_at(self, t: float) -> None:
        self._last_now = t
        out = self.core.poll(t)
        if out:
            self._send(out)
        if self.on_event is not None:
            for line in self.core.events():
                self.on_event(self.instance, t, line)

    def _send(self, out: list[tuple[str | None, Any]]) -> None:
        if self.on_sent is not None:
            self.on_sent(out)
        links = self.links
        for link_name, msg in out:
            if link_name is None:
                for link in links.values():
                    link.send_one(msg)
            else:
                link = links.get(link_name)
                if link is not None:
                    link.send_one(msg)

    def _schedule(self, now: float, immediately: bool = False) -> None:
        if self._closed:
            return
        assert self.clock is not None and self._loop is not None
        nxt = float(self.core.next_timer_s())
        if immediately:
            nxt = now
        elif not math.isfinite(nxt):
            nxt = now + 1.0  # nothing due: look again in a simulated second
        elif nxt <= now:
            # A core that asks to be woken in the past would make the loop spin.
            self.timer_guard_hits += 1
            nxt = now + 1e-4
        if self._timer is not None:
            if self._deadline_sim == nxt:
                return
            self._timer.cancel()
        self._deadline_sim = nxt
        self._timer = self._loop.call_at(self.clock.wall_at(nxt), self._tick)

    # introspection
    def summary(self) -> str:
        """One line for the exit log: simulated time, crashes, link counters."""
        core = self.core
        parts = []
        if self.clock is not None and self._loop is not None:
            parts.append(
                f"sim time {self.sim_now():.1f} s (x{self.achieved_speed_factor():.2f}, "
                f"{self.clock.slips} clock slips)"
            )
        parts.append(f"crashes {getattr(core, 'crash_count', '?')}")
        for name, link in self.links.items():
            s = link.stats
            text = f"{name} in {s.messages_in} out {s.messages_out} bad {s.bad_frames}"
            if self.config.signing is not None:
                text += (
                    f" rejected unsigned {s.rejected_unsigned} bad signature "
                    f"{s.rejected_bad_signature}"
                )
            parts.append(text)
        return ", ".join(parts)

    def stats(self) -> dict[str, Any]:
        """Counters of every link plus clock figures, as plain data."""
        out: dict[str, Any] = {name: vars(link.stats).copy() for name, link in self.links.items()}
        if self.clock is not None and self._loop is not None:
            out["sim_time_s"] = self.sim_now()
            out["achieved_speed_factor"] = self.achieved_speed_factor()
            out["clock_slips"] = self.clock.slips
        return out


def _injector(faults: LinkFaults | None, seed: np.random.SeedSequence) -> FaultInjector | None:
    if faults is None or faults.is_perfect:
        return None
    return FaultInjector(faults, seed)
