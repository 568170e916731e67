"""In-memory client <-> autopilot pair with explicit simulated time.

Messages from the client are packed with the client's MAVLink 2 codec and parsed by a
vehicle-side parser, so the autopilot sees exactly what it would see from the network
(headers, source ids, float32 rounding). Outgoing messages are packed with a vehicle-side
codec and parsed back when ``roundtrip`` is on (the default), which also proves they are
valid frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot import Autopilot

NAN = math.nan
CLIENT_SYSID = 245
CLIENT_COMPID = 190


@dataclass
class Received:
    t_s: float
    link: str
    msg: object


@dataclass
class Pair:
    """An autopilot and a client on link ``link`` (api by default)."""

    ap: Autopilot
    link: str = "api"
    roundtrip: bool = True
    sysid: int = CLIENT_SYSID
    compid: int = CLIENT_COMPID
    received: list[Received] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.client = mavlink2.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._vehicle_rx = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
        self._vehicle_tx = mavlink2.MAVLink(
            None, srcSystem=self.ap.config.system_id, srcComponent=self.ap.config.component_id
        )
        self._client_rx = mavlink2.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.t = 0.0

    # ---------------------------------------------------------------- sending
    def wire(self, msg) -> bytes:
        data = msg.pack(self.client)
        self.client.seq = (self.client.seq + 1) % 256
        return data

    def send(self, msg, t: float | None = None, link: str | None = None) -> None:
        """Pack, parse and hand to the autopilot at time t (default: now)."""
        if t is not None:
            self.advance(t)
        for m in self._vehicle_rx.parse_buffer(self.wire(msg)) or []:
            self.ap.handle(m, self.t, link or self.link)
        self.drain()

    def command(self, command: int, *params: float, confirmation: int = 0,
                target_system: int = 1, target_component: int = 1) -> None:
        p = list(params) + [NAN] * (7 - len(params))
        self.send(self.client.command_long_encode(
            target_system, target_component, command, confirmation, *p))

    def set_mode(self, main: int, sub: int = 0) -> None:
        self.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def velocity_body(self, fwd: float, right: float, down: float, yaw_rate: float,
                      target_system: int = 1) -> None:
        self.send(self.client.set_position_target_local_ned_encode(
            int(self.t * 1000), target_system, 1, mavlink2.MAV_FRAME_BODY_NED, 1479,
            0, 0, 0, fwd, right, down, 0, 0, 0, 0, yaw_rate))

    def setpoint(self, frame: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
                 yaw: float = 0.0, yaw_rate: float = 0.0) -> None:
        self.send(self.client.set_position_target_local_ned_encode(
            int(self.t * 1000), 1, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw, yaw_rate))

    # ---------------------------------------------------------------- time
    def drain(self) -> None:
        for link, m in self.ap.poll(self.t):
            self._deliver(link, m)

    def _deliver(self, link: str | None, m) -> None:
        if self.roundtrip:
            data = m.pack(self._vehicle_tx)
            self._vehicle_tx.seq = (self._vehicle_tx.seq + 1) % 256
            parsed = self._client_rx.parse_buffer(data)
            assert parsed and len(parsed) == 1, f"{m.get_type()} did not round-trip"
            m = parsed[0]
        self.received.append(Received(self.t, link or "*", m))

    def advance(self, t_end: float, every: Callable[[float], None] | None = None,
                period_s: float = 0.05) -> None:
        """Run the autopilot up to t_end, polling at its timers; ``every(t)`` is called
        every ``period_s`` (e.g. to stream setpoints)."""
        next_call = self.t if every is not None else math.inf
        while True:
            t_ap = self.ap.next_timer_s()
            t = min(t_ap, next_call)
            if t > t_end:
                break
            self.t = max(self.t, t)
            if t == next_call:
                next_call += period_s
                every(self.t)
            self.drain()
        self.t = max(self.t, t_end)
        self.drain()

    def stream_body(self, fwd: float, right: float, down: float, yaw_rate: float,
                    until_s: float, rate_hz: float = 20.0) -> None:
        """MAVSDK-like: resend a body velocity setpoint at rate_hz until ``until_s``."""
        self.advance(until_s, lambda _t: self.velocity_body(fwd, right, down, yaw_rate),
                     1.0 / rate_hz)

    # ---------------------------------------------------------------- inspection
    def of_type(self, kind: str, since: float = -1.0, link: str | None = None) -> list:
        return [r.msg for r in self.received
                if r.msg.get_type() == kind and r.t_s >= since
                and (link is None or r.link in (link, "*"))]

    def acks(self, command: int | None = None) -> list:
        return [m for m in self.of_type("COMMAND_ACK")
                if command is None or m.command == command]

    def last_ack(self, command: int):
        acks = self.acks(command)
        assert acks, f"no COMMAND_ACK for command {command}"
        return acks[-1]

    def texts(self) -> list[str]:
        """STATUSTEXTs in order, chunked ones (same non-zero id) joined."""
        out: list[str] = []
        open_chunks: dict[int, int] = {}
        for m in self.of_type("STATUSTEXT"):
            if m.id == 0:
                out.append(m.text)
            elif m.chunk_seq == 0 or m.id not in open_chunks:
                open_chunks[m.id] = len(out)
                out.append(m.text)
            else:
                out[open_chunks[m.id]] += m.text
        return out

    def clear(self) -> None:
        self.received.clear()


def armed_hovering(pair: Pair, alt_param: float | None = None, until: float = 12.0) -> None:
    """Arm, take off (Hold afterwards) and wait until ``until`` s."""
    if alt_param is not None:
        pair.send(pair.client.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", alt_param,
                                               mavlink2.MAV_PARAM_TYPE_REAL32))
    pair.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    pair.command(mavlink2.MAV_CMD_NAV_TAKEOFF)
    pair.advance(until)
