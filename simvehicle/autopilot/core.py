"""The sans-I/O autopilot: decoded MAVLink messages in, messages to send out, explicit time.

No sockets and no clock inside (h11/aioquic style): the transport calls
``handle(msg, now_s, link)`` for every decoded message, ``poll(now_s)`` to collect what is
due, and wakes up again at ``next_timer_s()``. Time is simulated seconds since boot; it
never goes backwards (an earlier ``now_s`` is treated as the latest one seen).

The vehicle's own clock (``time_s``, every time_boot_ms / time_usec it sends) is the
transport's time minus the time spent frozen by sim control (USER_5): while frozen the
vehicle's clock stops, as PX4's does in lockstep with a paused simulator, so no timestamped
telemetry goes out (HEARTBEAT goes on, once a second of transport time) and nothing a
client sees ages. When a lockstep run ends, the vehicle sends one frame of its pose and
range streams stamped with the run's end (:data:`FRAME_STREAMS`), so that a client
waiting for "a scan taken at the end of the step" gets one.

Links are names ("api", "gcs" by default). Replies (acks, parameter values, pings,
timesync, requested messages) go to the link the request came from; STATUSTEXTs and
PARAM_VALUEs of changed parameters go to every link (link None); telemetry streams run per
link at that link's rates (see :mod:`simvehicle.autopilot.streams`).

Messages targeted at another system or component are ignored and counted; so are messages
that carry our own system and component id (an echo). Odd content never raises: bad
setpoints are rejected and counted, unknown commands are answered UNSUPPORTED, unknown
messages are counted and dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.commander import Commander, Sink
from simvehicle.autopilot.commands import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Command,
    Outcome,
    RetryFilter,
    ack_message,
    command_from_message,
)
from simvehicle.autopilot.config import LINK_API, LINK_GCS, AutopilotConfig
from simvehicle.autopilot.estimate import Jitter
from simvehicle.autopilot.flight import Flight
from simvehicle.autopilot.ftp import FtpServer, VirtualFiles
from simvehicle.autopilot.geo import GLOBAL_FRAMES, FlatEarth
from simvehicle.autopilot.mission import MissionProtocol, MissionReply
from simvehicle.autopilot.modes import FlightMode, LandedState, mode_from_set_mode
from simvehicle.autopilot.offboard import decode_setpoint
from simvehicle.autopilot.params import (
    ParamProtocol,
    ParamStore,
    default_specs,
    params_file_text,
)
from simvehicle.autopilot.reports import Reporter
from simvehicle.autopilot.simcontrol import SIM_COMMANDS, handle_sim_command
from simvehicle.autopilot.streams import (
    NORMAL_RATES_HZ,
    ONBOARD_RATES_HZ,
    StreamScheduler,
)
from simvehicle.autopilot.telemetry import EKF_PERIOD_S, Telemetry
from simvehicle.world.scenario import Scenario, load_scenario

FORCE_ARM_MAGIC = 21196
WAKE_TICK_S = 0.01
# sent once at the end of a lockstep run, stamped with its end (see the module doc)
FRAME_STREAMS = ("ODOMETRY", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
                 "DISTANCE_SENSOR", "OBSTACLE_DISTANCE", "LOCAL_POSITION_NED")
FROZEN_HEARTBEAT_PERIOD_S = 1.0
"""Wake-up tick (s): timers are rounded up to it so streams share wake-ups."""
SEV_WARNING = mavlink2.MAV_SEVERITY_WARNING
SEV_CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL


@dataclass
class Counters:
    """Message accounting (signing and malformed-frame counts are the transport's)."""

    messages: int = 0
    foreign_target_ignored: int = 0
    echo_ignored: int = 0
    unhandled: int = 0
    commands: int = 0
    command_retries: int = 0
    commands_unsupported: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    handler_errors: int = 0
    statustexts: int = 0
    by_type: dict = field(default_factory=dict)


_REFUSALS = {
    DENIED: "denied",
    mavlink2.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily rejected",
    FAILED: "failed",
}
"""Results that refuse a command: each comes with a STATUSTEXT (a generic one if the
handler gave no reason)."""


def _command_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return f"{entry.name[8:]} ({command})" if entry is not None else str(command)


# Commands whose target_component may be anything (PX4 evaluate_target_ok).
_ANY_COMPONENT_COMMANDS = frozenset({mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})


class Autopilot:
    """A PX4-like autopilot flying one simulated multicopter (see module doc).

    Boots at time 0 landed and disarmed in Hold, at ``start_pos_ne_m`` (default: the
    scenario's first candidate point) facing ``start_yaw_rad``. ``seed`` fixes every random
    draw (gusts, sensor and lidar noise).
    """

    def __init__(
        self,
        scenario: Scenario | str,
        config: AutopilotConfig = AutopilotConfig(),
        *,
        seed: int = 0,
        start_pos_ne_m: tuple[float, float] | None = None,
        start_yaw_rad: float = 0.0,
    ) -> None:
        if not isinstance(config, AutopilotConfig):
            raise TypeError(f"config must be an AutopilotConfig, got {type(config).__name__}")
        scenario = load_scenario(scenario)
        self.config = config
        # Children 0 and 1 are the physics' and the reports' generators (as before the
        # estimate error existed, so their draws are unchanged); 2 and 3 the estimate's.
        seeds = np.random.SeedSequence(int(seed)).spawn(4)
        self._codec = mavlink2.MAVLink(None, srcSystem=config.system_id,
                                       srcComponent=config.component_id)
        lid = config.lidar
        self.params = ParamStore(default_specs(lid.noise_std_m, lid.dropout_prob))
        for name, value in (config.params or {}).items():
            try:
                self.params.set(name, value)
            except (KeyError, ValueError) as exc:
                raise ValueError(f"AutopilotConfig.params: {exc}") from None
        self._param_protocol = ParamProtocol(self.params, self._codec)
        self._sink = Sink()
        self.commander = Commander(self._sink)
        if start_pos_ne_m is None:
            start_pos_ne_m = tuple(float(v) for v in scenario.points_ne_m[0])
        origin = (float(config.local_origin_ne_m[0]), float(config.local_origin_ne_m[1]))
        self.geo = FlatEarth(config.home_lat_deg, config.home_lon_deg, config.home_alt_m, origin)
        self.flight = Flight(
            scenario, self.params, self.commander, geo=self.geo,
            dynamics=config.dynamics, disturbance=config.disturbance,
            rng=np.random.default_rng(seeds[0]),
            start_ne_m=(float(start_pos_ne_m[0]), float(start_pos_ne_m[1])),
            start_yaw_rad=float(start_yaw_rad),
            estimate=config.estimate_error, estimate_rng=np.random.default_rng(seeds[2]),
            people_per_400m2=config.people_per_400m2, people_seed=int(seed),
        )
        self._telemetry = Telemetry(
            self._codec, system_id=config.system_id, home_lat_deg=config.home_lat_deg,
            home_lon_deg=config.home_lon_deg, home_alt_m=config.home_alt_m,
            unix_time_at_boot_s=config.unix_time_at_boot_s, origin_ne_m=origin,
        )
        self._reporter = Reporter(
            self.flight, self.commander, self.params, self._telemetry, lidar=config.lidar,
            orientations=config.distance_sensor_orientations,
            sensor_noise=config.disturbance.has_sensor_noise,
            rng=np.random.default_rng(seeds[1]),
            jitter=Jitter(config.estimate_error, np.random.default_rng(seeds[3])),
        )
        self._reporter.mission_status = self._mission_status
        self._streams: dict[str, StreamScheduler] = {}
        for link in config.links:
            if link == LINK_GCS:
                rates = dict(NORMAL_RATES_HZ, **dict(config.gcs_stream_rates_hz or {}))
            else:
                rates = dict(ONBOARD_RATES_HZ, **dict(config.stream_rates_hz or {}))
            self._streams[link] = StreamScheduler(rates)
        files = VirtualFiles({"/params.txt": lambda: params_file_text(
            self.params, config.system_id, config.component_id)})
        self._ftp = {link: FtpServer(self._codec, files) for link in config.links}
        self.missions = MissionProtocol(self._codec, config.mission_time_scale)
        self._retry = RetryFilter(config.command_retry_window_s)
        self._dt = 1.0 / config.physics_rate_hz
        self._step_index = 0
        self._now = 0.0  # the vehicle's clock (stops while frozen)
        self._ext = 0.0  # the transport's clock: the latest now_s given
        self._frozen_s = 0.0  # transport time spent frozen: _ext - _now once caught up
        self._frame_due = False  # a lockstep run just ended: send FRAME_STREAMS once
        # lockstep: the vehicle clock runs up to this time (s), then the vehicle freezes
        self._run_until_s: float | None = None
        self._frozen_heartbeat_s = -math.inf  # transport time of the last frozen heartbeat
        self._pending: list[tuple[str | None, Any]] = []
        self._events: list[str] = []
        self._text_last_s: dict[str, float] = {}
        self.goal_ne_m: tuple[float, float] | None = None
        self.counters = Counters()
        self._last_run: tuple[float | None, float] | None = None  # lockstep (step id, end)

    # ================================================================== public API
    def handle(self, msg: Any, now_s: float, link: str = LINK_API) -> None:
        """Take one decoded message from ``link`` (advances the simulation to now_s)."""
        if link not in self._streams:
            raise ValueError(f"unknown link {link!r}; this autopilot serves {self.config.links}")
        self._advance(now_s)
        self.counters.messages += 1
        try:
            self._dispatch(msg, link)
        except (AttributeError, TypeError, ValueError, OverflowError, KeyError, IndexError):
            self.counters.handler_errors += 1
        self._flush_sink()

    def poll(self, now_s: float) -> list[tuple[str | None, Any]]:
        """Advance to ``now_s`` and return the messages due: (link or None = every link, msg)."""
        self._advance(now_s)
        self._mission_reply(self.missions.poll(self._ext))  # a link protocol: transport time
        self._flush_sink()
        out = self._pending
        self._pending = []
        out.extend(self._param_protocol.poll(self._ext))  # link protocols: transport time
        for link, ftp in self._ftp.items():
            out.extend((link, m) for m in ftp.poll(self._ext))
        sample = self._step_index * self._dt
        frame = self._frame_due
        self._frame_due = False
        for link, sched in self._streams.items():
            due = sched.due(self._now)
            if frame:
                due = [n for n in due if n not in FRAME_STREAMS] + [
                    n for n in FRAME_STREAMS if sched.rate_hz(n) > 0.0]
            for name in due:
                for m in self._reporter.stream_messages(name, self._now, sample):
                    out.append((link, m))
        if self.flight.frozen and not frame and \
                self._ext >= self._frozen_heartbeat_s + FROZEN_HEARTBEAT_PERIOD_S - 1e-9:
            self._frozen_heartbeat_s = self._ext
            for link, sched in self._streams.items():
                if sched.rate_hz("HEARTBEAT") > 0.0:
                    out.extend((link, m) for m in
                               self._reporter.stream_messages("HEARTBEAT", self._now, sample))
        return out

    def next_timer_s(self) -> float:
        """Transport time at which poll() next has something to do."""
        if self._pending or self._sink.texts or self._sink.events or self._frame_due:
            return self._ext
        mission_s = min(self.missions.next_timer_s(),  # transport time (link protocols)
                        self._param_protocol.next_timer_s(),
                        *(ftp.next_timer_s() for ftp in self._ftp.values()))
        if self.flight.frozen:  # the vehicle's clock stands still: heartbeat, missions
            return max(min(self._frozen_heartbeat_s + FROZEN_HEARTBEAT_PERIOD_S, mission_s),
                       self._ext)
        t = min(s.next_due_s() for s in self._streams.values())
        if not self.flight.idle:
            t = min(t, (self._step_index + 1) * self._dt)
        tick = min(WAKE_TICK_S, *(s.min_interval_s() for s in self._streams.values()))
        if math.isfinite(t) and tick > 0.0:
            t = math.ceil(t / tick - 1e-7) * tick  # share wake-ups (see streams doc)
        end = self._run_until_s
        if end is not None:
            t = min(t, end)
        return max(min(t + self._frozen_s, mission_s), self._ext)

    def events(self) -> list[str]:
        """State-change log lines since the last call (armed, mode, takeoff, landed, crash,
        failsafe, placement)."""
        self._flush_sink()
        out, self._events = self._events, []
        return out

    # read-only state for logs and tests
    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def mode(self) -> FlightMode:
        return self.commander.mode

    @property
    def landed_state(self) -> LandedState:
        return self.commander.landed_state(self.flight.descending)

    @property
    def in_air(self) -> bool:
        return not self.commander.landed

    @property
    def failsafe(self) -> bool:
        return self.commander.failsafe is not None

    @property
    def crash_count(self) -> int:
        return self.commander.crash_count

    @property
    def time_s(self) -> float:
        """The vehicle's clock (s since boot): the transport's minus the time frozen."""
        return self._now

    @property
    def frozen_s(self) -> float:
        """Transport seconds spent frozen so far (the vehicle's clock stood still)."""
        return self._frozen_s

    @property
    def time_boot_ms(self) -> int:
        return int(self._now * 1000.0 + 1e-6)

    @property
    def position(self) -> tuple[float, float, float]:
        """True NED position (m) at the last simulation step."""
        return self.flight.pos

    @property
    def velocity(self) -> tuple[float, float, float]:
        return self.flight.vel

    @property
    def yaw_rad(self) -> float:
        return self.flight.yaw

    @property
    def scenario(self) -> Scenario:
        return self.flight.scenario

    @property
    def frozen(self) -> bool:
        return self.flight.frozen

    @frozen.setter
    def frozen(self, value: bool) -> None:
        if value and not self.flight.frozen:
            self._frozen_heartbeat_s = self._ext  # a heartbeat a second from now
        self.flight.frozen = bool(value)
        self._run_until_s = None

    def run_for(self, duration_s: float, now_s: float, step_id: float | None = None) -> float:
        """Resume for ``duration_s`` simulated seconds from ``now_s``, then freeze again by
        itself (lockstep); returns the simulated time at which it freezes. A ``step_id``
        equal to the last run's is a resend of that step: nothing runs, its end is returned."""
        last = self._last_run
        if step_id is not None and last is not None and last[0] == step_id:
            return last[1]
        self.flight.frozen = False
        # on the estimator's output grid, so that the end frame's stamps are the end
        end = round((float(now_s) + float(duration_s)) / EKF_PERIOD_S) * EKF_PERIOD_S
        self._run_until_s = end
        self._last_run = (step_id, end) if step_id is not None else None
        return end

    def stream_rate_hz(self, name: str, link: str = LINK_API) -> float:
        return self._streams[link].rate_hz(name)

    # ================================================================== time
    def _advance(self, now_s: float) -> None:
        ext = float(now_s)
        if not math.isfinite(ext):
            raise ValueError(f"now_s must be a finite number of simulated seconds, got {now_s!r}")
        if ext <= self._ext:
            return
        self._ext = ext
        if self.flight.frozen:  # the vehicle's clock stands still
            self._frozen_s = ext - self._now
            return
        now = ext - self._frozen_s
        end = self._run_until_s
        run_ends = end is not None and now >= end - 1e-9
        if run_ends:
            now = max(end, self._now)
        if now <= self._now:
            return
        target = int(math.floor(now / self._dt + 1e-9))
        if self.flight.idle and not self.flight.frozen:
            # Nothing moves on the floor while disarmed: jump (timers only run armed).
            if target > self._step_index:
                self.flight.battery_frac = 1.0
                self._step_index = target
        while self._step_index < target:
            self._step_index += 1
            self.flight.step(self._step_index * self._dt, self._dt)
            if self.flight.idle:
                self._step_index = max(self._step_index, target)
        self._now = now
        if run_ends:  # the lockstep run is over: freeze here, send one frame
            self.flight.frozen, self._run_until_s = True, None
            self.commander.epoch += 1  # a state change: the next identical run is a new command
            self._frozen_s = ext - now
            self._frame_due = True
            self._frozen_heartbeat_s = ext

    # ================================================================== dispatch
    def _dispatch(self, msg: Any, link: str) -> None:
        kind = msg.get_type()
        by = self.counters.by_type
        by[kind] = by.get(kind, 0) + 1
        cfg = self.config
        if msg.get_srcSystem() == cfg.system_id and msg.get_srcComponent() == cfg.component_id:
            self.counters.echo_ignored += 1
            return
        if not self._for_us(msg):
            self.counters.foreign_target_ignored += 1
            return
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.counters.unhandled += 1
            return
        handler(self, msg, link)

    def _for_us(self, msg: Any) -> bool:
        cfg = self.config
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, cfg.system_id):
            return False
        tc = getattr(msg, "target_component", None)
        if tc is None or tc in (0, cfg.component_id):
            return True
        if tc == mavlink2.MAV_COMP_ID_MISSIONPLANNER and msg.get_type().startswith("MISSION_"):
            return True  # PX4's CHECK_SYSID_COMPID_MISSION
        return msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and \
            int(msg.command) in _ANY_COMPONENT_COMMANDS

    def _reply(self, link: str, msg: Any) -> None:
        self._pending.append((link, msg))

    def _text(self, severity: int, text: str, *, rate_limit_s: float = 0.0) -> None:
        if rate_limit_s > 0.0:
            last = self._text_last_s.get(text)
            if last is not None and self._ext - last < rate_limit_s:
                return
            if len(self._text_last_s) > 256:  # texts with values in them: keep it bounded
                self._text_last_s.clear()
            self._text_last_s[text] = self._ext
        self._sink.text(severity, text)

    def _flush_sink(self) -> None:
        sink = self._sink
        if sink.texts:
            for severity, text in sink.texts:
                self.counters.statustexts += 1
                for m in self._telemetry.statustexts(severity, text):
                    self._pending.append((None, m))
            sink.texts.clear()
        if sink.events:
            self._events.extend(sink.events)
            sink.events.clear()
        flight = self.flight
        flight.collect_mission_events()  # changes made by the protocol (upload, set current)
        for kind, seq in flight.mission_events:
            if kind == "reached":
                self._pending.append((None, self._codec.mission_item_reached_encode(seq)))
            elif kind == "current":
                self._pending.append((None, self._telemetry.mission_current_of(
                    self._mission_status())))
        flight.mission_events.clear()

    # ------------------------------------------------------------------ messages
    def _on_heartbeat(self, msg: Any, link: str) -> None:
        pass  # clients' heartbeats: no data-link-loss failsafe (NAV_DLL_ACT 0)

    def _on_command(self, msg: Any, link: str) -> None:
        self._run_command(command_from_message(msg, link))

    def _on_set_mode(self, msg: Any, link: str) -> None:
        custom = int(msg.custom_mode)
        nan = math.nan
        params = (float(msg.base_mode), float((custom >> 16) & 0xFF),
                  float((custom >> 24) & 0xFF), nan, nan, nan, nan)
        src = (link, int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        self._run_command(Command(mavlink2.MAV_CMD_DO_SET_MODE, params, 0, False, 0, src))

    def _run_command(self, cmd: Command) -> None:
        self.counters.commands += 1
        epoch = self.commander.epoch
        cached = self._retry.lookup(cmd, self._ext, epoch)
        if cached is not None:
            self.counters.command_retries += 1
            self._reply(cmd.source[0], ack_message(self._codec, cmd, cached))
            return
        texts_before = self.counters.statustexts + len(self._sink.texts)
        try:
            outcome = self._execute(cmd)
        except (ArithmeticError, TypeError, ValueError, KeyError, IndexError):
            # Never leave a command unanswered: an internal problem is a FAILED ack.
            self.counters.handler_errors += 1
            outcome = Outcome(FAILED)
        if outcome.result in _REFUSALS and \
                self.counters.statustexts + len(self._sink.texts) == texts_before:
            self._text(SEV_WARNING, f"Command {_command_name(cmd.command)} "
                       f"{_REFUSALS[outcome.result]}", rate_limit_s=1.0)
        if outcome.result == UNSUPPORTED:
            self.counters.commands_unsupported += 1
        self._flush_sink()  # STATUSTEXTs explaining the result go out before the ack
        self._retry.remember(cmd, self._ext, self.commander.epoch, outcome)
        for m in outcome.replies:
            self._reply(cmd.source[0], m)
        self._reply(cmd.source[0], ack_message(self._codec, cmd, outcome))

    def _on_setpoint(self, msg: Any, link: str) -> None:
        decoded = decode_setpoint(msg, self.flight.yaw, self._now)
        if isinstance(decoded, str):
            self.counters.setpoints_rejected += 1
            self._text(SEV_CRITICAL, decoded, rate_limit_s=1.0)
            return
        if self.geo.origin_ne_m != (0.0, 0.0):  # reported local frame -> room frame
            n, e, d = decoded.pos_ned_m
            decoded = replace(decoded, pos_ned_m=(*self.geo.local_to_room(n, e), d))
        self.counters.setpoints_accepted += 1
        self.flight.accept_setpoint(decoded, self._now)

    def _on_setpoint_global(self, msg: Any, link: str) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: the position converted to local NED with the
        sim's origin, then handled as a LOCAL_NED setpoint (same mask rules)."""
        frame = int(msg.coordinate_frame)
        if frame not in GLOBAL_FRAMES:
            self.counters.setpoints_rejected += 1
            self._text(SEV_CRITICAL, f"SET_POSITION_TARGET_GLOBAL_INT coordinate frame {frame} "
                       "unsupported", rate_limit_s=1.0)
            return
        mask = int(msg.type_mask)
        n, e = self.geo.to_room_ne(int(msg.lat_int) * 1e-7, int(msg.lon_int) * 1e-7)
        alt = float(msg.alt)
        d = self.geo.down_of(alt, frame, self.flight.home_ned[2]) if math.isfinite(alt) else alt
        local = SimpleNamespace(
            type_mask=mask, coordinate_frame=mavlink2.MAV_FRAME_LOCAL_NED, x=n, y=e, z=d,
            vx=msg.vx, vy=msg.vy, vz=msg.vz, yaw=msg.yaw, yaw_rate=msg.yaw_rate)
        decoded = decode_setpoint(local, self.flight.yaw, self._now)
        if isinstance(decoded, str):
            self.counters.setpoints_rejected += 1
            self._text(SEV_CRITICAL, decoded.replace("SET_POSITION_TARGET_LOCAL_NED",
                                                     "SET_POSITION_TARGET_GLOBAL_INT"),
                       rate_limit_s=1.0)
            return
        self.counters.setpoints_accepted += 1
        self.flight.accept_setpoint(decoded, self._now)

    def _on_param_request_list(self, msg: Any, link: str) -> None:
        self._param_reply(self._param_protocol.request_list(link, self._ext), link)

    def _on_param_request_read(self, msg: Any, link: str) -> None:
        self._param_reply(self._param_protocol.request_read(msg), link)

    def _on_param_set(self, msg: Any, link: str) -> None:
        self._param_reply(self._param_protocol.set(msg, link), link)

    def _on_ftp(self, msg: Any, link: str) -> None:
        for m in self._ftp[link].handle(msg, self._ext):
            self._reply(link, m)

    def _param_reply(self, reply, link: str) -> None:
        if reply.problem:
            self._text(SEV_WARNING, reply.problem, rate_limit_s=1.0)
            self._flush_sink()
        for m in reply.to_sender:
            self._reply(link, m)
        for m in reply.to_all:
            self._pending.append((None, m))
        if reply.changed:
            self.flight.invalidate_params()
            self._sink.event(f"param {reply.changed} = {self.params.get(reply.changed):g}")

    def _on_ping(self, msg: Any, link: str) -> None:
        if int(msg.target_system) == 0 and int(msg.target_component) == 0:
            self._reply(link, self._codec.ping_encode(
                int(msg.time_usec), int(msg.seq), int(msg.get_srcSystem()),
                int(msg.get_srcComponent())))

    def _on_timesync(self, msg: Any, link: str) -> None:
        if int(msg.tc1) == 0:  # a request: answer with our clock, echo theirs
            self._reply(link, self._telemetry.timesync_reply(self._now, int(msg.ts1)))

    def _on_mission(self, msg: Any, link: str) -> None:
        self._mission_reply(self.missions.handle(msg, self._ext, link,
                                                 self.flight.mission.current))

    def _mission_reply(self, reply: MissionReply) -> None:
        for severity, text in reply.texts:
            self._text(severity, text)
        self._flush_sink()
        for link, m in reply.to_link:
            self._reply(link, m)
        runner = self.flight.mission
        if reply.stored is not None:
            runner.load(reply.stored, reply.current)
            self._sink.event(f"mission stored: {len(reply.stored)} items")
            self.commander.epoch += 1
        if reply.set_current is not None:
            runner.set_current(reply.set_current)
            self.commander.epoch += 1
        self._flush_sink()

    def _mission_status(self) -> tuple[int, int, int]:
        """MISSION_CURRENT's (seq, total, mission_state), as PX4's mission manager."""
        runner = self.flight.mission
        if not runner.valid:
            return 0, 0, mavlink2.MISSION_STATE_NO_MISSION
        if runner.finished:
            state = mavlink2.MISSION_STATE_COMPLETE
        elif not runner.started:
            state = mavlink2.MISSION_STATE_NOT_STARTED
        elif self.commander.mode is FlightMode.AUTO_MISSION:
            state = mavlink2.MISSION_STATE_ACTIVE
        else:
            state = mavlink2.MISSION_STATE_PAUSED
        return runner.current, len(runner.items), state

    # ================================================================== commands
    def _execute(self, cmd: Command) -> Outcome:
        c = cmd.command
        now = self._now
        com = self.commander
        if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(cmd)
        if c == mavlink2.MAV_CMD_DO_SET_MODE:
            mode, label = mode_from_set_mode(cmd.p_int(1), cmd.p_int(2), cmd.p_int(3))
            if mode is None:
                what = label or f"base mode {cmd.p_int(1)}"
                self._text(SEV_CRITICAL, f"Switching to {what} is not supported by the simulator")
                return Outcome(UNSUPPORTED)
            if mode is FlightMode.AUTO_MISSION and com.armed and not self.flight.mission.valid:
                com._reject_text(now, "Switching to Mission is currently not available")
                self._text(SEV_CRITICAL, "Mission: no valid mission")
                return Outcome(mavlink2.MAV_RESULT_TEMPORARILY_REJECTED)
            return Outcome(com.set_mode(mode, now, self.flight.offboard_fresh(now)))
        if c == mavlink2.MAV_CMD_DO_REPOSITION:
            return self._reposition(cmd)
        if c == mavlink2.MAV_CMD_DO_SET_MISSION_CURRENT:
            reply = MissionReply()
            ok = self.missions.set_current(cmd.p_int(1, -1), reply)
            self._mission_reply(reply)
            return Outcome(ACCEPTED if ok else DENIED)
        if c == mavlink2.MAV_CMD_MISSION_START:
            if not self.flight.mission.valid:
                self._text(SEV_CRITICAL, "Mission: no valid mission")
                return Outcome(DENIED)
            first = cmd.p(1)
            if math.isfinite(first) and first >= 0:
                reply = MissionReply()
                if not self.missions.set_current(int(first), reply):
                    self._mission_reply(reply)
                    return Outcome(DENIED)
                self._mission_reply(reply)
            return Outcome(com.set_mode(FlightMode.AUTO_MISSION, now, False))
        if c == mavlink2.MAV_CMD_NAV_TAKEOFF:
            amsl = cmd.p(7)
            if math.isfinite(amsl):  # PX4 takes param7 as AMSL altitude; NaN: MIS_TAKEOFF_ALT
                above_home = amsl - self.config.home_alt_m
                limit = self.params.spec("MIS_TAKEOFF_ALT").maximum
                if 0.0 < above_home <= limit:
                    self.flight.takeoff_alt_override_m = above_home
                else:
                    self._text(SEV_WARNING, f"Takeoff altitude {amsl:g} m AMSL is not 0..{limit:g} "
                               "m above home: using MIS_TAKEOFF_ALT")
            return Outcome(com.set_mode(FlightMode.AUTO_TAKEOFF, now, False))
        if c == mavlink2.MAV_CMD_NAV_LAND:
            result = com.set_mode(FlightMode.AUTO_LAND, now, False)
            if result == ACCEPTED:
                self._text(mavlink2.MAV_SEVERITY_INFO, "Landing at current position")
            return Outcome(result)
        if c == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = com.set_mode(FlightMode.AUTO_RTL, now, False)
            if result == ACCEPTED:
                self._text(mavlink2.MAV_SEVERITY_INFO, "Returning to launch")
            return Outcome(result)
        if c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = self._streams[cmd.source[0]].set_interval_us(cmd.p_int(1), cmd.p(2), now)
            if not ok:
                self._text(SEV_WARNING, f"SET_MESSAGE_INTERVAL: message {cmd.p_int(1)} cannot "
                           "be streamed at that interval", rate_limit_s=1.0)
            return Outcome(ACCEPTED if ok else FAILED)
        if c == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = cmd.p_int(1, -1)
            if not 0 <= msg_id <= 0xFFFF:
                self._text(SEV_WARNING, f"GET_MESSAGE_INTERVAL: no message id {cmd.p(1):g}",
                           rate_limit_s=1.0)
                return Outcome(DENIED)
            interval = self._streams[cmd.source[0]].interval_us(msg_id)
            reply = self._codec.message_interval_encode(msg_id, 0 if interval is None else interval)
            return Outcome(ACCEPTED, replies=(reply,))
        if c == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            msgs = self._reporter.requested(cmd.p_int(1), now, self._step_index * self._dt)
            if msgs is None:
                self._text(SEV_WARNING, f"REQUEST_MESSAGE: message {cmd.p_int(1)} is not "
                           "available", rate_limit_s=1.0)
                return Outcome(DENIED)
            return Outcome(ACCEPTED, replies=tuple(msgs))
        if c == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return Outcome(ACCEPTED, replies=(self._telemetry.autopilot_version(),))
        if c == mavlink2.MAV_CMD_GET_HOME_POSITION:
            view = self._reporter.view(now, self._step_index * self._dt)
            return Outcome(ACCEPTED, replies=(self._telemetry.home_position(view),))
        if c in SIM_COMMANDS:
            return handle_sim_command(cmd, self, self.config.sim_control, now)
        return Outcome(UNSUPPORTED)

    def _reposition(self, cmd: Command) -> Outcome:
        """MAV_CMD_DO_REPOSITION (PX4 Commander::handle_command switches to Hold when
        param2 bit 0 is set; the navigator flies there): param1 ground speed m/s (<= 0:
        MPC_XY_CRUISE), param4 yaw deg (NaN: face the target), param5/6 latitude /
        longitude deg (NaN: stay), param7 altitude (AMSL; COMMAND_INT's frame may make it
        relative to home; NaN: keep)."""
        frame = cmd.frame if cmd.is_int else mavlink2.MAV_FRAME_GLOBAL
        if frame not in GLOBAL_FRAMES:
            self._text(SEV_CRITICAL, f"Reposition command rejected: frame {frame} unsupported")
            return Outcome(UNSUPPORTED)
        n, e, d = self.flight.pos
        lat, lon, alt = cmd.p(5), cmd.p(6), cmd.p(7)
        if math.isfinite(lat) and math.isfinite(lon):
            n, e = self.geo.to_room_ne(lat, lon)
        if math.isfinite(alt):
            d = self.geo.down_of(alt, frame, self.flight.home_ned[2])
        problem = self.flight.check_point(n, e)
        if problem or d > 0.0:
            self._text(SEV_CRITICAL, "Reposition command rejected: "
                       + (problem or f"altitude {-d:.1f} m is below the floor"))
            return Outcome(DENIED)
        com = self.commander
        flags = cmd.p_int(2)
        if flags & mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            result = com.set_mode(FlightMode.AUTO_LOITER, self._now, False)
            if result != ACCEPTED:
                self._text(SEV_CRITICAL, "Reposition command rejected")
                return Outcome(result)
        speed = cmd.p(1)
        yaw = cmd.p(4)
        self.flight.reposition((n, e, d), math.radians(yaw) if math.isfinite(yaw) else None,
                               speed if math.isfinite(speed) and speed > 0.0 else None)
        com.epoch += 1
        return Outcome(ACCEPTED)

    def _arm_disarm(self, cmd: Command) -> Outcome:
        p1 = cmd.p(1)
        # lroundf as PX4: halves round away from zero (0.5 arms).
        action = int(math.copysign(math.floor(abs(p1) + 0.5), p1)) if math.isfinite(p1) else -1
        if action not in (0, 1):
            self._text(SEV_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")
            return Outcome(UNSUPPORTED)
        forced = cmd.p_int(2) == FORCE_ARM_MAGIC
        com = self.commander
        now = self._now
        if action == 1:
            was_armed = com.armed
            result = com.arm(now, forced, self.flight.prearm_failures(now), "external command")
            if result == ACCEPTED and not was_armed:
                self.flight.set_home(now)  # PX4 sets home when arming
            return Outcome(result)
        return Outcome(com.disarm(now, forced, "external command"))

    # ================================================================== sim control hooks
    def place(self, north_m: float, east_m: float, yaw_rad: float | None, hovering: bool,
              altitude_m: float | None, now_s: float) -> str:
        problem = self.flight.place(north_m, east_m, yaw_rad, hovering, altitude_m, self._now)
        self._reporter.invalidate()
        self._last_run = None  # a new episode: lockstep step numbers start afresh
        return problem

    def set_scenario(self, scenario: Scenario, now_s: float) -> None:
        self.flight.set_scenario(scenario)
        self._reporter.invalidate()
        self._sink.event(f"scenario {scenario.name}")

    def reset_crash_count(self) -> None:
        self.commander.crash_count = 0

    def sim_text(self, text: str) -> None:
        self._text(SEV_WARNING, text)

    def report_messages(self, now_s: float) -> list:
        t = self._telemetry
        goal = self.goal_ne_m or (math.nan, math.nan)
        return [
            t.named_value_int(self._now, "crash_cnt", self.crash_count),
            t.named_value_float(self._now, "goal_n", goal[0]),
            t.named_value_float(self._now, "goal_e", goal[1]),
        ]


_HANDLERS = {
    "HEARTBEAT": Autopilot._on_heartbeat,
    "COMMAND_LONG": Autopilot._on_command,
    "COMMAND_INT": Autopilot._on_command,
    "SET_MODE": Autopilot._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_setpoint,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_SET": Autopilot._on_param_set,
    "FILE_TRANSFER_PROTOCOL": Autopilot._on_ftp,
    "PING": Autopilot._on_ping,
    "TIMESYNC": Autopilot._on_timesync,
    "SET_POSITION_TARGET_GLOBAL_INT": Autopilot._on_setpoint_global,
    **{kind: Autopilot._on_mission for kind in (
        "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT")},
}

__all__ = ["LINK_API", "LINK_GCS", "Autopilot", "AutopilotConfig", "Counters"]
