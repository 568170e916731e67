"""``uavnav/IndoorNavMavlink-v0``: the navigation task flown in the loop, over MAVLink/UDP.

Same observation and action spaces, episode rules and rewards as ``uavnav/IndoorNav-v0``,
but every step goes through the runtime's own pipeline against a simulated vehicle
(``uavnav sim --sim-control``), exactly as a flight would:

* the link (``autonomy.link``) streams the action's body-frame setpoint (forward m/s, yaw
  rate rad/s, positive = clockwise seen from above) in OFFBOARD at ``setpoint_rate_hz``
  wall Hz from its own task;
* one step lasts one decision period on the VEHICLE clock: it waits for telemetry until
  ``time_boot_ms`` passes the step's deadline (deadlines advance by the period, as in
  ``autonomy.runtime``; a step that starts after its deadline re-synchronises and counts
  as ``late``); it never sleeps on wall time;
* every received LOCAL_POSITION_NED / ATTITUDE goes to ``autonomy.estimator``, the newest
  OBSTACLE_DISTANCE is kept, and the observation is ``autonomy.observation.build_observation``
  of the estimate (local NED [north, east] m, yaw rad) and that scan;
* reward terms come from ``training.rewards`` with the estimate's distance and heading;
  the goal counts within the goal radius of the estimate, a collision is the simulator's
  crash (STATUSTEXT "Crash: ...", confirmed by the crash counter of sim control USER_3),
  a vehicle that disarms without a crash ends the episode as ``lost``; the step limit
  truncates.

Episodes are reset with sim control: USER_2 puts the vehicle hovering (armed) at a start
candidate point of the room with a yaw drawn uniformly in [-pi, pi) and marks the goal
(another candidate point), USER_4 clears the crash counter, DO_SET_MODE selects OFFBOARD,
then the estimator is reset and the reset waits for a healthy estimate and a fresh scan.
All randomness comes from ``self.np_random``. The simulator runs on at its speed factor
while the agent thinks, as a real vehicle would; ``pause_between_steps`` runs it in
lockstep instead (sim control USER_5 with a duration: the simulator flies exactly one
decision period, then freezes by itself, and the observation waits for a scan taken there)
for agents or machines slower than the decision period.

Optional shield (``MavlinkEnvConfig.shield``): ``autonomy.safety.SafetyShield`` filters each
setpoint as in the runtime; ``info["interventions"]`` names what it did this step and
``shield.counts`` totals them (each start of an intervention is also logged by
``uavnav.safety``).

Resources: the env owns a background thread running the link's asyncio loop, the link's
UDP socket and, when ``url`` is None, the simulator process it started
(``training.simproc``). ``close()`` releases all of them.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import logging
import math
import threading
from collections.abc import Coroutine
from dataclasses import dataclass, fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from pymavlink.dialects.v20 import common as mavlink2

from autonomy.actions import ActionSpace
from autonomy.altitude import AltitudeHold, AltitudeHoldConfig, reported_z
from autonomy.estimator import VehicleEstimator
from autonomy.link import CommandError, LinkError, open_link
from autonomy.link.base import PX4_MODE_OFFBOARD
from autonomy.navigation import Navigator, NavigatorConfig
from autonomy.observation import ObservationSpec, build_observation, heading_to_goal_rad
from autonomy.runtime import feed_pipeline, feed_tracker, shield_movers
from autonomy.safety import RangeScan, SafetyConfig, SafetyInput, SafetyShield
from simvehicle.disturbance import DisturbanceConfig
from simvehicle.world import Scenario, ScenarioError
from simvehicle.world.scenario import BUILTIN_NAMES
from training.envs.config import NavEnvConfig
from training.envs.scenarios import BuildingSeed, DoorWidth, parse_spec, scenario_of
from training.envs.spaces import make_spaces
from training.rewards import TERMS, RewardConfig, compute_rewards, velocity_heading
from training.simproc import SimProcessError

ENV_ID = "uavnav/IndoorNavMavlink-v0"
log = logging.getLogger("uavnav.mavlink_env")

USER_PLACE_SCENARIO = mavlink2.MAV_CMD_USER_2
USER_REPORT = mavlink2.MAV_CMD_USER_3
USER_COUNTERS = mavlink2.MAV_CMD_USER_4
USER_FREEZE = mavlink2.MAV_CMD_USER_5
MAV_RESULT_UNSUPPORTED = 3
MAV_SEVERITY_CRITICAL = 2
_NAN = float("nan")

TRIMMED_STREAMS_HZ: tuple[tuple[str, float], ...] = (
    ("ATTITUDE", 10.0), ("LOCAL_POSITION_NED", 10.0), ("SYS_STATUS", 1.0),
    ("EXTENDED_SYS_STATE", 2.0), ("ATTITUDE_QUATERNION", 0.0), ("ODOMETRY", 0.0),
    ("GLOBAL_POSITION_INT", 0.0), ("DISTANCE_SENSOR", 0.0), ("POSITION_TARGET_LOCAL_NED", 0.0),
    ("TIMESYNC", 0.0), ("SYSTEM_TIME", 0.0), ("BATTERY_STATUS", 0.0), ("HOME_POSITION", 0.0),
    ("GPS_GLOBAL_ORIGIN", 0.0), ("ESTIMATOR_STATUS", 0.0), ("ATTITUDE_TARGET", 0.0),
    ("GPS_RAW_INT", 0.0), ("SERVO_OUTPUT_RAW", 0.0), ("SCALED_PRESSURE", 0.0),
    ("VIBRATION", 0.0), ("MISSION_CURRENT", 0.0), ("PING", 0.0),
    ("POSITION_TARGET_GLOBAL_INT", 0.0), ("OBSTACLE_DISTANCE", 10.0),
)
"""Stream rates (Hz of vehicle time, 0 = off) the env asks for: what the pipeline reads.
Pose and attitude at 10 Hz (five estimator updates per 0.5 s decision, sent at the same
stamps so the second costs no prediction; at 20 Hz the filter took half of a training
process's CPU); OBSTACLE_DISTANCE at PX4's 10 Hz, named so that an env connecting to a
simulator another client trimmed (``lockstep_scan_rate_hz``) gets it back. PX4's onboard defaults (ATTITUDE 100 Hz, ...) times a
speed factor of 10-20 would spend more than a CPU core decoding and filtering messages
nobody uses, and a starved event loop also starves the offboard setpoint stream."""


LINK_FAILURES: tuple[type[BaseException], ...] = (LinkError, OSError, TimeoutError,
                                                  SimProcessError)
"""What a failed link raises (an unanswered command, a stopped vehicle clock, a socket
error, a simulator that exited): the failures the trainer and the in-the-loop evaluation
recover from by restarting the env."""


class VehicleNotReady(LinkError):
    """A reset placed the vehicle but it did not come up armed in OFFBOARD at the start
    within ``ready_timeout_s`` (it answers; it is not ready)."""


@dataclass(frozen=True)
class MavlinkEnvConfig:
    """How the in-the-loop env reaches its vehicle.

    url: connect to a running ``uavnav sim --sim-control`` (e.g. ``udpin://0.0.0.0:14540``);
      None = start one (``training.simproc``) on free ports, flying the env's scenario.
    speed_factor, sim_seed: of the simulator the env starts (ignored with ``url``).
    connect_timeout_s: wall seconds to wait for the first heartbeat.
    ready_timeout_s: wall seconds a reset waits for a healthy estimate in OFFBOARD.
    step_timeout_s: wall seconds a step waits for the vehicle clock to reach its deadline.
    setpoint_rate_hz: offboard stream rate (wall Hz); None = max(25, 5 x speed_factor), so
      the stream stays above 5 Hz of vehicle time (PX4 needs > 2 Hz); in lockstep
      (``pause_between_steps``) None = 25: every run starts with a setpoint sent for it and
      the vehicle clock stands still between runs, so a faster stream only loads both ends.
    stream_rates_hz: (message name, Hz) pairs requested with SET_MESSAGE_INTERVAL at
      connect (0 = off); None = keep the autopilot's defaults.
    lockstep_scan_rate_hz: in lockstep without a planner, OBSTACLE_DISTANCE at this rate
      (vehicle Hz) instead of ``stream_rates_hz``'s: a step reads only the scan of the frame
      each run ends with, so the scans in between are cast, sent and decoded for nothing;
      None = ``stream_rates_hz`` as given.
    offboard_loss_timeout_s: COM_OF_LOSS_T (vehicle seconds) to set at connect; None = for a
      simulator the env starts max(1, 0.25 x speed_factor), i.e. a quarter wall second
      without setpoints (PX4's 1 s at 20x is 50 wall ms: one scheduling hiccup of a loaded
      machine), and the vehicle's own value for a simulator given by ``url``.
    shield: filter setpoints with ``SafetyShield(shield)``; None = no shield.
    pause_between_steps: lockstep — each step flies exactly one decision period (USER_5 run
      for a duration), the vehicle frozen between steps.
    altitude_hold: the down velocity sent with each step holds the altitude of the reset
      (:mod:`autonomy.altitude`, as the runtime does).
    sim_log: file for the started simulator's output (None: a temporary file).
    planner: fly with the navigation layer (:mod:`autonomy.navigation`, as ``uavnav fly``):
      the observation's goal is the planner's subgoal; no route: the step holds (setpoint
      0) and after ``unreachable_timeout_s`` the episode ends as ``unreachable``.
    track_people: run the runtime's tracker of moving obstacles on every scan
      (:mod:`autonomy.perception`): the shield predicts its tracks, the planner's map leaves
      them out (OBSTACLE_DISTANCE then stays at 10 Hz in lockstep too).
    people_per_400m2: the simulator the env starts walks this many people per 400 m^2
      (``uavnav sim --people``); a contact a walker caused where the vehicle could not get
      away ends the episode as ``collision_by_person``.
    """

    url: str | None = None
    speed_factor: float = 10.0
    sim_seed: int = 0
    connect_timeout_s: float = 20.0
    ready_timeout_s: float = 10.0
    step_timeout_s: float = 10.0
    setpoint_rate_hz: float | None = None
    stream_rates_hz: tuple[tuple[str, float], ...] | None = TRIMMED_STREAMS_HZ
    lockstep_scan_rate_hz: float | None = 2.0
    offboard_loss_timeout_s: float | None = None
    shield: SafetyConfig | None = None
    altitude_hold: AltitudeHoldConfig = AltitudeHoldConfig()
    pause_between_steps: bool = False
    sim_log: str | None = None
    planner: NavigatorConfig | None = None
    unreachable_timeout_s: float = 10.0
    track_people: bool = False
    people_per_400m2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("speed_factor", "connect_timeout_s", "ready_timeout_s", "step_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"MavlinkEnvConfig.{name} must be a number > 0, got {v!r}")
        if self.setpoint_rate_hz is not None and not self.setpoint_rate_hz >= 20.0:
            raise ValueError(f"MavlinkEnvConfig.setpoint_rate_hz must be >= 20 (PX4 needs a "
                             f"steady stream) or None, got {self.setpoint_rate_hz!r}")
        v = self.offboard_loss_timeout_s
        if v is not None and not (isinstance(v, int | float) and 0 < v <= 60):
            raise ValueError("MavlinkEnvConfig.offboard_loss_timeout_s must be in (0, 60] s "
                             f"(COM_OF_LOSS_T's range) or None, got {v!r}")
        if self.planner is not None and not isinstance(self.planner, NavigatorConfig):
            raise ValueError("MavlinkEnvConfig.planner must be an autonomy.navigation."
                             f"NavigatorConfig or None, got {type(self.planner).__name__}")
        if self.shield is not None and not isinstance(self.shield, SafetyConfig):
            raise ValueError("MavlinkEnvConfig.shield must be an autopilot.safety.SafetyConfig "
                             f"or None, got {type(self.shield).__name__}")
        for name, hz in self.stream_rates_hz or ():
            if f"MAVLINK_MSG_ID_{name}" not in vars(mavlink2) or not hz >= 0:
                raise ValueError(f"MavlinkEnvConfig.stream_rates_hz entry ({name!r}, {hz!r}) "
                                 "needs a MAVLink message name and a rate >= 0 Hz")

        v = self.lockstep_scan_rate_hz
        if v is not None and not (isinstance(v, int | float) and 0 < v <= 50):
            raise ValueError("MavlinkEnvConfig.lockstep_scan_rate_hz must be in (0, 50] Hz or "
                             f"None, got {v!r}")

    @property
    def stream_rate_hz(self) -> float:
        if self.setpoint_rate_hz is not None:
            return float(self.setpoint_rate_hz)
        if self.pause_between_steps:
            return 25.0
        return max(25.0, 5.0 * float(self.speed_factor))

    def requested_stream_rates(self) -> tuple[tuple[str, float], ...] | None:
        """The (message name, Hz) pairs the env asks for: ``stream_rates_hz``, with
        OBSTACLE_DISTANCE at ``lockstep_scan_rate_hz`` in lockstep without a planner."""
        rates = self.stream_rates_hz
        if not (self.pause_between_steps and self.planner is None and not self.track_people
                and self.lockstep_scan_rate_hz is not None):
            return rates
        kept = tuple((n, hz) for n, hz in rates or () if n != "OBSTACLE_DISTANCE")
        return kept + (("OBSTACLE_DISTANCE", float(self.lockstep_scan_rate_hz)),)


@dataclass(frozen=True)
class Room:
    """One room of the env's pool and how sim control USER_2 selects it: ``selector`` is
    (param1, param2) — built-in index, or (-1, seed) for a procedural room, (-2, seed) for
    a procedural building, or (NaN, NaN)
    for a scenario file the simulator must already fly."""

    scenario: Scenario
    selector: tuple[float, float]
    spec: str


def room_pool(spec: str) -> tuple[Room, ...]:
    """Rooms of a scenario spec (the fast env's syntax, :mod:`training.envs.scenarios`),
    each with its sim-control selector."""
    rooms = []
    for entry in parse_spec(spec):
        sc = scenario_of(entry)
        if isinstance(entry, BuildingSeed):
            rooms.append(Room(sc, (-2.0, float(entry.seed)), f"procedural-building:{entry.seed}"))
        elif isinstance(entry, int):
            rooms.append(Room(sc, (-1.0, float(entry)), f"procedural:{entry}"))
        elif isinstance(entry, DoorWidth) and entry.points_seed == 0:
            rooms.append(Room(sc, (-3.0, float(entry.width_m)), f"door:{entry.width_m:g}"))
        elif isinstance(entry, DoorWidth):
            raise ScenarioError(f"door:{entry.width_m:g}:{entry.points_seed}: the simulator's "
                                "sim control picks door rooms by width only; in the loop, fly "
                                f"door:{entry.width_m:g}")
        elif entry in BUILTIN_NAMES:
            rooms.append(Room(sc, (float(BUILTIN_NAMES.index(entry)), _NAN), entry))
        else:
            rooms.append(Room(sc, (_NAN, _NAN), entry))
    return tuple(rooms)


class _LoopThread:
    """An asyncio event loop in a daemon thread; ``call`` runs a coroutine there and waits."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="mavlink-env-loop",
                                       daemon=True)
        self.thread.start()

    def call(self, coro: Coroutine, timeout_s: float) -> Any:
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return fut.result(timeout_s)
        except concurrent.futures.TimeoutError:
            fut.cancel()
            raise LinkError(f"the vehicle did not answer within {timeout_s:.1f} wall seconds; "
                            "is the simulator still running?") from None

    def stop(self) -> None:
        if self.loop.is_closed():
            return
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5.0)
        if not self.thread.is_alive():
            self.loop.close()


_NAV_KEYS = {f.name for f in fields(NavEnvConfig)}
_LINK_KEYS = {f.name for f in fields(MavlinkEnvConfig)}


class MavlinkNavEnv(gym.Env):
    """One vehicle of ``uavnav sim`` flying the paper's task in the loop (module docstring).

    Build with ``config=NavEnvConfig(...)`` and ``link=MavlinkEnvConfig(...)``, or with
    keyword settings of either dataclass (``scenario="paper-room", speed_factor=20``).
    ``reset(options=...)`` accepts ``room`` (pool index), ``start_index``, ``goal_index``
    (candidate points) and ``yaw_rad`` to fix what is otherwise drawn.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: NavEnvConfig | None = None, link: MavlinkEnvConfig | None = None,
                 *, actions: ActionSpace | None = None, loop_thread: _LoopThread | None = None,
                 **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        unknown = set(kwargs) - _NAV_KEYS - _LINK_KEYS
        if unknown:
            raise TypeError(f"unknown IndoorNavMavlink settings {sorted(unknown)}; known: "
                            f"{sorted(_NAV_KEYS | _LINK_KEYS)}")
        nav_kw = {k: v for k, v in kwargs.items() if k in _NAV_KEYS}
        link_kw = {k: v for k, v in kwargs.items() if k in _LINK_KEYS}
        if (config is not None and nav_kw) or (link is not None and link_kw):
            raise TypeError("pass either config=/link= or keyword settings, not both")
        self.config = config if config is not None else NavEnvConfig(**nav_kw)
        self.link_config = link if link is not None else MavlinkEnvConfig(**link_kw)
        self._check_supported(self.config)
        if self.spec is None:  # not made by gymnasium.make: still say what this env is
            self.spec = EnvSpec(
                ENV_ID, entry_point="training.envs.mavlink_env:MavlinkNavEnv",
                nondeterministic=True, max_episode_steps=None)
        self.actions = self.config.actions if actions is None else actions
        self.obs_spec = ObservationSpec(num_beams=self.config.lidar_beams,
                                        max_range_m=self.config.lidar_range_m,
                                        version=self.config.observation_version)
        self.observation_space, self.action_space = make_spaces(self)
        self.reward_cfg = RewardConfig(model=self.config.reward_model)
        self.period_s = float(self.config.decision_period_s)
        self.rooms = room_pool(self.config.scenario)
        if len(self.rooms) > 1 and any(math.isnan(r.selector[0]) for r in self.rooms):
            raise ValueError(f"scenario {self.config.scenario!r}: a pool of rooms can only hold "
                             "built-in and procedural rooms or buildings (sim control cannot load "
                             "files)")
        self.estimator = VehicleEstimator()
        self.altitude = AltitudeHold(self.link_config.altitude_hold)
        self.shield = SafetyShield(replace(self.link_config.shield, decision_period_s=self.period_s)
                                   ) if self.link_config.shield else None
        self.navigator = Navigator(self.link_config.planner) \
            if self.link_config.planner is not None else None
        self.tracker = None
        if self.link_config.track_people:
            from autonomy.perception import MovingObstacleTracker

            self.tracker = MovingObstacleTracker()
        self._hold = False
        self.late_steps = 0
        self.offboard_recoveries = 0
        self._lockstep_step = 0  # USER_5 run number (the simulator forgets it at each reset)
        self.reset_retries = 0
        self._sim: Any = None
        self._link: Any = None
        self._queue: asyncio.Queue | None = None
        self._scan: RangeScan | None = None
        self._sim_room: Room | None = None
        self._episode: dict[str, Any] | None = None
        self._crash_text = False
        self._disarmed = False
        # the vehicle's latest STATUSTEXTs, (vehicle s, text): why a "lost" episode ended
        self._texts: collections.deque[tuple[float, str]] = collections.deque(maxlen=6)
        # the episode's last steps (dicts): what led to a collision or a loss
        self._recent: collections.deque[dict[str, Any]] = collections.deque(maxlen=6)
        self._heartbeat_seen = False
        self._next_t: float | None = None
        self._closed = False
        # ``loop_thread``: an event loop shared with other envs (its owner stops it)
        self._owns_thread = loop_thread is None
        self._thread = loop_thread if loop_thread is not None else _LoopThread()
        try:
            self._connect()
        except BaseException:
            self.close()
            raise

    def set_scenario(self, spec: str) -> None:
        """Draw episodes from the rooms of ``spec`` from the next reset on (a curriculum
        stage); sim control USER_2 moves the running simulator there."""
        rooms = room_pool(spec)
        if len(rooms) > 1 and any(math.isnan(r.selector[0]) for r in rooms):
            raise ValueError(f"scenario {spec!r}: a pool of rooms can only hold built-in and "
                             "procedural rooms (sim control cannot load files)")
        self.config = replace(self.config, scenario=spec)
        self.rooms = rooms

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _check_supported(cfg: NavEnvConfig) -> None:
        if cfg.disturbance != DisturbanceConfig():
            raise ValueError("the in-the-loop env cannot simulate NavEnvConfig.disturbance "
                             "(pose noise, gusts); leave it at its default, or use the fast env")
        if not (0.0 <= cfg.lidar_noise_std_m <= 5.0 and 0.0 <= cfg.lidar_dropout_prob <= 1.0):
            raise ValueError("lidar_noise_std_m must be in [0, 5] m and lidar_dropout_prob in "
                             "[0, 1] (the simulator's SIM_LIDAR_NOISE / SIM_LIDAR_DROP ranges)")

    def _connect(self) -> None:
        lc = self.link_config
        url = lc.url
        if url is None:
            from training.simproc import SimProcess, SimProcessConfig, stream_rate_args

            self._sim = SimProcess(SimProcessConfig(
                scenario=self.rooms[0].spec, speed_factor=lc.speed_factor, seed=lc.sim_seed,
                lidar_beams=self.config.lidar_beams,
                lidar_rays_per_beam=self.config.lidar_rays_per_beam,
                extra_args=stream_rate_args(lc.requested_stream_rates())
                + (("--people", repr(float(lc.people_per_400m2)))
                   if lc.people_per_400m2 > 0 else ())), log_path=lc.sim_log)
            self._sim.start(lc.connect_timeout_s)
            url = self._sim.url
        self._link = open_link(url, setpoint_rate_hz=lc.stream_rate_hz)
        self._call(self._a_connect(), lc.connect_timeout_s + 15.0)

    def _call(self, coro: Coroutine, timeout_s: float) -> Any:
        if self._closed:
            coro.close()
            raise LinkError("this environment was closed; make a new one")
        return self._thread.call(coro, timeout_s)

    async def _a_connect(self) -> None:
        link = self._link
        await link.connect(self.link_config.connect_timeout_s)
        self._queue = link.subscribe(maxsize=5000)
        try:
            await link.command_long(USER_REPORT, what="sim control report (MAV_CMD_USER_3)")
        except CommandError as exc:
            if exc.result == MAV_RESULT_UNSUPPORTED:
                raise LinkError("the vehicle refuses sim control (MAV_CMD_USER_1..5): start the "
                                "simulator with `uavnav sim --sim-control`") from None
            raise
        for name, hz in self.link_config.requested_stream_rates() or ():
            msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            interval_us = -1.0 if hz == 0 else 1e6 / hz
            for attempt in range(3):  # untrimmed streams can flood a busy machine at first
                try:
                    await link.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id,
                                            interval_us, what=f"set {name} rate")
                    break
                except CommandError as exc:
                    if exc.result is not None:
                        raise
                    if attempt == 2:
                        log.warning("%s; going on with the vehicle's rate", exc)
        loss_t = self.link_config.offboard_loss_timeout_s
        if loss_t is None and self._sim is not None:
            loss_t = max(1.0, 0.25 * self.link_config.speed_factor)
        if loss_t is not None:
            await link.set_param("COM_OF_LOSS_T", float(loss_t))
        cfg = self.config
        if cfg.lidar_noise_std_m or cfg.lidar_dropout_prob:
            await link.set_param("SIM_LIDAR_NOISE", cfg.lidar_noise_std_m)
            await link.set_param("SIM_LIDAR_DROP", cfg.lidar_dropout_prob)
        link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        link.start_setpoint_stream()

    # ------------------------------------------------------------------ telemetry
    def _feed(self, msg: Any) -> None:
        """One decoded message into the estimator / scan store / episode-end flags."""
        name = msg.get_type()
        scan = feed_pipeline(self.estimator, msg, self._link.vehicle_time_s)
        if scan is not None:
            self._scan = scan
            feed_tracker(self.tracker, self.estimator, scan)
        elif name == "STATUSTEXT":
            text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else str(msg.text)
            self._texts.append((self._link.vehicle_time_s or 0.0, text))
            if msg.severity <= MAV_SEVERITY_CRITICAL and text.startswith("Crash"):
                self._crash_text = True
        elif name == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self._heartbeat_seen = True
            if not msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED:
                self._disarmed = True

    def _drain_now(self) -> None:
        q = self._queue
        while q is not None and not q.empty():
            self._feed(q.get_nowait())

    async def _wait_one(self, timeout_s: float) -> None:
        """Feed everything queued, waiting up to ``timeout_s`` wall seconds for one message."""
        q = self._queue
        assert q is not None
        if q.empty():
            try:
                self._feed(await asyncio.wait_for(q.get(), timeout_s))
            except TimeoutError:
                return
        self._drain_now()

    def _flush(self) -> None:
        q = self._queue
        while q is not None and not q.empty():
            q.get_nowait()

    # ------------------------------------------------------------------ sim control
    async def _freeze(self, frozen: bool) -> float:
        await self._link.command_long(USER_FREEZE, 1.0 if frozen else 0.0,
                                      what="sim control freeze (MAV_CMD_USER_5)")
        return self._link.vehicle_time_s or 0.0

    async def _try_offboard(self) -> bool:
        """Ask for OFFBOARD; False (not raised) when refused or unanswered: callers retry."""
        try:
            await self._link.set_px4_mode(*PX4_MODE_OFFBOARD)
            return True
        except CommandError:
            return False

    async def _crash_count(self) -> int:
        ack = await self._link.command_long(USER_REPORT, what="sim control report (MAV_CMD_USER_3)")
        return int(ack.result_param2)

    async def _a_reset(self, room: Room, start: int, goal: int, yaw: float) -> float:
        link = self._link
        link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        if self.link_config.pause_between_steps:
            await self._freeze(False)
        p1, p2 = (_NAN, _NAN) if room is self._sim_room else room.selector
        ack = await link.command_long(USER_PLACE_SCENARIO, p1, p2, float(start), float(goal),
                                      1.0, float(yaw), what="sim control place (MAV_CMD_USER_2)")
        points = len(room.scenario.points_ne_m)
        if int(ack.result_param2) != points:
            raise LinkError(
                f"the simulator's room has {int(ack.result_param2)} candidate points but "
                f"{room.spec!r} has {points}: start the simulator with --scenario {room.spec}")
        self._sim_room = room
        await link.command_long(USER_COUNTERS, 1.0, what="sim control reset crash counter")
        await self._try_offboard()
        t_place = link.vehicle_time_s or 0.0
        self._flush()
        self.estimator.reset()
        if self.tracker is not None:
            self.tracker.reset()
        self._scan = None
        self._crash_text = self._disarmed = self._heartbeat_seen = False
        self._texts.clear()
        self._recent.clear()
        start_ne = room.scenario.points_ne_m[start]
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.link_config.ready_timeout_s
        why = "no telemetry"
        while loop.time() < deadline:
            await self._wait_one(0.05)
            t = link.vehicle_time_s
            if t is None or not self.estimator.initialised:
                continue
            health = self.estimator.health(t)
            pos = self.estimator.state.x[:2]
            if not health.healthy:
                why = f"estimator: {health.reason}"
            elif self._scan is None or self._scan.t_s <= t_place:
                why = "no OBSTACLE_DISTANCE since the reset"
            elif not self._heartbeat_seen or self._disarmed \
                    or link.flight_mode != PX4_MODE_OFFBOARD:
                why = f"vehicle not armed in OFFBOARD (mode {link.flight_mode})"
                if self._heartbeat_seen and link.flight_mode != PX4_MODE_OFFBOARD:
                    self._heartbeat_seen = False  # ask again, then wait for the next heartbeat
                    await self._try_offboard()
            elif float(np.hypot(*(pos - start_ne))) > 1.0:
                why = f"vehicle at {pos.round(2).tolist()}, not at the start {start_ne.tolist()}"
            else:
                if self.link_config.pause_between_steps:
                    await self._freeze(True)
                self.altitude.set_reference(reported_z(link.latest("LOCAL_POSITION_NED"), t)[0])
                return t
        raise VehicleNotReady(f"reset: vehicle not ready after "
                              f"{self.link_config.ready_timeout_s} s: {why}")

    async def _a_step(self, forward_m_s: float, yaw_rate_rad_s: float,
                      right_m_s: float = 0.0) -> dict[str, Any]:
        """Fly one decision period at a body FRD setpoint (forward, right m/s; yaw rate
        rad/s, + clockwise), through the shield when there is one."""
        link = self._link
        self._drain_now()
        out: dict[str, Any] = {"interventions": (), "late": False}
        if self.shield is not None:
            forward_m_s, right_m_s, yaw_rate_rad_s, out["interventions"] = self._shielded(
                forward_m_s, yaw_rate_rad_s, right_m_s)
        down = self.altitude.down_m_s(*reported_z(link.latest("LOCAL_POSITION_NED"),
                                                  link.vehicle_time_s))
        sent = link.setpoints_sent
        link.set_velocity_body(forward_m_s, right_m_s, down, yaw_rate_rad_s)
        out["setpoint"] = (forward_m_s, yaw_rate_rad_s)
        out["down_m_s"] = down
        pause = self.link_config.pause_between_steps
        if pause:
            if link.setpoints_sent == sent:  # unchanged: the run still starts with its own
                link.send_setpoint_now()
            # lockstep: the simulator flies exactly one period, then freezes by itself, so a
            # slow agent or a loaded machine cannot stretch the step; numbered, so that a
            # resend after a late ack does not run the step twice
            self._lockstep_step += 1
            ack = await link.command_long(USER_FREEZE, 0.0, self.period_s,
                                          float(self._lockstep_step),
                                          what="sim control run one step (MAV_CMD_USER_5)")
            deadline = ack.result_param2 / 1000.0
        else:
            now = link.vehicle_time_s or 0.0
            deadline = self._next_t if self._next_t is not None else now + self.period_s
            if now >= deadline:
                out["late"] = True
                deadline = now + self.period_s
        self._next_t = deadline + self.period_s
        out["deadline_s"] = deadline
        loop = asyncio.get_running_loop()
        wall_deadline = loop.time() + self.link_config.step_timeout_s
        while not self._crash_text and ((link.vehicle_time_s or 0.0) < deadline or (
                pause and (self._scan is None or self._scan.t_s < deadline))):
            # paused: also wait for a scan taken after the step (the vehicle is frozen there)
            if loop.time() > wall_deadline:
                raise LinkError(
                    f"the vehicle clock stopped at {link.vehicle_time_s} s before the step "
                    f"deadline {deadline:.2f} s ({self.link_config.step_timeout_s} wall s); "
                    "is the simulator still running?")
            await self._wait_one(0.05)
        out["collided"] = False
        out["lost"] = False
        if self._crash_text or self._disarmed:
            crashes = await self._crash_count()
            out["collided"] = crashes > 0
            out["lost"] = not out["collided"]
        elif link.flight_mode != PX4_MODE_OFFBOARD and self._heartbeat_seen:
            # the offboard-loss failsafe fired (setpoint stream starved): switch back
            self.offboard_recoveries += 1
            self._heartbeat_seen = False
            await self._try_offboard()
        out["t_s"] = link.vehicle_time_s
        return out

    def _shielded(self, fwd: float, rate: float, right: float = 0.0
                  ) -> tuple[float, float, float, tuple[str, ...]]:
        """(forward m/s, right m/s, yaw rate rad/s, interventions) to send: what the shield
        lets through, plus the velocity-error compensation."""
        t = self._link.vehicle_time_s or 0.0
        est_ok = self.estimator.initialised
        health = self.estimator.health(t) if est_ok else None
        pos = yaw = vel = verr = None
        if est_ok:
            est = self.estimator.predict_to(max(t, self.estimator.time_s or t))
            pos, yaw = (float(est.x[0]), float(est.x[1])), est.yaw_rad
            vel = (float(est.x[2]), float(est.x[3]))
            if est.velocity_error_ne_m_s is not None:
                verr = (float(est.velocity_error_ne_m_s[0]), float(est.velocity_error_ne_m_s[1]))
        assert self.shield is not None
        # lockstep: the vehicle's clock stood still between steps (only heartbeats came),
        # so nothing it sent has aged; a link lost then fails the step's run command
        age = 0.0 if self.link_config.pause_between_steps else self._link.telemetry_age_s
        situation = SafetyInput(
            t_s=t, telemetry_age_s=age,
            estimator_healthy=bool(health and health.healthy), pos_ne_m=pos, yaw_rad=yaw,
            scan=self._scan, estimator_reason=health.reason if health else "not initialised",
            vel_ne_m_s=vel, velocity_error_ne_m_s=verr,
            sigma_position_m=est.sigma_position_m if est_ok else None,
            yaw_rate_rad_s=est.yaw_rate_rad_s if est_ok else None,
            sigma_velocity_m_s=est.sigma_velocity_m_s if est_ok else None,
            movers=shield_movers(self.tracker, t, self.shield.config.sigma_gain)
            if bool(health and health.healthy) else None)
        d = self.shield.filter(fwd, rate, situation, right_m_s=right)
        send_fwd, send_right = self.shield.compensated(d, situation)
        return send_fwd, send_right, d.yaw_rate_rad_s, d.interventions

    # ------------------------------------------------------------------ observation
    def _estimate(self, t: float) -> tuple[np.ndarray, float, np.ndarray]:
        """The estimate at vehicle time ``t``: position [north, east] m, yaw rad, velocity
        [north, east] m/s."""
        est = self.estimator.predict_to(max(t, self.estimator.time_s or t))
        return (np.array([float(est.x[0]), float(est.x[1])]), float(est.yaw_rad),
                np.array([float(est.x[2]), float(est.x[3])]))

    def _observe(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(observation, estimated position, yaw) at vehicle time ``t``, as the runtime builds it."""
        pos, yaw, vel = self._estimate(t)
        sc = self._scan
        assert sc is not None and self._episode is not None
        msg = self._link.latest("OBSTACLE_DISTANCE")
        min_cm = float(getattr(msg, "min_distance", 0)) if msg is not None else 0.0
        target = self._episode["goal"]
        nav = self.navigator
        if nav is not None:
            movers = None if self.tracker is None else \
                self.tracker.mover_elements(sc, pos, yaw)
            d = nav.update(t, pos, yaw, sc.distances_cm, sc.increment_deg, sc.angle_offset_deg,
                           sc.max_distance_cm, min_cm, movers=movers)
            self._hold = d.subgoal_ne_m is None
            if not self._hold:
                target = np.asarray(d.subgoal_ne_m)
        obs = build_observation(self.obs_spec, pos, yaw, target, sc.distances_cm,
                                sc.increment_deg, sc.angle_offset_deg, min_cm,
                                sc.max_distance_cm, vel_ne_m_s=vel)[0]
        return obs, pos, yaw

    def _check_scan(self) -> None:
        sc = self._scan
        assert sc is not None
        want_inc = 360.0 / min(self.config.lidar_beams, 72)
        if abs(sc.increment_deg - want_inc) > 1e-3:
            raise LinkError(f"the vehicle's OBSTACLE_DISTANCE has {sc.increment_deg:g} deg "
                            f"sectors, the env expects {want_inc:g} ({self.config.lidar_beams} "
                            f"beams): start the simulator with --lidar-beams "
                            f"{self.config.lidar_beams}")
        if sc.max_distance_cm < 100.0 * self.config.lidar_range_m - 1.0:
            raise LinkError(f"the vehicle's range sensor reaches {sc.max_distance_cm / 100:g} m, "
                            f"less than the env's lidar_range_m {self.config.lidar_range_m:g} m")

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        room, a, b, yaw = self._draw_episode(options)
        t = self._call(self._a_reset_retrying(room, a, b, yaw),
                       3 * (self.link_config.ready_timeout_s + 10.0))
        return self._start_episode(room, a, b, t)

    def _draw_episode(self, options: dict | None) -> tuple[Room, int, int, float]:
        """(room, start index, goal index, yaw rad) of the next episode, from ``np_random``
        unless ``options`` fix them."""
        opts = dict(options or {})
        rng = self.np_random
        k = opts.pop("room", None)
        if k is None:
            k = int(rng.integers(0, len(self.rooms))) if len(self.rooms) > 1 else 0
        if not 0 <= int(k) < len(self.rooms):
            raise ValueError(f"reset option room={k} outside 0..{len(self.rooms) - 1}")
        room = self.rooms[int(k)]
        pts = room.scenario.points_ne_m
        p = pts.shape[0]
        a = int(rng.integers(0, p))
        b = int(room.scenario.draw_goals(np.array([a]), rng)[0])
        yaw = float(rng.uniform(-math.pi, math.pi))
        a = int(opts.pop("start_index", a))
        b = int(opts.pop("goal_index", b))
        yaw = float(opts.pop("yaw_rad", yaw))
        if opts:
            raise ValueError(f"unknown reset options {sorted(opts)}; known: room, start_index, "
                             "goal_index, yaw_rad")
        if not (0 <= a < p and 0 <= b < p and a != b):
            raise ValueError(f"start_index {a} and goal_index {b} must differ and lie in 0..{p - 1}")
        return room, a, b, yaw

    async def _a_reset_retrying(self, room: Room, a: int, b: int, yaw: float) -> float:
        for attempt in range(3):  # a loaded machine can drop an ack: the reset is idempotent
            wait_s = self.link_config.ready_timeout_s + 10.0
            try:
                t = await asyncio.wait_for(self._a_reset(room, a, b, yaw), wait_s)
                break
            except TimeoutError:
                raise LinkError(f"the vehicle did not answer within {wait_s:.1f} wall seconds; "
                                "is the simulator still running?") from None
            except CommandError as exc:
                if exc.result is not None or attempt == 2:
                    raise
            except VehicleNotReady:
                # a loaded machine can starve the setpoint stream the OFFBOARD switch needs:
                # the same episode (room, points, yaw) is placed again
                if attempt == 2:
                    raise
        self.reset_retries += attempt
        return t

    def _start_episode(self, room: Room, a: int, b: int, t: float):
        """(observation, info) of an episode whose reset ended at vehicle time ``t``."""
        pts = room.scenario.points_ne_m
        self._check_scan()
        goal = pts[b].astype(np.float64)
        if self.navigator is not None:
            self.navigator.reset()
            self.navigator.set_goal(goal)
        self._episode = {"room": room, "goal": goal, "start": pts[a].astype(np.float64),
                         "steps": 0, "return": 0.0, "path_m": 0.0, "interventions": 0,
                         "radius": self.config.goal_radius_m or room.scenario.goal_radius_m,
                         "budget": self.config.episode_steps(room.scenario, pts[a], goal)}
        obs, pos, _ = self._observe(t)
        self._episode["pos"] = pos
        self._episode["prev_distance"] = float(np.hypot(*(pos - goal)))
        self._next_t = t + self.period_s
        info = {"start_ne_m": pts[a].copy(), "goal_ne_m": goal.copy(), "pos_ne_m": pos.copy(),
                "room": room.spec, "t_s": t}
        return obs, info

    def step(self, action):
        ep = self._episode
        if ep is None:
            raise RuntimeError("call reset() before step()")
        if ep.get("done"):
            raise RuntimeError("the episode has ended: call reset() before stepping again")
        fwd_cmd, right_cmd, rate_cmd = self.actions.to_frd(int(action))
        if self._hold:  # the planner has no route: hold where it is
            fwd_cmd, right_cmd, rate_cmd = 0.0, 0.0, 0.0
        res = self._call(self._a_step(fwd_cmd, rate_cmd, right_cmd),
                         self.link_config.step_timeout_s + 10.0)
        return self._finish_step((fwd_cmd, right_cmd), res)

    def _finish_step(self, cmd_m_s: tuple[float, float], res: dict[str, Any]):
        """Observation, reward, terminated, truncated, info of a flown step (``_a_step``'s
        result; ``cmd_m_s`` the table action's body (forward, right) velocity, m/s)."""
        ep = self._episode
        assert ep is not None
        t = float(res["t_s"])
        obs, pos, yaw = self._observe(t)
        ep["path_m"] += float(np.hypot(*(pos - ep["pos"])))
        ep["pos"] = pos
        distance = float(np.hypot(*(pos - ep["goal"])))
        heading = float(heading_to_goal_rad(pos, yaw, ep["goal"])[0])
        collided = bool(res["collided"])
        lost = bool(res["lost"])
        goal = distance <= ep["radius"] and not collided and not lost
        speed, along = velocity_heading(np.array([heading]), np.array([cmd_m_s[0]]),
                                        np.array([cmd_m_s[1]]))
        reward, terms = compute_rewards(
            self.reward_cfg, prev_distance_m=np.array([ep["prev_distance"]]),
            distance_m=np.array([distance]), heading_rad=along,
            speed_m_s=speed, reached_goal=np.array([goal]),
            collided=np.array([collided]))
        ep["prev_distance"] = distance
        ep["steps"] += 1
        ep["return"] += float(reward[0])
        ep["interventions"] += int(bool(res["interventions"]))
        self.late_steps += int(res["late"])
        sc = self._scan
        self._recent.append({
            "t_s": round(t, 2), "pos_ne_m": [round(float(v), 2) for v in pos],
            "yaw_rad": round(float(yaw), 2), "setpoint": [round(float(v), 2) for v in
                                                       res["setpoint"]],
            "interventions": list(res["interventions"]),
            "nearest_m": None if sc is None else round(sc.sector_min_m(180.0), 2),
            "down_m_s": round(float(res.get("down_m_s", 0.0)), 2)})
        terminated = goal or collided or lost
        nav = self.navigator
        gave_up = (nav is not None and nav.unreachable_since_s is not None and not terminated
                   and t - nav.unreachable_since_s >= self.link_config.unreachable_timeout_s)
        truncated = (ep["steps"] >= ep["budget"] or gave_up) and not terminated
        info: dict[str, Any] = {
            "goal": goal, "collision": collided, "lost": lost, "timeout": truncated,
            "distance_m": distance, "heading_rad": heading,
            "reward_terms": {k: float(terms[k][0]) for k in TERMS},
            "pos_ne_m": pos.copy(), "t_s": t, "deadline_s": float(res["deadline_s"]),
            "late": bool(res["late"]),
            "setpoint": tuple(res["setpoint"]), "interventions": tuple(res["interventions"]),
            "estimator_healthy": bool(self.estimator.health(t).healthy),
        }
        if terminated or truncated:
            ep["done"] = True
            by_person = collided and any(x.startswith("Person hit") and
                                         x.endswith("walker's fault") for _, x in self._texts)
            info["reason"] = ("goal" if goal else "collision_by_person" if by_person
                              else "collision" if collided else "lost" if lost
                              else "unreachable" if gave_up else "timeout")
            info["is_success"] = goal
            if lost or collided:  # what the vehicle said, and the steps before
                info["vehicle_texts"] = [f"{t:.2f} s: {x}" for t, x in self._texts]
                info["last_steps"] = list(self._recent)
            info["episode"] = {
                "r": ep["return"], "l": ep["steps"], "path_length_m": ep["path_m"],
                "straight_line_m": float(np.hypot(*(ep["start"] - ep["goal"]))),
                "steps_with_intervention": ep["interventions"]}
        return obs, float(reward[0]), terminated, truncated, info

    def close(self) -> None:
        """Zero setpoint and Hold, stop the link and its thread, stop a started simulator."""
        if self._closed:
            return
        if self._link is not None and not self._thread.loop.is_closed():
            try:
                self._thread.call(self._a_close(), 10.0)
            except (LinkError, RuntimeError, OSError):
                pass
        self._closed = True
        if self._owns_thread:
            self._thread.stop()
        if self._sim is not None:
            self._sim.stop()
            self._sim = None
        super().close()

    async def _a_close(self) -> None:
        link = self._link
        try:
            link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
            if self.link_config.pause_between_steps and self._sim is None:
                await self._freeze(False)
            if self._sim is None and link.vehicle_time_s is not None:
                await link.hold()
        except (LinkError, ValueError):
            pass
        finally:
            await link.close()


def register() -> None:
    """Register ``uavnav/IndoorNavMavlink-v0`` with gymnasium (idempotent)."""
    if ENV_ID in gym.registry:
        return
    gym.register(id=ENV_ID, entry_point="training.envs.mavlink_env:MavlinkNavEnv",
                 nondeterministic=True)
