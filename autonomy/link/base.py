"""The capability-shaped vehicle link interface the runtime flies through.

A :class:`VehicleLink` hides the MAVLink library behind four capabilities, named like
MAVSDK's plugins so a second backend can sit behind the same interface:

* telemetry — the latest decoded LOCAL_POSITION_NED / ATTITUDE / OBSTACLE_DISTANCE /
  HEARTBEAT / EXTENDED_SYS_STATE (``latest(name)``; vehicle state from the autopilot
  component alone, range data from every component merged: :mod:`autonomy.link.topology`),
  the vehicle clock (``vehicle_time_s``, from ``time_boot_ms``), the wall age of the newest telemetry (``telemetry_age_s``), and
  every received message as an asyncio queue (``subscribe``) or a callback (``add_listener``);
* action — ``arm``, ``disarm``, ``takeoff``, ``land``, ``hold``;
* offboard — ``start_offboard`` (setpoint stream first, then the switch to OFFBOARD, as PX4
  requires), ``set_velocity_body`` (body forward/right/down m/s, yaw rate rad/s, positive =
  clockwise seen from above), ``stop_offboard``;
* params — ``get_param``, ``set_param``.

Failures raise :class:`LinkError` subclasses; a command the vehicle refuses raises
:class:`CommandError` carrying the MAVLink ``MAV_RESULT`` (``None`` = no answer at all).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from autonomy.link.ranges import RangeMergeConfig, RangeMerger
from autonomy.link.topology import (
    RANGE_MESSAGES,
    ROLE_AUTOPILOT,
    ROLE_DUPLICATE,
    ROLE_RANGE,
    LinkTopology,
)

MAV_RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED",
}

# PX4 custom modes (main, sub): custom_mode = main << 16 | sub << 24.
PX4_MODE_POSCTL = (3, 0)
PX4_MODE_OFFBOARD = (6, 0)
PX4_MODE_TAKEOFF = (4, 2)
PX4_MODE_HOLD = (4, 3)
PX4_MODE_LAND = (4, 6)
_PX4_MODE_NAMES = {PX4_MODE_POSCTL: "Position", PX4_MODE_OFFBOARD: "Offboard",
                   PX4_MODE_TAKEOFF: "Takeoff", PX4_MODE_HOLD: "Hold", PX4_MODE_LAND: "Land"}
MAV_STATE_CRITICAL = 5
"""HEARTBEAT.system_status while a PX4 failsafe is active (PX4-COMPAT)."""


def px4_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT ``custom_mode``."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


def px4_mode_name(mode: tuple[int, int]) -> str:
    """A PX4 (main, sub) mode as QGC names it, or "main M sub S" for the others."""
    return _PX4_MODE_NAMES.get(mode, f"main {mode[0]} sub {mode[1]}")


class LinkError(RuntimeError):
    """The link cannot do what was asked; the message says why and what to do."""


class LinkClosedError(LinkError):
    """The link was closed (or never opened)."""


class ConnectionTimeoutError(LinkError):
    """No autopilot heartbeat arrived in time."""


class CommandError(LinkError):
    """A MAVLink command was refused or not answered.

    result: the final ``MAV_RESULT`` (0 ACCEPTED ... 6 CANCELLED) or None when no
    COMMAND_ACK arrived after all retries. command: the MAV_CMD id.
    """

    def __init__(self, command: int, result: int | None, what: str = "") -> None:
        self.command = int(command)
        self.result = result
        name = "no answer (timeout)" if result is None else MAV_RESULT_NAMES.get(result, str(result))
        label = what or f"command {command}"
        super().__init__(f"{label} failed: {name}")


class ParamError(LinkError):
    """A parameter could not be read or written."""


@dataclass(frozen=True)
class VelocityBodySetpoint:
    """What the offboard stream sends: body-frame velocity (m/s, FRD) and yaw rate (rad/s,
    positive = clockwise seen from above)."""

    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    down_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("forward_m_s", "right_m_s", "down_m_s", "yaw_rate_rad_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"setpoint {name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))


Listener = Callable[[Any], None]


class TelemetryHub:
    """The telemetry half of a link, shared by the backends: who sent what
    (:class:`~autonomy.link.topology.LinkTopology`), the newest autopilot message of each
    type, the merged range scan (:class:`~autonomy.link.ranges.RangeMerger`), subscriber
    queues (oldest dropped when full), listeners, the wall time of the autopilot's last
    message and the vehicle clock. A backend passes every decoded message to
    :meth:`_ingest`; only the autopilot's messages and the merged OBSTACLE_DISTANCE (plus
    each DISTANCE_SENSOR, from any component of the vehicle) reach ``latest``, the queues
    and the listeners."""

    def _init_telemetry(self, target_system: int = 0,
                        ranges: RangeMergeConfig | None = None) -> None:
        self._latest: dict[str, Any] = {}
        self._queues: list[asyncio.Queue] = []
        self._listeners: list[Listener] = []
        self._last_rx_wall = -math.inf
        self._vehicle_time_s: float | None = None
        self.link_events: list[str] = []
        self._event_sinks: list[Callable[[str], None]] = []
        self.topology = LinkTopology(target_system, on_event=self._link_event)
        self.ranges = RangeMerger(_obstacle_distance_message, ranges, on_event=self._link_event)
        self._merged_scan: Any = None

    # ---------------------------------------------------------------- link events
    def _link_event(self, text: str) -> None:
        self.link_events.append(text)
        for sink in self._event_sinks:
            sink(text)

    def add_event_sink(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(text)`` for each link event (a GCS, another component or a second
        route appeared, a second range source ...); the ones so far are replayed first."""
        for text in self.link_events:
            callback(text)
        self._event_sinks.append(callback)

    # ---------------------------------------------------------------- routing
    def _ingest(self, msg: Any, address: Any = None,
                duplicate_key: tuple[int, int] | None = None, now_s: float | None = None,
                observed: bool = False) -> str:
        """Route one decoded message by the component it came from (see
        :mod:`autonomy.link.topology`); returns its role. ``duplicate_key``: (sequence,
        checksum) of its frame, to drop a second copy (None: not checked here). ``now_s``:
        the receive time on the wall clock (time.monotonic() when None; a replay passes the
        recorded one). ``observed``: the transport has already shown the frame to the
        topology (MAVSDK's raw connection sees every frame, MAVSDK delivers only some)."""
        now = time.monotonic() if now_s is None else float(now_s)
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        topo = self.topology
        if duplicate_key is not None and \
                topo.is_duplicate(src_sys, src_comp, duplicate_key, now):
            return ROLE_DUPLICATE
        name = msg.get_type()
        if observed:
            role = topo.role_of(name, src_sys, src_comp)
        elif name == "HEARTBEAT":
            role = topo.classify(name, src_sys, src_comp, mav_type=int(msg.type),
                                 autopilot=int(msg.autopilot), address=address, now_s=now)
        else:
            role = topo.classify(name, src_sys, src_comp, address=address, now_s=now)
        if role == ROLE_AUTOPILOT:
            self._last_rx_wall = now
            t_ms = getattr(msg, "time_boot_ms", None)
            if t_ms is not None:
                self._vehicle_time_s = t_ms / 1000.0
            if name in RANGE_MESSAGES:
                self._range(msg, src_sys, src_comp)
                return role
            self._latest[name] = msg
            self._on_autopilot_message(msg)
            self._fan_out(msg)
        elif role == ROLE_RANGE:
            self._range(msg, src_sys, src_comp)
        return role

    def _range(self, msg: Any, src_sys: int, src_comp: int) -> None:
        """One range message from any component of the vehicle: DISTANCE_SENSOR is kept and
        delivered as it is; both feed the merger, whose scan is delivered when it changed."""
        if msg.get_type() == "DISTANCE_SENSOR":
            self._latest["DISTANCE_SENSOR"] = msg
            self._fan_out(msg)
        t = self._vehicle_time_s
        if t is None:
            return
        att = self._latest.get("ATTITUDE")
        merged = self.ranges.add(msg, src_sys, src_comp, t,
                                 float(att.yaw) if att is not None else None)
        if merged is not None and merged is not self._merged_scan:
            self._merged_scan = merged
            self._latest["OBSTACLE_DISTANCE"] = merged
            self._fan_out(merged)

    def _on_autopilot_message(self, msg: Any) -> None:
        """Backend hook: one message from the autopilot, before it is fanned out."""

    def _fan_out(self, msg: Any) -> None:
        for q in self._queues:
            if q.full():
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()
            q.put_nowait(msg)
        for cb in self._listeners:
            cb(msg)

    def latest(self, name: str) -> Any | None:
        return self._latest.get(name)

    def subscribe(self, maxsize: int = 1000) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(maxsize=maxsize)
        self._queues.append(q)
        return q

    def unsubscribe(self, queue: asyncio.Queue) -> None:
        if queue in self._queues:
            self._queues.remove(queue)

    def add_listener(self, callback: Listener) -> None:
        self._listeners.append(callback)

    @property
    def telemetry_age_s(self) -> float:
        return time.monotonic() - self._last_rx_wall

    @property
    def vehicle_time_s(self) -> float | None:
        return self._vehicle_time_s


def _obstacle_distance_message(**fields: Any) -> Any:
    """A merged OBSTACLE_DISTANCE as a pymavlink message (header: system 0, component 0 =
    made by the link, not received)."""
    from pymavlink.dialects.v20 import common as mavlink2

    msg = mavlink2.MAVLink_obstacle_distance_message(**fields)
    msg._header = mavlink2.MAVLink_header(mavlink2.MAVLINK_MSG_ID_OBSTACLE_DISTANCE,
                                          srcSystem=0, srcComponent=0)
    return msg


class VehicleLink(ABC):
    """One connection to one autopilot. Use as ``async with`` or call connect/close."""

    # ---------------------------------------------------------------- lifecycle
    @abstractmethod
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the transport and wait for the autopilot's heartbeat (ConnectionTimeoutError)."""

    @abstractmethod
    async def close(self) -> None:
        """Stop every background task and close the transport. Idempotent."""

    async def __aenter__(self) -> VehicleLink:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ---------------------------------------------------------------- telemetry
    @abstractmethod
    def latest(self, name: str) -> Any | None:
        """Newest decoded message of type ``name`` (e.g. "ATTITUDE") from the autopilot."""

    @abstractmethod
    def subscribe(self, maxsize: int = 1000) -> asyncio.Queue:
        """A queue receiving every message from the autopilot (oldest dropped when full)."""

    @abstractmethod
    def unsubscribe(self, queue: asyncio.Queue) -> None:
        """Stop feeding ``queue``."""

    @abstractmethod
    def add_listener(self, callback: Listener) -> None:
        """Call ``callback(msg)`` for every message from the autopilot (in the event loop)."""

    @property
    @abstractmethod
    def telemetry_age_s(self) -> float:
        """Wall seconds since the last message from the autopilot (inf before any)."""

    @property
    @abstractmethod
    def vehicle_time_s(self) -> float | None:
        """Vehicle clock: newest ``time_boot_ms / 1000`` seen (None before any)."""

    @abstractmethod
    def add_event_sink(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(text)`` for each link event (what the link learns of the MAVLink
        system: a GCS, other components, a second route, a second range source)."""

    @property
    def armed(self) -> bool:
        hb = self.latest("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & 128)

    @property
    def flight_mode(self) -> tuple[int, int]:
        """PX4 (main, sub) mode from the last heartbeat, (0, 0) before any."""
        hb = self.latest("HEARTBEAT")
        return px4_mode(hb.custom_mode) if hb is not None else (0, 0)

    # ---------------------------------------------------------------- action
    @abstractmethod
    async def arm(self) -> None: ...

    @abstractmethod
    async def disarm(self) -> None: ...

    @abstractmethod
    async def takeoff(self) -> None:
        """MAV_CMD_NAV_TAKEOFF to the autopilot's takeoff altitude (MIS_TAKEOFF_ALT)."""

    @abstractmethod
    async def land(self) -> None: ...

    @abstractmethod
    async def hold(self) -> None:
        """Switch to Hold (PX4 AUTO.LOITER)."""

    # ---------------------------------------------------------------- offboard
    @abstractmethod
    async def start_offboard(self) -> None:
        """Start the setpoint stream (current setpoint, zero if none), then switch to OFFBOARD."""

    @abstractmethod
    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float) -> None:
        """Replace the streamed setpoint (takes effect on the next stream tick, no await)."""

    @abstractmethod
    async def stop_offboard(self) -> None:
        """Switch to Hold, then stop the setpoint stream."""

    @property
    @abstractmethod
    def setpoints_sent(self) -> int:
        """Setpoint messages sent by the stream so far."""

    # ---------------------------------------------------------------- params
    @abstractmethod
    async def get_param(self, name: str) -> float: ...

    @abstractmethod
    async def set_param(self, name: str, value: float) -> float:
        """Write a parameter; returns the value the autopilot reports back."""
