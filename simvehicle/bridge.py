"""Bridge mode: a virtual room around another autopilot (e.g. PX4 SITL).

The bridge follows an autopilot's pose (LOCAL_POSITION_NED + ATTITUDE yaw), ray-casts the
virtual room at that pose with :mod:`simvehicle.lidar`, and publishes the room's
OBSTACLE_DISTANCE and DISTANCE_SENSOR messages to the policy runtime's link, so a runtime
can fly PX4 SITL among obstacles that exist only in the simulator. It also reports virtual
collisions (STATUSTEXT severity CRITICAL to the runtime, a counter, a log line).

Identity: the bridge speaks as a component of the followed vehicle, with the followed
system id and component id ``MAV_COMP_ID_OBSTACLE_AVOIDANCE`` (196), and sends a 1 Hz
HEARTBEAT of type ``MAV_TYPE_ONBOARD_CONTROLLER`` / ``MAV_AUTOPILOT_INVALID``: to a runtime
it looks exactly like an obstacle sensor on a companion computer of that vehicle. Its range
messages carry the followed autopilot's clock (``time_boot_ms`` of the last pose).

Frames: the followed autopilot's local origin sits at ``origin_ne_m`` in the room, its
north axis turned by ``origin_yaw_rad`` (clockwise) from the room's north:
``room = origin + R(origin_yaw) @ local``, ``room_yaw = yaw + origin_yaw``.

Links (URLs ``udpin://HOST:PORT`` = bind and answer whoever speaks, ``udpout://HOST:PORT``
= send there from an ephemeral port):

* follow link: where the autopilot's stream arrives (e.g. PX4 SITL's second onboard link,
  ``udpin://0.0.0.0:14030``);
* publish link: where the runtime listens (default ``udpout://127.0.0.1:14540``).

Datagrams the runtime sends to the bridge (a single-peer client such as pymavlink's
``udpin`` answers whoever spoke last) are relayed unchanged to the autopilot (``relay``).
With ``proxy`` the bridge also forwards everything the autopilot sends to the runtime, for
setups where the runtime can only reach the autopilot through the bridge.
"""

from __future__ import annotations

import asyncio
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar as lidar_mod
from simvehicle.endpoint import SigningConfig, UdpLink
from simvehicle.world.people import ScenePeople

MAV_COMP_ID_OBSTACLE_AVOIDANCE = 196

_URL = re.compile(r"^(udpin|udpout):(?://)?(?P<host>[^:/]*):(?P<port>\d+)$")


def parse_udp_url(url: str) -> tuple[str, str, int]:
    """``("in"|"out", host, port)`` from ``udpin://HOST:PORT`` or ``udpout://HOST:PORT``."""
    m = _URL.match(url.strip())
    if not m or not (1 <= int(m.group("port")) <= 65535):
        raise ValueError(
            f"bridge URL {url!r} is not udpin://HOST:PORT or udpout://HOST:PORT "
            "(e.g. udpin://0.0.0.0:14030 to take an autopilot's stream, "
            "udpout://127.0.0.1:14540 to send to a runtime)"
        )
    mode = "in" if url.strip().startswith("udpin") else "out"
    host = m.group("host") or ("0.0.0.0" if mode == "in" else "")
    if not host:
        raise ValueError(f"bridge URL {url!r}: udpout needs a host, e.g. udpout://127.0.0.1:14540")
    return mode, host, int(m.group("port"))


def _link_addrs(url: str) -> tuple[tuple[str, int], tuple[str, int] | None]:
    mode, host, port = parse_udp_url(url)
    if mode == "in":
        return (host, port), None
    return ("0.0.0.0", 0), (host, port)


@dataclass(frozen=True)
class BridgeConfig:
    """Bridge settings. ``system_id=None`` takes the followed autopilot's id once its
    heartbeat arrives (1 before that). ``range_period_s`` is in the followed autopilot's
    time. ``collision_hysteresis_m``: clearance above the vehicle radius needed before a
    collision counts as over. ``signing``: sign the bridge's own messages (relayed and
    forwarded datagrams pass unchanged, signatures included). ``people_per_400m2``: random
    walkers in the virtual room (0: the scenario's own), walking on the followed
    autopilot's clock from its first position on, drawn into the virtual lidar; touching
    one is a virtual collision too."""

    follow_url: str
    publish_url: str = "udpout://127.0.0.1:14540"
    origin_ne_m: tuple[float, float] = (0.0, 0.0)
    origin_yaw_rad: float = 0.0
    lidar: lidar_mod.LidarConfig = field(default_factory=lidar_mod.LidarConfig)
    distance_sensor_orientations: tuple[int, ...] = (0, 2, 4, 6)
    range_period_s: float = 0.1
    system_id: int | None = None
    component_id: int = MAV_COMP_ID_OBSTACLE_AVOIDANCE
    relay: bool = True
    proxy: bool = False
    request_rates_after_s: float = 1.0
    collision_hysteresis_m: float = 0.05
    seed: int = 0
    signing: SigningConfig | None = None
    people_per_400m2: float = 0.0

    def __post_init__(self) -> None:
        parse_udp_url(self.follow_url)
        parse_udp_url(self.publish_url)
        if not (self.range_period_s > 0 and math.isfinite(self.range_period_s)):
            raise ValueError(f"range_period_s must be > 0 s, got {self.range_period_s!r}")
        lidar_mod.distance_sensor_cones(self.lidar.num_beams, self.distance_sensor_orientations)


def bridge_config_from_settings(settings: Any) -> BridgeConfig:
    """BridgeConfig from :class:`simvehicle.sim_cli.SimSettings`."""
    ports = settings.endpoint.ports
    publish = settings.bridge_publish_url or f"udpout://{ports.remote_host}:{ports.api_remote_base}"
    n, e, yaw = settings.bridge_origin
    return BridgeConfig(
        follow_url=settings.bridge_url,
        publish_url=publish,
        origin_ne_m=(n, e),
        origin_yaw_rad=yaw,
        lidar=lidar_mod.LidarConfig(num_beams=settings.lidar_beams,
                                    rays_per_beam=settings.lidar_rays_per_beam),
        relay=settings.bridge_relay,
        proxy=settings.bridge_proxy,
        seed=settings.seed,
        signing=settings.endpoint.signing,
        people_per_400m2=getattr(settings, "people_per_400m2", 0.0),
    )


@dataclass
class BridgeStats:
    poses: int = 0
    range_publications: int = 0
    collisions: int = 0
    person_collisions: int = 0
    relayed_to_autopilot: int = 0
    forwarded_to_runtime: int = 0


class Bridge:
    """Follows one autopilot and publishes a virtual room's range data (see module doc)."""

    def __init__(
        self,
        scenario: Any,
        config: BridgeConfig,
        *,
        on_event: Callable[[int, float, str], None] | None = None,
    ) -> None:
        self.scenario = scenario
        self.config = config
        self.on_event = on_event
        self.stats = BridgeStats()
        self.followed_system_id: int | None = None
        self.pose_room: tuple[float, float, float] | None = None  # n, e, yaw (room frame)
        self.in_collision = False
        self._rng = np.random.default_rng(config.seed)
        self.people: ScenePeople | None = None
        self._people_t_ms: int | None = None
        self._yaw_local = 0.0
        self._time_boot_ms = 0
        self._next_range_ms: float | None = None
        self._rates_requested = False
        self._heartbeat_seen_at: float | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self.follow: UdpLink | None = None
        self.publish: UdpLink | None = None
        c, s = math.cos(config.origin_yaw_rad), math.sin(config.origin_yaw_rad)
        self._rot = np.array([[c, -s], [s, c]])
        self._origin = np.asarray(config.origin_ne_m, dtype=np.float64)

    @property
    def collision_count(self) -> int:
        return self.stats.collisions

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._loop = loop
        cfg = self.config
        sysid = cfg.system_id or 1
        f_local, f_remote = _link_addrs(cfg.follow_url)
        p_local, p_remote = _link_addrs(cfg.publish_url)
        self.follow = UdpLink(
            "follow", f_local, f_remote, system_id=sysid, component_id=cfg.component_id,
            on_messages=self._on_follow_messages,
            on_datagram=self._on_follow_datagram if cfg.proxy else None,
            signing=cfg.signing,
        )
        self.publish = UdpLink(
            "publish", p_local, p_remote, system_id=sysid, component_id=cfg.component_id,
            on_messages=lambda _name, _msgs: None,
            on_datagram=self._on_runtime_datagram if (cfg.relay or cfg.proxy) else None,
            relatch_peer=p_remote is None,
            signing=cfg.signing,
        )
        try:
            await self.follow.open(loop)
            await self.publish.open(loop)
        except BaseException:
            self.close()
            raise
        self._heartbeat()

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for link in (self.follow, self.publish):
            if link is not None:
                link.close()

    def describe(self) -> str:
        c = self.config
        return (
            f"uavnav sim: bridge following {c.follow_url}, publishing {self.scenario.name} "
            f"range data to {c.publish_url} as component {c.component_id}, room origin "
            f"({c.origin_ne_m[0]:g}, {c.origin_ne_m[1]:g}) m, "
            f"{math.degrees(c.origin_yaw_rad):g} deg"
            + (", proxy" if c.proxy else (", relay" if c.relay else ""))
        )

    def summary(self) -> str:
        s = self.stats
        return (
            f"followed system {self.followed_system_id}, poses {s.poses}, range publications "
            f"{s.range_publications}, virtual collisions {s.collisions}, relayed "
            f"{s.relayed_to_autopilot}, forwarded {s.forwarded_to_runtime}"
        )

    # ---------------------------------------------------------------- raw forwarding
    def _on_runtime_datagram(self, _name: str, data: bytes) -> None:
        if self.follow is not None:
            self.follow.send_raw(data)
            self.stats.relayed_to_autopilot += 1

    def _on_follow_datagram(self, _name: str, data: bytes) -> None:
        if self.publish is not None:
            self.publish.send_raw(data)
            self.stats.forwarded_to_runtime += 1

    # ---------------------------------------------------------------- following
    def _on_follow_messages(self, _name: str, msgs: list[Any]) -> None:
        for m in msgs:
            src_sys = m.get_srcSystem()
            mid = m.get_msgId()
            if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                self._on_heartbeat(m, src_sys)
                continue
            if self.followed_system_id is None or src_sys != self.followed_system_id:
                continue
            if mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
                self._yaw_local = float(m.yaw)
            elif mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self._on_position(m)

    def _on_heartbeat(self, m: Any, src_sys: int) -> None:
        if self.followed_system_id is not None:
            return
        if m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or m.get_srcComponent() != 1:
            return
        self.followed_system_id = src_sys
        if self.config.system_id is None:
            for link in (self.follow, self.publish):
                if link is not None:
                    link.codec.mav.srcSystem = src_sys
        assert self._loop is not None
        self._heartbeat_seen_at = self._loop.time()
        self._event(f"bridge: following system {src_sys}")

    def _on_position(self, m: Any) -> None:
        t_ms = int(m.time_boot_ms)
        if t_ms < self._time_boot_ms:  # the autopilot restarted: start over
            self._next_range_ms = None
        self._time_boot_ms = t_ms
        local = np.array([float(m.x), float(m.y)])
        n, e = self._origin + self._rot @ local
        yaw = math.remainder(self._yaw_local + self.config.origin_yaw_rad, 2.0 * math.pi)
        before = self.pose_room
        self.pose_room = (float(n), float(e), yaw)
        self.stats.poses += 1
        self._check_collision(float(n), float(e))
        self._walk_people(t_ms, before, float(n), float(e))
        if self._next_range_ms is None or t_ms >= self._next_range_ms:
            period_ms = self.config.range_period_s * 1000.0
            nxt = (t_ms if self._next_range_ms is None else self._next_range_ms) + period_ms
            # Slots on the autopilot's clock; after a gap, restart from now.
            self._next_range_ms = nxt if nxt > t_ms else t_ms + period_ms
            self._publish_ranges(float(n), float(e), yaw, t_ms)

    def _check_collision(self, n: float, e: float) -> None:
        clearance = float(self.scenario.geometry.clearance(np.array([[n, e]]))[0])
        radius = float(self.scenario.vehicle_radius_m)
        if not self.in_collision and clearance < radius:
            self.in_collision = True
            self.stats.collisions += 1
            text = f"Virtual collision at N {n:.2f} E {e:.2f} m"
            self._send_publish([
                self._mav().statustext_encode(mavlink2.MAV_SEVERITY_CRITICAL, text.encode())
            ])
            self._event(f"bridge: virtual collision {self.stats.collisions} at N {n:.2f} E {e:.2f} m")
        elif self.in_collision and clearance > radius + self.config.collision_hysteresis_m:
            self.in_collision = False
            self._event("bridge: clear of virtual obstacles")

    def _walk_people(self, t_ms: int, before: tuple | None, n: float, e: float) -> None:
        """Walk the virtual room's people on to the autopilot's time; a new contact with
        one is a virtual collision."""
        sc, cfg = self.scenario, self.config
        if not (cfg.people_per_400m2 > 0 or sc.people):
            return
        if self.people is None or self._people_t_ms is None or t_ms < self._people_t_ms:
            self.people = ScenePeople(sc, cfg.people_per_400m2 or sc.people_per_400m2,
                                      cfg.seed + 7817, np.array([n, e]))
            self._people_t_ms = t_ms
            return
        dt = (t_ms - self._people_t_ms) / 1000.0
        if dt <= 0.0:
            return
        self._people_t_ms = t_ms
        people_before = self.people.crowd.pos_ne_m.copy()
        self.people.step(dt)
        start = np.array(before[:2]) if before is not None else np.array([n, e])
        new, by_person = self.people.contact(start, np.array([n, e]), people_before, dt,
                                             float(sc.vehicle_radius_m))
        if new:
            self.stats.collisions += 1
            self.stats.person_collisions += 1
            why = "walker's fault" if by_person else "vehicle's fault"
            text = f"Virtual person hit N {n:.1f} E {e:.1f}: {why}"  # <= 50 characters
            self._send_publish([
                self._mav().statustext_encode(mavlink2.MAV_SEVERITY_CRITICAL, text.encode())
            ])
            self._event(f"bridge: virtual collision {self.stats.collisions}: {text}")

    def _publish_ranges(self, n: float, e: float, yaw: float, t_ms: int) -> None:
        cfg = self.config
        lid = cfg.lidar
        ranges = lidar_mod.cast(
            self.scenario.geometry, np.array([[n, e]]), np.array([yaw]), lid,
            self._rng if lid.is_random else None,
            movers=None if self.people is None else self.people.movers(),
        )
        od = lidar_mod.to_obstacle_distance(ranges, lid)
        ds = lidar_mod.to_distance_sensors(ranges, lid, cfg.distance_sensor_orientations)
        quality = lidar_mod.distance_sensor_signal_quality(
            ranges, lid, cfg.distance_sensor_orientations
        )
        mav = self._mav()
        msgs = [mav.obstacle_distance_encode(time_usec=t_ms * 1000, **od.message_fields(0))]
        fov = math.radians(lidar_mod.DISTANCE_SENSOR_FOV_DEG)
        for k, orient in enumerate(cfg.distance_sensor_orientations):
            msgs.append(mav.distance_sensor_encode(
                time_boot_ms=t_ms,
                min_distance=lid.min_distance_cm,
                max_distance=lid.max_distance_cm,
                current_distance=int(ds[0, k]),
                type=lidar_mod.MAV_DISTANCE_SENSOR_LASER,
                id=k,
                orientation=int(orient),
                covariance=255,
                horizontal_fov=fov,
                vertical_fov=0.0,
                quaternion=[0.0, 0.0, 0.0, 0.0],
                signal_quality=int(quality[0, k]),
            ))
        self._send_publish(msgs)
        self.stats.range_publications += 1

    # ---------------------------------------------------------------- timers & sending
    def _heartbeat(self) -> None:
        assert self._loop is not None
        hb = self._mav().heartbeat_encode(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE,
        )
        self._send_publish([hb])
        if self.follow is not None:
            self.follow.send([hb])
        self._maybe_request_rates()
        self._timer = self._loop.call_later(1.0, self._heartbeat)

    def _maybe_request_rates(self) -> None:
        """Ask for the pose streams once, if none arrived within request_rates_after_s."""
        if (
            self._rates_requested
            or self.followed_system_id is None
            or self.stats.poses > 0
            or self._heartbeat_seen_at is None
            or self._loop is None
            or self._loop.time() - self._heartbeat_seen_at < self.config.request_rates_after_s
            or self.follow is None
        ):
            return
        self._rates_requested = True
        mav = self._mav()
        msgs = []
        for msg_id, rate_hz in (
            (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0),
            (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50.0),
        ):
            msgs.append(mav.command_long_encode(
                self.followed_system_id, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                float(msg_id), 1e6 / rate_hz, 0, 0, 0, 0, 0,
            ))
        self.follow.send(msgs)
        self._event("bridge: no pose stream yet, requested LOCAL_POSITION_NED and ATTITUDE")

    def _mav(self) -> Any:
        assert self.publish is not None
        return self.publish.codec.mav

    def _send_publish(self, msgs: list[Any]) -> None:
        if self.publish is not None:
            self.publish.send(msgs)

    def _event(self, line: str) -> None:
        if self.on_event is not None:
            self.on_event(0, self._time_boot_ms / 1000.0, line)
