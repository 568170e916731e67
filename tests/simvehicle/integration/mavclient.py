"""A small single-threaded pymavlink (mavutil) client for the integration tests.

It plays an offboard API client: MAVLink 2, common dialect, ``udpin`` on the port the vehicle
sends to, a 1 Hz GCS heartbeat, and an optional setpoint stream that it keeps sending while
it waits for anything (``pump``), so no second thread touches the connection.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")

import math  # noqa: E402
from collections import Counter, defaultdict  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

# PX4 custom main modes and AUTO sub modes (custom_mode = main << 16 | sub << 24).
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_TAKEOFF = 2
PX4_SUB_LOITER = 3
PX4_SUB_LAND = 6

MASK_BODY_VEL_YAWRATE = 1479  # velocity + yaw rate (MAVSDK set_velocity_body)
MASK_VEL_YAW = 2503  # velocity + yaw angle (MAVSDK set_velocity_ned)

FINAL_RESULTS = {
    mavlink2.MAV_RESULT_ACCEPTED,
    mavlink2.MAV_RESULT_TEMPORARILY_REJECTED,
    mavlink2.MAV_RESULT_DENIED,
    mavlink2.MAV_RESULT_UNSUPPORTED,
    mavlink2.MAV_RESULT_FAILED,
    6,  # MAV_RESULT_CANCELLED (newer than this pymavlink's common dialect)
    mavlink2.MAV_RESULT_COMMAND_LONG_ONLY,
    mavlink2.MAV_RESULT_COMMAND_INT_ONLY,
}


def px4_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class Client:
    """One MAVLink client on ``udpin:0.0.0.0:port``; call :meth:`close` when done."""

    def __init__(self, port: int, *, source_system: int = 255, source_component: int = 190,
                 signing_key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:0.0.0.0:{port}", dialect="common",
            source_system=source_system, source_component=source_component,
        )
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.latest: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        self.by_component: dict[tuple[int, int], Counter[str]] = defaultdict(Counter)
        self.statustexts: list[tuple[int, str]] = []
        self.acks: list[Any] = []
        self.target_system = 0
        self.target_component = 1
        self.setpoint: tuple[int, int, tuple[float, ...]] | None = None
        self.setpoint_period_s = 0.05
        self.setpoints_sent = 0
        self._next_setpoint = 0.0
        self._next_heartbeat = 0.0
        self.on_message: Callable[[Any], None] | None = None

    def close(self) -> None:
        self.conn.close()

    # ------------------------------------------------------------------ receiving
    def pump(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Receive (and keep streaming) for up to ``seconds``; True as soon as ``until()``."""
        end = time.monotonic() + seconds
        while True:
            if until is not None and until():
                return True
            now = time.monotonic()
            if now >= end:
                return until is not None and until()
            self._periodic(now)
            m = self.conn.recv_msg()
            if m is None:
                time.sleep(0.0005)
                continue
            self._record(m)

    def _record(self, m: Any) -> None:
        t = m.get_type()
        if t == "BAD_DATA":
            return
        self.latest[t] = m
        self.counts[t] += 1
        self.by_component[(m.get_srcSystem(), m.get_srcComponent())][t] += 1
        if t == "STATUSTEXT":
            self.statustexts.append((m.severity, m.text))
        elif t == "COMMAND_ACK":
            self.acks.append(m)
        if self.on_message is not None:
            self.on_message(m)

    def _periodic(self, now: float) -> None:
        if self.target_system and now >= self._next_heartbeat:
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._next_heartbeat = now + 1.0
        if self.setpoint is not None and now >= self._next_setpoint:
            frame, mask, v = self.setpoint
            self.mav.set_position_target_local_ned_send(
                0, self.target_system, self.target_component, frame, mask, *v
            )
            self.setpoints_sent += 1
            self._next_setpoint = max(self._next_setpoint + self.setpoint_period_s, now - 0.2)

    def wait(self, msg_type: str, cond: Callable[[Any], bool] | None = None,
             timeout_s: float = 5.0) -> Any:
        """The next ``msg_type`` message (satisfying ``cond``) within ``timeout_s``."""
        found: list[Any] = []
        prev = self.on_message

        def grab(m: Any) -> None:
            if prev is not None:
                prev(m)
            if not found and m.get_type() == msg_type and (cond is None or cond(m)):
                found.append(m)

        self.on_message = grab
        try:
            self.pump(timeout_s, until=lambda: bool(found))
        finally:
            self.on_message = prev
        if not found:
            raise TimeoutError(f"no {msg_type} within {timeout_s} s; got {dict(self.counts)}")
        return found[0]

    def connect(self, timeout_s: float = 10.0) -> Any:
        """Wait for the autopilot heartbeat (component 1), greet it, return the heartbeat."""
        hb = self.wait(
            "HEARTBEAT",
            lambda m: m.get_srcComponent() == 1 and m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID,
            timeout_s,
        )
        self.target_system = hb.get_srcSystem()
        self.target_component = 1
        self.pump(0.05)  # sends our heartbeat so the vehicle latches on to this address
        return hb

    # ------------------------------------------------------------------ commands
    def command(self, command: int, *params: float, timeout_s: float = 3.0,
                confirmation: int = 0) -> Any:
        """Send COMMAND_LONG and return its final COMMAND_ACK, resending like MAVSDK (after
        0.5 s without an answer, confirmation + 1) until ``timeout_s``: UDP may drop a
        datagram, and the vehicle executes a retried command only once."""
        p = list(params) + [0.0] * (7 - len(params))
        deadline = time.monotonic() + timeout_s
        attempt = confirmation
        while True:
            self.mav.command_long_send(self.target_system, self.target_component, command,
                                       attempt, *p)
            left = deadline - time.monotonic()
            try:
                return self.wait(
                    "COMMAND_ACK",
                    lambda m: m.command == command and m.result in FINAL_RESULTS,
                    min(0.5, max(left, 0.01)),
                )
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise
                attempt = min(attempt + 1, 255)

    def set_mode(self, main: int, sub: int = 0, **kw: Any) -> Any:
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE,
                            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, **kw)

    def arm(self, arm: bool = True, **kw: Any) -> Any:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, **kw)

    def takeoff(self, **kw: Any) -> Any:
        nan = math.nan
        return self.command(mavlink2.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan, **kw)

    def land(self, **kw: Any) -> Any:
        nan = math.nan
        return self.command(mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan, **kw)

    def mode(self) -> tuple[int, int]:
        hb = self.latest_from_autopilot("HEARTBEAT")
        return px4_mode(hb.custom_mode) if hb is not None else (0, 0)

    def latest_from_autopilot(self, msg_type: str) -> Any:
        m = self.latest.get(msg_type)
        if m is None or m.get_srcSystem() != self.target_system or m.get_srcComponent() != 1:
            return None
        return m

    def armed(self) -> bool:
        hb = self.latest_from_autopilot("HEARTBEAT")
        return bool(hb and hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    # ------------------------------------------------------------------ setpoints
    def stream_body_velocity(self, forward_m_s: float = 0.0, right_m_s: float = 0.0,
                             down_m_s: float = 0.0, yaw_rate_rad_s: float = 0.0) -> None:
        """Keep sending BODY_NED velocity + yaw-rate setpoints (mask 1479) while pumping."""
        self.setpoint = (
            mavlink2.MAV_FRAME_BODY_NED,
            MASK_BODY_VEL_YAWRATE,
            (0.0, 0.0, 0.0, forward_m_s, right_m_s, down_m_s, 0.0, 0.0, 0.0, 0.0,
             yaw_rate_rad_s),
        )

    def stop_setpoints(self) -> None:
        self.setpoint = None

    # ------------------------------------------------------------------ flights
    def local_position(self, timeout_s: float = 3.0) -> Any:
        """A fresh LOCAL_POSITION_NED from the autopilot."""
        return self.wait("LOCAL_POSITION_NED", self._from_autopilot, timeout_s)

    def attitude(self, timeout_s: float = 3.0) -> Any:
        return self.wait("ATTITUDE", self._from_autopilot, timeout_s)

    def _from_autopilot(self, m: Any) -> bool:
        return m.get_srcSystem() == self.target_system and m.get_srcComponent() == 1

    def wait_mode(self, main: int, sub: int = 0, timeout_s: float = 5.0) -> Any:
        return self.wait(
            "HEARTBEAT",
            lambda m: self._from_autopilot(m) and px4_mode(m.custom_mode) == (main, sub),
            timeout_s,
        )

    def take_off(self, timeout_s: float = 10.0) -> Any:
        """Arm, take off to MIS_TAKEOFF_ALT and wait for Hold in the air."""
        assert self.arm().result == mavlink2.MAV_RESULT_ACCEPTED
        assert self.takeoff().result == mavlink2.MAV_RESULT_ACCEPTED
        self.wait(
            "EXTENDED_SYS_STATE",
            lambda m: self._from_autopilot(m)
            and m.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR,
            timeout_s,
        )
        return self.wait_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER, timeout_s)

    def start_offboard(self, forward_m_s: float = 0.0, yaw_rate_rad_s: float = 0.0) -> Any:
        """Stream body velocity for a moment, then switch to Offboard (asserts ACCEPTED)."""
        self.stream_body_velocity(forward_m_s, yaw_rate_rad_s=yaw_rate_rad_s)
        self.pump(0.3)
        ack = self.set_mode(PX4_MAIN_OFFBOARD)
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED, ack
        return self.wait_mode(PX4_MAIN_OFFBOARD)
