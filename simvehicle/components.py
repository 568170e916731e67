"""Other MAVLink components beside the simulated autopilot, and a second route to it.

On a real vehicle the runtime's link carries more than the autopilot (mavlink-router or
PX4's forwarding): a camera, a gimbal, other onboard computers of the same system, a ground
station (system 255), and sometimes two routes that deliver each frame twice. The simulator
can put them there, so tests and users can reproduce a real topology
(``uavnav sim --component camera|gimbal|companion|gcs``, repeatable, and
``--duplicate-route``):

* every component speaks from **its own UDP socket** (a second endpoint, as behind
  mavlink-router) straight to the runtime's port (the API link's remote, 14540 + i), and
  its frames also reach the vehicle as if on the autopilot's own bus (the vehicle answers a
  ground station's commands on the API link, where the runtime sees those answers too);
* its clock is its own (it booted earlier than the autopilot), so a runtime that took the
  vehicle clock from any ``time_boot_ms`` would jump.

What each kind sends (rates in simulated time):

======== ===================== ==================================================================
kind     system / component    traffic
======== ===================== ==================================================================
camera   vehicle / 100         HEARTBEAT (MAV_TYPE_CAMERA) 1 Hz, CAMERA_CAPTURE_STATUS 1 Hz;
                               answers MAV_CMD_REQUEST_MESSAGE(CAMERA_INFORMATION) addressed to
                               it or broadcast, other commands addressed to it UNSUPPORTED
gimbal   vehicle / 154         HEARTBEAT (MAV_TYPE_GIMBAL) 1 Hz, GIMBAL_DEVICE_ATTITUDE_STATUS
                               10 Hz
companion vehicle / 196        HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                               custom_mode 0 — what an obstacle-avoidance computer sends) 1 Hz
                               and its own range source: a forward depth camera as
                               OBSTACLE_DISTANCE (body FRD, 5 deg sectors over +-45 deg, the rest
                               unknown, 8 m) at 10 Hz, cast in the scenario at the true pose
gcs      255 / 190             HEARTBEAT (MAV_TYPE_GCS) 1 Hz; MAV_CMD_REQUEST_MESSAGE
                               (AUTOPILOT_VERSION) to the autopilot every 5 s, as QGroundControl
                               polls (the vehicle's COMMAND_ACK to system 255 reaches the
                               runtime's link too)
======== ===================== ==================================================================

**Duplicating route** (:class:`DuplicateRoute`): every datagram the vehicle's API link sends
is sent to the runtime a second time from another socket, and what the runtime sends to that
socket reaches the vehicle — two routes to one autopilot, every frame twice.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar as lidar_mod
from simvehicle.endpoint import LINK_API, LinkStats, MavlinkCodec, VehicleEndpoint

COMPONENT_KINDS = ("camera", "gimbal", "companion", "gcs")
GCS_SYSTEM_ID = 255
BOOTED_EARLIER_S = 1234.5
"""How much earlier than the autopilot the components' clocks started (s)."""
DEPTH_CAMERA = lidar_mod.LidarConfig(num_beams=72, max_range_m=8.0, min_range_m=0.2)
DEPTH_CAMERA_HALF_FOV_DEG = 45.0


@dataclass(frozen=True)
class ComponentIdentity:
    """Who a simulated component is: its system (None = the vehicle's), component id,
    HEARTBEAT type."""

    system_id: int | None
    component_id: int
    mav_type: int


IDENTITIES = {
    "camera": ComponentIdentity(None, mavlink2.MAV_COMP_ID_CAMERA, mavlink2.MAV_TYPE_CAMERA),
    "gimbal": ComponentIdentity(None, mavlink2.MAV_COMP_ID_GIMBAL, mavlink2.MAV_TYPE_GIMBAL),
    "companion": ComponentIdentity(None, mavlink2.MAV_COMP_ID_OBSTACLE_AVOIDANCE,
                                   mavlink2.MAV_TYPE_ONBOARD_CONTROLLER),
    "gcs": ComponentIdentity(GCS_SYSTEM_ID, mavlink2.MAV_COMP_ID_MISSIONPLANNER,
                             mavlink2.MAV_TYPE_GCS),
}


def check_kinds(kinds: tuple[str, ...]) -> None:
    """ValueError naming an unknown kind or one given twice."""
    for k in kinds:
        if k not in COMPONENT_KINDS:
            raise ValueError(f"unknown component {k!r}; choose from {', '.join(COMPONENT_KINDS)}")
    dup = {k for k in kinds if kinds.count(k) > 1}
    if dup:
        raise ValueError(f"component {sorted(dup)[0]!r} given twice: each kind is one component")


class _Socket(asyncio.DatagramProtocol):
    def __init__(self, on_data: Callable[[bytes, Any], None]) -> None:
        self.on_data = on_data

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data, addr)

    def error_received(self, exc: Exception) -> None:  # nobody listens yet
        pass


class SimComponent:
    """One extra component of ``endpoint``'s vehicle (or the GCS system); see the module
    docstring. ``runtime_addr``: where the runtime listens (the API link's remote)."""

    def __init__(self, kind: str, endpoint: VehicleEndpoint, runtime_addr: tuple[str, int],
                 bind_host: str = "0.0.0.0") -> None:
        check_kinds((kind,))
        self.kind = kind
        self.endpoint = endpoint
        self.runtime_addr = runtime_addr
        self.bind_host = bind_host
        ident = IDENTITIES[kind]
        self.system_id = ident.system_id if ident.system_id is not None else endpoint.system_id
        self.component_id = ident.component_id
        self.mav_type = ident.mav_type
        self.stats = LinkStats()
        self.codec = MavlinkCodec(self.system_id, self.component_id, endpoint.config.signing,
                                  self.stats)
        self.mav = self.codec.mav
        self.sent = 0
        self.commands_answered = 0
        self._transport: Any = None
        self._timer: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._next: dict[str, float] = {}

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Socket(self._on_data), local_addr=(self.bind_host, 0), family=socket.AF_INET)
        self._tick()

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def address(self) -> tuple[str, int] | None:
        return self._transport.get_extra_info("sockname") if self._transport else None

    def describe(self) -> str:
        a = self.address
        return (f"  component {self.kind}: system {self.system_id} component {self.component_id}"
                f" from UDP port {a[1] if a else '?'} to {self.runtime_addr[0]}:"
                f"{self.runtime_addr[1]}")

    # ------------------------------------------------------------------ clock
    def _time_s(self) -> float:
        """This component's own clock (s since it booted)."""
        return self.endpoint.sim_now() + BOOTED_EARLIER_S

    # ------------------------------------------------------------------ sending
    def _send(self, msgs: list[Any], to_vehicle: bool = True) -> None:
        if self._transport is None:
            return
        frames = [self.codec.pack(m) for m in msgs]
        for f in frames:
            self._transport.sendto(f, self.runtime_addr)
            if to_vehicle:
                api = self.endpoint.links.get(LINK_API)
                if api is not None:
                    api.inject(f)
        self.sent += len(frames)

    def _due(self, name: str, period_s: float, now_s: float) -> bool:
        t = self._next.get(name)
        if t is None or now_s >= t:
            self._next[name] = now_s + period_s if t is None or now_s - t > period_s else \
                t + period_s
            return True
        return False

    def _tick(self) -> None:
        assert self._loop is not None
        now = self.endpoint.sim_now()
        out: list[Any] = []
        if self._due("heartbeat", 1.0, now):
            out.append(self.mav.heartbeat_encode(self.mav_type, mavlink2.MAV_AUTOPILOT_INVALID,
                                                 0, 0, mavlink2.MAV_STATE_ACTIVE))
        t_ms = int(self._time_s() * 1000) & 0xFFFFFFFF
        if self.kind == "camera" and self._due("capture", 1.0, now):
            out.append(self.mav.camera_capture_status_encode(t_ms, 0, 0, 0.0, 0, 2.0e4))
        elif self.kind == "gimbal" and self._due("attitude", 0.1, now):
            q = [1.0, 0.0, 0.0, 0.0]
            out.append(self.mav.gimbal_device_attitude_status_encode(
                0, 0, t_ms, 0, q, math.nan, math.nan, math.nan, 0))
        elif self.kind == "companion" and self._due("depth", 0.1, now):
            out.append(self._depth_scan(t_ms))
        elif self.kind == "gcs" and self._due("poll", 5.0, now):
            out.append(self.mav.command_long_encode(
                self.endpoint.system_id, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        if out:
            self._send(out)
        speed = self.endpoint.config.speed_factor
        self._timer = self._loop.call_later(0.05 / speed, self._tick)

    def _depth_scan(self, t_ms: int) -> Any:
        """A forward depth camera's OBSTACLE_DISTANCE at the vehicle's true pose."""
        core: Any = self.endpoint.core
        n, e, _ = core.position
        ranges = lidar_mod.cast(core.scenario.geometry, np.array([[n, e]]),
                                np.array([core.yaw_rad]), DEPTH_CAMERA, None)
        od = lidar_mod.to_obstacle_distance(ranges, DEPTH_CAMERA)
        d = od.distances_cm[0].copy()
        bearing = np.mod(np.arange(d.size) * od.increment_deg + 180.0, 360.0) - 180.0
        d[np.abs(bearing) > DEPTH_CAMERA_HALF_FOV_DEG] = lidar_mod.UINT16_UNKNOWN
        fields = od.message_fields(0)
        fields["distances"] = [int(v) for v in d]
        fields["sensor_type"] = mavlink2.MAV_DISTANCE_SENSOR_INFRARED
        return self.mav.obstacle_distance_encode(time_usec=t_ms * 1000, **fields)

    # ------------------------------------------------------------------ receiving
    def _on_data(self, data: bytes, _addr: Any) -> None:
        for msg in self.codec.parse(data):
            if msg.get_type() == "COMMAND_LONG":
                self._on_command(msg)

    def _on_command(self, msg: Any) -> None:
        if self.kind != "camera" or msg.target_system not in (0, self.system_id):
            return
        to_me = msg.target_component == self.component_id
        if not (to_me or msg.target_component == 0):
            return
        if msg.command == mavlink2.MAV_CMD_REQUEST_MESSAGE and \
                int(msg.param1) == mavlink2.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            info = self.mav.camera_information_encode(
                int(self._time_s() * 1000) & 0xFFFFFFFF, b"uavnav".ljust(32, b"\0"),
                b"sim camera".ljust(32, b"\0"), 1, 4.0, 6.17, 4.55, 4056, 3040, 0, 0, 0, b"")
            result = mavlink2.MAV_RESULT_ACCEPTED
            out = [self._ack(msg, result), info]
        elif to_me:
            out = [self._ack(msg, mavlink2.MAV_RESULT_UNSUPPORTED)]
        else:
            return
        self.commands_answered += 1
        self._send(out, to_vehicle=False)

    def _ack(self, msg: Any, result: int) -> Any:
        return self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent())


class DuplicateRoute:
    """A second route between the vehicle's API link and the runtime: every datagram the
    link sends goes to the runtime once more from this socket; what the runtime sends here
    reaches the vehicle."""

    def __init__(self, endpoint: VehicleEndpoint, runtime_addr: tuple[str, int],
                 bind_host: str = "0.0.0.0") -> None:
        self.endpoint = endpoint
        self.runtime_addr = runtime_addr
        self.bind_host = bind_host
        self._transport: Any = None
        self.copies = 0
        self.to_vehicle = 0

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Socket(self._from_runtime), local_addr=(self.bind_host, 0),
            family=socket.AF_INET)
        self.endpoint.links[LINK_API].add_mirror(self._copy)

    def _copy(self, datagram: bytes) -> None:
        if self._transport is not None:
            self._transport.sendto(datagram, self.runtime_addr)
            self.copies += 1

    def _from_runtime(self, data: bytes, _addr: Any) -> None:
        api = self.endpoint.links.get(LINK_API)
        if api is not None:
            api.inject(data)
            self.to_vehicle += 1

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def describe(self) -> str:
        a = self._transport.get_extra_info("sockname") if self._transport else None
        return (f"  duplicate route: every API datagram again from UDP port "
                f"{a[1] if a else '?'}")
