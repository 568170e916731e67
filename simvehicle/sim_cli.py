"""``uavnav sim``: simulated PX4-like vehicles on MAVLink/UDP, or a bridge to another autopilot.

Parses the command line into a frozen :class:`SimSettings`, opens one
:class:`~simvehicle.endpoint.VehicleEndpoint` per instance in one asyncio event loop, prints
one line per state change (instance number and simulated time) to stdout, and exits cleanly
on Ctrl-C / SIGTERM (or after ``--duration`` wall seconds), closing every socket.

``python -m simvehicle.sim_cli --help`` works without the ``uavnav`` console script.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from simvehicle.autopilot.estimate import PRESETS, EstimateErrorConfig
from simvehicle.endpoint import (
    LINK_API,
    LINK_GCS,
    EndpointConfig,
    PortPlan,
    SigningConfig,
    VehicleEndpoint,
    parse_signing_key,
)
from simvehicle.faults import LinkFaults

PX4_SITL_HOME = (47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (latitude deg, longitude deg, altitude m AMSL)."""
SPAWN_SAFE = "safe"
SPAWN_FIRST = "first"
SpawnSpec = str | tuple[float, float, float]


@dataclass(frozen=True)
class SimSettings:
    """Everything ``uavnav sim`` needs, parsed and validated.

    scenario: built-in name, TOML path, ``procedural:SEED`` or
    ``procedural-building:SEED``. instances: vehicles, instance
    ``i`` on PX4 SITL's ports + i with system id ``system_id_base + i`` (PX4 SITL uses
    ``MAV_SYS_ID = instance + 1``). seed: instance ``i`` uses ``seed + i``.
    home: (lat deg, lon deg, alt m AMSL) reported as the global position of the local origin.
    endpoint: ports, speed factor, clock slip, signing and link faults of every instance.
    duration_s: stop after this many wall seconds (None: run until a signal).
    bridge_url: follow another autopilot instead of simulating vehicles (see
    :mod:`simvehicle.bridge`).
    estimate_error: the reported estimate's error (PX4-like by default; see
    :mod:`simvehicle.autopilot.estimate`).
    spawn: where each instance boots: ``"safe"`` (the free point with the most clearance,
    default), ``"first"`` (the scenario's first candidate point, the default before
    ``--spawn`` existed) or (north m, east m, yaw rad) in the room frame; instance ``i``
    uses entry ``i``, the last entry for the instances beyond.
    people_per_400m2: random walkers per 400 m^2 of free floor in every instance's room and
    in the bridge's virtual room (0: the scenario's own; :mod:`simvehicle.world.people`).
    """

    scenario: str = "paper-room"
    instances: int = 1
    seed: int = 0
    lidar_beams: int = 36
    lidar_rays_per_beam: int = 3
    system_id_base: int = 1
    sim_control: bool = False
    home: tuple[float, float, float] = PX4_SITL_HOME
    endpoint: EndpointConfig = field(default_factory=EndpointConfig)
    duration_s: float | None = None
    bridge_url: str | None = None
    bridge_publish_url: str | None = None
    bridge_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bridge_proxy: bool = False
    bridge_relay: bool = True
    estimate_error: EstimateErrorConfig = field(default_factory=EstimateErrorConfig)
    spawn: tuple[SpawnSpec, ...] = (SPAWN_SAFE,)
    # API-link stream rates from the first message on: (message name, Hz; 0 = off)
    stream_rates_hz: tuple[tuple[str, float], ...] = ()
    # other MAVLink components beside each vehicle (simvehicle.components) and a second route
    components: tuple[str, ...] = ()
    duplicate_route: bool = False
    # the live view of instance 0 (simvehicle.view): TCP port (None: off) and bind address
    view_port: int | None = None
    view_host: str = "127.0.0.1"
    people_per_400m2: float = 0.0

    def spawn_of(self, instance: int) -> SpawnSpec:
        return self.spawn[min(instance, len(self.spawn) - 1)]

    def __post_init__(self) -> None:
        if not self.spawn or not all(
                sp in (SPAWN_SAFE, SPAWN_FIRST)
                or (isinstance(sp, tuple) and len(sp) == 3 and all(math.isfinite(v) for v in sp))
                for sp in self.spawn):
            raise ValueError(f"spawn must be 'safe', 'first' or (north, east, yaw), got "
                             f"{self.spawn!r}")
        if not (isinstance(self.instances, int) and 1 <= self.instances <= 64):
            raise ValueError(f"instances must be an int in 1..64, got {self.instances!r}")
        if not (isinstance(self.lidar_beams, int) and self.lidar_beams >= 1):
            raise ValueError(f"lidar beams must be an int >= 1, got {self.lidar_beams!r}")
        if not (isinstance(self.lidar_rays_per_beam, int)
                and 1 <= self.lidar_rays_per_beam <= 64):
            raise ValueError(f"lidar rays per beam must be an int in 1..64, got "
                             f"{self.lidar_rays_per_beam!r}")
        top = self.system_id_base + self.instances - 1
        if not (1 <= self.system_id_base and top <= 254):
            raise ValueError(
                f"system ids {self.system_id_base}..{top} must lie in 1..254: lower "
                "--sysid-base or run fewer instances"
            )
        lat, lon, alt = self.home
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise ValueError(
                f"home {self.home} is not a valid LAT,LON,ALT (lat in [-90, 90] deg, lon in "
                "[-180, 180] deg, alt in m)"
            )
        if self.duration_s is not None and not (self.duration_s > 0):
            raise ValueError(f"duration must be > 0 s, got {self.duration_s!r}")
        if self.bridge_url is not None and self.instances != 1:
            raise ValueError("bridge mode follows one autopilot: use --instances 1 with --bridge")
        from simvehicle.components import check_kinds

        check_kinds(tuple(self.components))
        if self.bridge_url is not None and (self.components or self.duplicate_route):
            raise ValueError("--component and --duplicate-route go with simulated vehicles, "
                             "not with --bridge (the bridge is itself a component of the "
                             "autopilot it follows)")
        self.endpoint.ports.check_instances(self.instances)
        from simvehicle.autopilot.streams import check_rates

        check_rates(dict(self.stream_rates_hz), "--stream-rate")


# --------------------------------------------------------------------------- arguments


def _floats(text: str, count: tuple[int, ...], what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) not in count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what}: expected {text!r} to be {_shape(count)}")
    return values


def _shape(count: tuple[int, ...]) -> str:
    return " or ".join(f"{n} comma-separated numbers" for n in count)


def _home(text: str) -> tuple[float, float, float]:
    lat, lon, alt = _floats(text, (3,), "--home LAT,LON,ALT")
    return (lat, lon, alt)


def _spawn(text: str) -> SpawnSpec:
    if text in (SPAWN_SAFE, SPAWN_FIRST):
        return text
    v = _floats(text, (2, 3), "--spawn N,E[,YAW_DEG] (or safe / first)")
    return (v[0], v[1], math.radians(v[2]) if len(v) == 3 else 0.0)


def _origin(text: str) -> tuple[float, float, float]:
    v = _floats(text, (2, 3), "--bridge-origin N,E[,YAW_DEG]")
    return (v[0], v[1], math.radians(v[2]) if len(v) == 3 else 0.0)


def _finite(text: str, strictly_positive: bool) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and (v > 0 if strictly_positive else v >= 0)):
        bound = "> 0" if strictly_positive else ">= 0"
        raise argparse.ArgumentTypeError(f"expected a number {bound}, got {text!r}")
    return v


def _positive(text: str) -> float:
    return _finite(text, True)


def _non_negative(text: str) -> float:
    return _finite(text, False)


def estimate_error_from_args(args: argparse.Namespace) -> EstimateErrorConfig:
    """The preset of ``--estimate-error`` with ``--estimate-vel-std/-tau`` applied."""
    from dataclasses import replace

    cfg = EstimateErrorConfig.preset(getattr(args, "estimate_error", "px4"))
    std = getattr(args, "estimate_vel_std", None)
    tau = getattr(args, "estimate_vel_tau", None)
    if std is not None:
        cfg = replace(cfg, vel_std_m_s=std)
    if tau is not None:
        cfg = replace(cfg, vel_tau_s=tau)
    return cfg


def _pct(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a percentage, got {text!r}") from None
    if not (0.0 <= v <= 100.0):
        raise argparse.ArgumentTypeError(f"expected a percentage in [0, 100], got {text!r}")
    return v


def _ms(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected milliseconds >= 0, got {text!r}")
    return v / 1000.0


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a UDP port number, got {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a UDP port in 1..65535, got {text!r}")
    return v


def _stream_rate(text: str) -> tuple[str, float]:
    name, sep, hz = text.partition("=")
    try:
        rate = float(hz)
    except ValueError:
        rate = float("nan")
    if not sep or not name or not (math.isfinite(rate) and rate >= 0.0):
        raise argparse.ArgumentTypeError(f"expected NAME=HZ (e.g. ATTITUDE=20, 0 = off), got "
                                         f"{text!r}")
    return name.strip().upper(), rate


def _port_or_zero(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not a TCP port (0-65535; 0 = any free)")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``uavnav sim`` options to ``parser``."""
    p = parser
    p.add_argument("--scenario", default="paper-room", metavar="NAME|FILE",
                   help="built-in room (empty-room, paper-room: the curriculum's rooms; open: "
                        "200 m open space for PX4 client examples), a scenario TOML file, or "
                        "procedural:SEED, procedural-building:SEED (default: paper-room)")
    p.add_argument("--instances", type=int, default=1, metavar="K",
                   help="number of vehicles; instance i uses PX4 SITL's ports + i (default 1)")
    p.add_argument("--speed-factor", type=_positive, default=1.0, metavar="F",
                   help="simulated seconds per wall second (default 1 = real time)")
    p.add_argument("--spawn", type=_spawn, action="append", default=None,
                   metavar="N,E[,YAW_DEG]|safe|first",
                   help="where the vehicle boots, in room metres (yaw in deg, clockwise from "
                        "north); safe (default): the free point with the most clearance; "
                        "first: the scenario's first candidate point. Give it once per "
                        "instance (the last one applies to the rest)")
    p.add_argument("--people", type=_non_negative, default=0.0, metavar="N",
                   help="N walkers per 400 m^2 of free floor walk the room (0.5-1.5 m/s, with "
                        "pauses; seeded by --seed); they show in the range messages only, "
                        "and in bridge mode in the virtual lidar (default 0: the scenario's "
                        "own [[person]] walkers and people = N)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed; instance i uses S + i (default 0)")
    p.add_argument("--lidar-beams", type=int, default=36, metavar="B",
                   help="lidar beams over 360 deg (default 36)")
    p.add_argument("--lidar-rays-per-beam", type=int, default=3, metavar="K",
                   help="rays cast across each beam's sector, the beam reporting the nearest "
                        "(default 3: a ray every 3.3 deg with 36 beams, as a dense 2-D lidar "
                        "binned into OBSTACLE_DISTANCE sectors; 1: one ray per beam)")
    p.add_argument("--signing-key", metavar="HEX",
                   help="MAVLink 2 signing secret (64 hex digits): outgoing frames are "
                        "signed, unsigned or badly signed incoming ones are ignored")
    p.add_argument("--sim-control", action="store_true",
                   help="accept the simulation-control commands (MAV_CMD_USER_1..5, see "
                        "docs/mavlink.md); refused otherwise")
    p.add_argument("--home", type=_home, default=PX4_SITL_HOME, metavar="LAT,LON,ALT",
                   help="global position of the local origin (default: PX4 SITL's "
                        f"{PX4_SITL_HOME[0]},{PX4_SITL_HOME[1]},{PX4_SITL_HOME[2]:g})")
    p.add_argument("--sysid-base", type=int, default=1, metavar="ID",
                   help="system id of instance 0; instance i gets ID + i (default 1, as PX4 "
                        "SITL)")
    p.add_argument("--duration", type=_positive, default=None, metavar="SECONDS",
                   help="exit after this many wall seconds (default: run until Ctrl-C)")
    p.add_argument("--component", action="append", default=None, metavar="KIND",
                   choices=("camera", "gimbal", "companion", "gcs"),
                   help="add a MAVLink component beside each vehicle, speaking to the "
                        "runtime's port from its own socket: camera (component 100), gimbal "
                        "(154), companion (196: an obstacle-avoidance computer with a forward "
                        "depth camera), gcs (system 255); repeatable")
    p.add_argument("--duplicate-route", action="store_true",
                   help="a second route to each vehicle: every API-link datagram reaches the "
                        "runtime twice, from two addresses")
    est = p.add_argument_group(
        "estimate error (what PX4's EKF2 reports differs from the truth; docs/mavlink.md)")
    est.add_argument("--estimate-error", choices=PRESETS, default="px4",
                     help="px4: the velocity error of a PX4 SITL (Gauss-Markov, 0.18 m/s, "
                          "2.5 s), followed by the velocity control as PX4's is; off: the "
                          "telemetry is the true state (default px4)")
    est.add_argument("--estimate-vel-std", type=_non_negative, default=None, metavar="M_S",
                     help="horizontal velocity error std per axis (m/s; default 0.18)")
    est.add_argument("--estimate-vel-tau", type=_positive, default=None, metavar="S",
                     help="its correlation time (s; default 2.5)")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="exit when the process that started this one ends (a simulator started "
                        "by a training or evaluation run does not outlive it)")
    p.add_argument("--stream-rate", type=_stream_rate, action="append", default=None,
                   metavar="NAME=HZ",
                   help="API-link rate of one telemetry stream from the start (Hz of "
                        "simulated time, 0 = off), as SET_MESSAGE_INTERVAL would set it; "
                        "repeat for more streams (default: PX4's onboard rates)")
    p.add_argument("--max-lag", type=_positive, default=0.1, metavar="SECONDS",
                   help="wall seconds the simulation may fall behind before its clock slips "
                        "(runs slower than asked instead of skipping time; default 0.1)")
    p.add_argument("--view", type=_port_or_zero, nargs="?", const=8766, default=None,
                   metavar="PORT",
                   help="serve the live view of instance 0 (true pose, scan, room) over the "
                   "Foxglove WebSocket protocol on this TCP port (default 8766 when given "
                   "without one); docs/recording.md")
    p.add_argument("--view-host", default="127.0.0.1", metavar="ADDR",
                   help="address the live view binds to (default 127.0.0.1)")
    ports = p.add_argument_group("ports (PX4 SITL layout by default)")
    ports.add_argument("--port-api-local", type=_port, default=14580, metavar="PORT",
                       help="local API port of instance 0 (default 14580)")
    ports.add_argument("--port-api-remote", type=_port, default=14540, metavar="PORT",
                       help="API client port of instance 0 (default 14540)")
    ports.add_argument("--port-gcs-local", type=_port, default=18570, metavar="PORT",
                       help="local ground-station port of instance 0 (default 18570)")
    ports.add_argument("--port-gcs-remote", type=_port, default=14550, metavar="PORT",
                       help="ground-station port, same for all instances (default 14550)")
    ports.add_argument("--no-gcs", action="store_true", help="open no ground-station link")
    ports.add_argument("--remote-host", default="127.0.0.1", metavar="HOST",
                       help="where the links send before a peer has spoken (default 127.0.0.1)")
    ports.add_argument("--bind-host", default="0.0.0.0", metavar="HOST",
                       help="address the links bind (default 0.0.0.0, as PX4)")
    ports.add_argument("--follow-peer", action="store_true",
                       help="send to the latest sender instead of latching on to the first "
                            "one (PX4 latches)")
    faults = p.add_argument_group("link fault injection (both directions, every link)")
    faults.add_argument("--fault-loss", type=_pct, default=0.0, metavar="PCT",
                        help="drop this percentage of datagrams")
    faults.add_argument("--fault-delay-ms", type=_ms, default=0.0, metavar="MS",
                        help="delay every datagram (wall milliseconds)")
    faults.add_argument("--fault-jitter-ms", type=_ms, default=0.0, metavar="MS",
                        help="add a uniform random delay up to this (reorders too)")
    faults.add_argument("--fault-dup", type=_pct, default=0.0, metavar="PCT",
                        help="duplicate this percentage of datagrams")
    faults.add_argument("--fault-reorder", type=_pct, default=0.0, metavar="PCT",
                        help="hold back this percentage of datagrams so later ones overtake")
    faults.add_argument("--fault-seed", type=int, default=0, metavar="S",
                        help="seed of the fault draws (default 0)")
    bridge = p.add_argument_group("bridge mode (virtual room around another autopilot)")
    bridge.add_argument("--bridge", metavar="URL",
                        help="follow the autopilot at udpin://HOST:PORT or udpout://HOST:PORT "
                             "and publish the virtual room's range messages instead of "
                             "simulating a vehicle")
    bridge.add_argument("--bridge-publish", metavar="URL",
                        help="where the runtime listens (default udpout://127.0.0.1:"
                             "<--port-api-remote>)")
    bridge.add_argument("--bridge-origin", type=_origin, default=(0.0, 0.0, 0.0),
                        metavar="N,E[,YAW_DEG]",
                        help="room position (m) and heading of the followed autopilot's local "
                             "origin (default 0,0,0)")
    bridge.add_argument("--bridge-proxy", action="store_true",
                        help="forward all traffic between runtime and autopilot (the runtime "
                             "talks only to the bridge)")
    bridge.add_argument("--bridge-no-relay", action="store_true",
                        help="do not pass datagrams the runtime sends to the bridge on to the "
                             "autopilot")


def settings_from_args(args: argparse.Namespace) -> SimSettings:
    """Build validated settings from parsed arguments; raises ValueError with the reason."""
    signing = None
    if args.signing_key:
        signing = SigningConfig(key=parse_signing_key(args.signing_key))
    ports = PortPlan(
        api_local_base=args.port_api_local,
        api_remote_base=args.port_api_remote,
        gcs_local_base=args.port_gcs_local,
        gcs_remote_port=args.port_gcs_remote,
        remote_host=args.remote_host,
        bind_host=args.bind_host,
        gcs_enabled=not args.no_gcs,
        relatch_peer=args.follow_peer,
    )
    link_faults = LinkFaults(
        loss_pct=args.fault_loss,
        delay_s=args.fault_delay_ms,
        jitter_s=args.fault_jitter_ms,
        duplicate_pct=args.fault_dup,
        reorder_pct=args.fault_reorder,
    )
    faults = None if link_faults.is_perfect else link_faults
    endpoint = EndpointConfig(
        ports=ports,
        speed_factor=args.speed_factor,
        max_lag_s=args.max_lag,
        signing=signing,
        faults_in=faults,
        faults_out=faults,
        fault_seed=args.fault_seed,
    )
    return SimSettings(
        scenario=args.scenario,
        instances=args.instances,
        seed=args.seed,
        lidar_beams=args.lidar_beams,
        lidar_rays_per_beam=args.lidar_rays_per_beam,
        system_id_base=args.sysid_base,
        sim_control=args.sim_control,
        home=args.home,
        endpoint=endpoint,
        duration_s=args.duration,
        bridge_url=args.bridge,
        bridge_publish_url=args.bridge_publish,
        bridge_origin=args.bridge_origin,
        bridge_proxy=args.bridge_proxy,
        bridge_relay=not args.bridge_no_relay,
        estimate_error=estimate_error_from_args(args),
        spawn=tuple(args.spawn) if args.spawn else (SPAWN_SAFE,),
        stream_rates_hz=tuple(args.stream_rate or ()),
        components=tuple(args.component or ()),
        duplicate_route=args.duplicate_route,
        view_port=getattr(args, "view", None),
        view_host=getattr(args, "view_host", "127.0.0.1"),
        people_per_400m2=getattr(args, "people", 0.0),
    )


# ------------------------------------------------------------------------------ running


def load_room(name_or_path: str) -> Any:
    """A Scenario from a built-in name, a TOML path, ``procedural:SEED`` or
    ``procedural-building:SEED``."""
    from simvehicle.world import (
        BuildingConfig,
        ProceduralConfig,
        generate_building,
        generate_room,
        load_scenario,
    )

    if name_or_path.startswith("door:"):
        from simvehicle.world.door import door_scenario, parse_door

        return door_scenario(*parse_door(name_or_path))
    if name_or_path.startswith("procedural-building:"):
        text = name_or_path.split(":", 1)[1]
        try:
            seed = int(text)
        except ValueError:
            raise ValueError(
                f"procedural building needs an integer seed, got {name_or_path!r} "
                "(e.g. procedural-building:7)"
            ) from None
        return generate_building(seed, BuildingConfig())
    if name_or_path.startswith("procedural:"):
        text = name_or_path.split(":", 1)[1]
        try:
            seed = int(text)
        except ValueError:
            raise ValueError(
                f"procedural scenario needs an integer seed, got {name_or_path!r} "
                "(e.g. procedural:42)"
            ) from None
        return generate_room(ProceduralConfig(), seed=seed)
    return load_scenario(name_or_path)


def build_core(settings: SimSettings, scenario: Any, instance: int) -> Any:
    """The sans-I/O autopilot of one instance."""
    from simvehicle.autopilot import Autopilot, AutopilotConfig
    from simvehicle.lidar import LidarConfig

    lat, lon, alt = settings.home
    ep = settings.endpoint
    north, east, yaw = spawn_point(scenario, settings.spawn_of(instance))
    config = AutopilotConfig(
        local_origin_ne_m=(north, east) if scenario.local_origin == "spawn" else (0.0, 0.0),
        system_id=settings.system_id_base + instance,
        component_id=1,
        home_lat_deg=lat,
        home_lon_deg=lon,
        home_alt_m=alt,
        sim_control=settings.sim_control,
        lidar=LidarConfig(num_beams=settings.lidar_beams,
                          rays_per_beam=settings.lidar_rays_per_beam),
        links=(LINK_API, LINK_GCS) if ep.ports.gcs_enabled else (LINK_API,),
        # MAVSDK retries after 0.5 wall seconds, i.e. 0.5 F simulated seconds apart.
        command_retry_window_s=max(3.0, 2.0 * ep.speed_factor),
        # mission retries / timeouts as PX4's in wall-clock time (clients' timers are)
        mission_time_scale=max(1.0, ep.speed_factor),
        unix_time_at_boot_s=time.time(),
        estimate_error=settings.estimate_error,
        stream_rates_hz=dict(settings.stream_rates_hz) or None,
        people_per_400m2=settings.people_per_400m2,
    )
    return Autopilot(scenario, config, seed=settings.seed + instance,
                     start_pos_ne_m=(north, east), start_yaw_rad=yaw)


def spawn_point(scenario: Any, spec: SpawnSpec) -> tuple[float, float, float]:
    """(north m, east m, yaw rad) in the room frame of a ``--spawn`` spec."""
    from simvehicle.world import safest_point

    if spec == SPAWN_SAFE:
        return (*safest_point(scenario), 0.0)
    if spec == SPAWN_FIRST:
        n, e = (float(v) for v in scenario.points_ne_m[0])
        return n, e, 0.0
    n, e, yaw = spec
    return float(n), float(e), float(yaw)


EventSink = Callable[[int, float, str], None]


def print_event(instance: int, sim_time_s: float, line: str) -> None:
    """The default state-change log: ``[inst 0 t=12.345s] armed``."""
    print(f"[inst {instance} t={sim_time_s:.3f}s] {line}", flush=True)


def _describe(settings: SimSettings, scenario: Any) -> list[str]:
    ports = settings.endpoint.ports
    lines = [
        f"uavnav sim: scenario {scenario.name}, {settings.instances} vehicle(s), speed x"
        f"{settings.endpoint.speed_factor:g}, seed {settings.seed}"
        + (", signing on" if settings.endpoint.signing else "")
        + (", sim control on" if settings.sim_control else "")
    ]
    for i in range(settings.instances):
        api_l, api_r = ports.api_local(i), ports.api_remote(i)
        n, e, yaw = spawn_point(scenario, settings.spawn_of(i))
        origin = "local origin there" if scenario.local_origin == "spawn" else \
            "local origin at the room corner"
        text = (
            f"  instance {i}: sysid {settings.system_id_base + i}, api {api_l[0]}:{api_l[1]}"
            f" -> {api_r[0]}:{api_r[1]}, spawn N {n:g} E {e:g} yaw {math.degrees(yaw):g} deg"
            f" ({origin})"
        )
        if ports.gcs_enabled:
            g_l, g_r = ports.gcs_local(i), ports.gcs_remote(i)
            text += f", gcs {g_l[0]}:{g_l[1]} -> {g_r[0]}:{g_r[1]}"
        lines.append(text)
    return lines


async def open_vehicles(settings: SimSettings, on_event: EventSink | None = print_event,
                        scenario: Any = None) -> list[VehicleEndpoint]:
    """Build and start every instance; on failure closes what was opened and re-raises."""
    if scenario is None:
        scenario = load_room(settings.scenario)
    endpoints: list[VehicleEndpoint] = []
    try:
        for i in range(settings.instances):
            ep = VehicleEndpoint(
                build_core(settings, scenario, i),
                i,
                settings.endpoint,
                system_id=settings.system_id_base + i,
                on_event=on_event,
            )
            endpoints.append(ep)
            await ep.start()
    except BaseException:
        for ep in endpoints:
            ep.close()
        raise
    return endpoints


async def open_components(settings: SimSettings, endpoints: list[VehicleEndpoint]) -> list[Any]:
    """Start ``settings.components`` and the duplicate route beside every endpoint
    (:mod:`simvehicle.components`); on failure closes what was opened and re-raises."""
    from simvehicle.components import DuplicateRoute, SimComponent

    ports = settings.endpoint.ports
    started: list[Any] = []
    try:
        for ep in endpoints:
            runtime = ports.api_remote(ep.instance)
            extras: list[Any] = [SimComponent(k, ep, runtime, ports.bind_host)
                                 for k in settings.components]
            if settings.duplicate_route:
                extras.append(DuplicateRoute(ep, runtime, ports.bind_host))
            for x in extras:
                await x.start()
                started.append(x)
    except BaseException:
        for x in started:
            x.close()
        raise
    return started


def _install_signal_handlers(loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> list[int]:
    if threading.current_thread() is not threading.main_thread():
        return []
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
        except (NotImplementedError, RuntimeError, ValueError):
            pass
    return installed


async def serve(
    settings: SimSettings,
    stop: asyncio.Event | None = None,
    *,
    on_event: EventSink | None = print_event,
    on_ready: Callable[[list[Any]], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> int:
    """Run until ``stop`` is set, a signal arrives or ``duration_s`` passes; returns 0.

    ``on_ready`` receives the started endpoints (or the bridge, in a one-element list).
    """
    loop = asyncio.get_running_loop()
    stop = stop if stop is not None else asyncio.Event()
    log = log if log is not None else (lambda s: print(s, file=sys.stderr, flush=True))
    scenario = load_room(settings.scenario)
    handlers = _install_signal_handlers(loop, stop)
    runners: list[Any] = []
    extras: list[Any] = []
    try:
        if settings.bridge_url is not None:
            from simvehicle.bridge import Bridge, bridge_config_from_settings

            bridge = Bridge(scenario, bridge_config_from_settings(settings), on_event=on_event)
            await bridge.start()
            runners = [bridge]
            log(bridge.describe())
        else:
            runners = await open_vehicles(settings, on_event, scenario)
            for line in _describe(settings, scenario):
                log(line)
            extras = await open_components(settings, runners)
            for extra in extras:
                log(extra.describe())
            if settings.view_port is not None:
                from simvehicle.view import SimView

                view = SimView(runners[0], settings.view_port, settings.view_host)
                runners[0].on_sent = view.sent
                if on_event is not None:
                    sink = on_event

                    def on_event_viewed(i: int, t: float, line: str) -> None:
                        sink(i, t, line)
                        if i == 0:
                            view.event(t, line)

                    runners[0].on_event = on_event_viewed
                extras.append(view)
                log(f"uavnav sim: live view of instance 0 on {view.url} (Foxglove / "
                    "Lichtblick: open connection, Foxglove WebSocket)")
        if on_ready is not None:
            on_ready(runners)
        if settings.duration_s is not None:
            try:
                await asyncio.wait_for(stop.wait(), timeout=settings.duration_s)
            except TimeoutError:
                pass
        else:
            await stop.wait()
    finally:
        for x in extras:
            x.close()
        for r in runners:
            r.close()
        for sig in handlers:
            loop.remove_signal_handler(sig)
    for i, r in enumerate(runners):
        log(f"uavnav sim: instance {i} stopped: {r.summary()}")
    return 0


def _exit_with_parent(poll_s: float = 0.5) -> None:
    """Exit (status 3, at once) when this process is orphaned: its starter crashed or was
    killed before it could stop it. A thread, so that a busy event loop cannot delay it."""
    import os

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(3)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run(args: argparse.Namespace) -> int:
    """Entry point of the ``uavnav sim`` subcommand; returns the exit status."""
    try:
        settings = settings_from_args(args)
        if getattr(args, "exit_with_parent", False):
            _exit_with_parent()
        return asyncio.run(serve(settings))
    except (ValueError, OSError) as e:
        print(f"uavnav sim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C while shutting down
        return 130


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="uavnav sim",
        description="Simulated PX4-like vehicles on MAVLink/UDP (ports as PX4 SITL).",
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
