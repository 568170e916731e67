"""The policy runtime loop: telemetry -> estimator -> map/planner (subgoal) -> observation ->
policy -> safety -> setpoint.

Timing. Decisions follow the VEHICLE clock (``time_boot_ms`` of telemetry), one per bundle
decision period (``policy.spec.decision_period_s``); the loop never sleeps on wall time to
pace decisions, so a simulator running faster than real time gets decisions at its own pace.
Between decisions the link's independent setpoint task keeps streaming the last setpoint at
>= 20 Hz (wall), so a slow policy never starves PX4's offboard watchdog.

Goals (local NED [north, east] m) are flown in order; a goal counts as reached when the
estimated horizontal distance falls below ``RuntimeConfig.goal_radius_m``.

Safety (``autonomy.safety``). Obstacle shield and geofence only slow the setpoint; an
unhealthy estimator zeroes it (the vehicle hovers in offboard, which is a hold); link loss
(no telemetry for ``SafetyConfig.link_loss_timeout_s`` wall seconds) zeroes it, commands
Hold (or Land) and ends the flight with status "link_lost". The vehicle leaving offboard
(an RC or GCS mode switch, ``RuntimeConfig.offboard_lost_s``; not PX4's offboard-loss
failsafe, which PX4 undoes when setpoints flow again) ends it with status "offboard_lost"
and no further command.

Navigation (``autonomy.navigation``, optional ``navigator``): each decision the newest scan
goes into the online map from the estimate's pose, the planner routes to the current goal and
the policy sees heading/distance to the subgoal instead of the goal. No route: the vehicle
holds (setpoint 0, event "goal K unreachable: ..."), the map keeps updating and the flight
goes on when a route opens, else ends at ``max_flight_s``. Each decision record carries
``planner`` (status, subgoal, route length, whether it replanned, the path when it did);
every ``map_log_period_s`` an event record "planner map" carries the map
(:meth:`autonomy.navigation.Navigator.snapshot`).

Logs (``log_dir``): ``flight.jsonl``, one JSON object per decision (vehicle time, estimate,
the scan decided on, observation, action, policy setpoint, flown setpoint, safety action and
interventions) plus event records (``"event"`` key); the link records ``telemetry.tlog``
(all received MAVLink). A ``recorder`` (:class:`autonomy.recording.Recorder`: MCAP, live
view) is handed every record and, with a planner, the map every ``map_period_s``; it queues
them and returns, so the loop never waits for it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from autonomy.altitude import AltitudeHold, AltitudeHoldConfig, reported_z
from autonomy.estimator import VehicleEstimator
from autonomy.link.base import (
    MAV_STATE_CRITICAL,
    PX4_MODE_OFFBOARD,
    CommandError,
    LinkError,
    VehicleLink,
    px4_mode_name,
)
from autonomy.navigation import Navigator
from autonomy.observation import build_observation, distance_to_goal_m
from autonomy.policy import Policy
from autonomy.safety import MoverTracks, RangeScan, SafetyInput, SafetyShield

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_SEVERITY_WARNING = 4
STATUSTEXT_CHUNK_CHARS = 50

log = logging.getLogger("uavnav.runtime")

FLIGHT_LOG = "flight.jsonl"
TLOG = "telemetry.tlog"


@dataclass(frozen=True)
class RuntimeConfig:
    """goal_radius_m: reach distance. max_flight_s: give up after this much vehicle time
    in offboard (status "timeout"). ready_timeout_s: wall seconds to wait for a healthy
    estimate before offboard. takeoff_timeout_s: wall seconds to reach takeoff altitude.
    loop_poll_s: wall seconds the loop waits for telemetry before re-checking link loss.

    Stall recovery (a recovery behaviour, as navigation stacks have): a deterministic policy
    can settle into hovering in front of an obstacle. When the distance to the goal has not
    shrunk by ``stall_progress_m`` within ``stall_window_s`` of vehicle time, the runtime
    samples actions from the policy's own distribution (seeded) for ``recovery_s``, then
    returns to argmax. Logged and counted as the intervention ``stall_recovery``;
    ``stall_window_s = 0`` turns it off. The default window (25 s) is longer than the
    slowest legitimate manoeuvre without progress: a 180 deg turn in place at the paper's
    2/12 rad/s takes 19 s.

    map_log_period_s: vehicle seconds between two map snapshots in the flight log (planner).
    unreachable_timeout_s: with a planner, a goal without a route for this long ends the
    flight (status "unreachable"); the vehicle holds meanwhile.
    offboard_lost_s: the vehicle's heartbeats showing another mode than offboard, outside a
    failsafe, for this long (vehicle time) end the flight (status "offboard_lost"): an RC
    or GCS mode switch; the pilot has the vehicle and the runtime sends no end-of-flight
    command, as a companion must not fight it. PX4's offboard-loss failsafe (heartbeat
    CRITICAL) does not end it: PX4 resumes offboard once setpoints flow again.

    altitude_hold: the down velocity streamed with every decision holds the altitude the
    vehicle had when offboard started (:mod:`autonomy.altitude`: PX4's velocity control
    drifts vertically with its estimate's error); ``AltitudeHoldConfig(gain_per_s=0)``
    streams down 0 as before."""

    goal_radius_m: float = 1.0
    max_flight_s: float = 600.0
    ready_timeout_s: float = 10.0
    takeoff_timeout_s: float = 60.0
    loop_poll_s: float = 0.02
    stall_window_s: float = 25.0
    stall_progress_m: float = 0.5
    recovery_s: float = 5.0
    recovery_seed: int = 0
    altitude_hold: AltitudeHoldConfig = AltitudeHoldConfig()
    map_log_period_s: float = 10.0
    unreachable_timeout_s: float = 30.0
    offboard_lost_s: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.altitude_hold, AltitudeHoldConfig):
            raise TypeError("RuntimeConfig.altitude_hold must be an AltitudeHoldConfig, got "
                            f"{type(self.altitude_hold).__name__}")
        for name in ("stall_window_s", "stall_progress_m", "recovery_s", "map_log_period_s",
                     "unreachable_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RuntimeConfig.{name} must be a number >= 0, got {v!r}")
        for name in ("goal_radius_m", "max_flight_s", "ready_timeout_s", "takeoff_timeout_s",
                     "loop_poll_s", "offboard_lost_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"RuntimeConfig.{name} must be a positive number, got {v!r}")


@dataclass
class FlightResult:
    """status: "goals_reached", "link_lost", "timeout", "unreachable", "offboard_lost",
    "disarmed" (a crash, a kill switch or a failsafe stopped the motors) or "interrupted"."""

    status: str
    goals_reached: int
    decisions: int
    interventions: dict[str, int]
    final_ne_m: tuple[float, float] | None
    setpoints_sent: int
    log_dir: Path | None = None
    events: list[str] = field(default_factory=list)


class GoalError(ValueError):
    """A goal the runtime refuses before flight (the message says which and why)."""


def _parse_goals(goals: Any) -> list[tuple[float, float]]:
    out = []
    for g in goals:
        try:
            n, e = (float(v) for v in g)
        except (TypeError, ValueError):
            raise ValueError(f"goal {g!r} is not a [north, east] pair of numbers (metres)") from None
        if not (math.isfinite(n) and math.isfinite(e)):
            raise ValueError(f"goal {g!r} must be finite")
        out.append((n, e))
    if not out:
        raise ValueError("no goals given: pass at least one [north, east] goal")
    return out


def feed_pipeline(estimator: Any, msg: Any, vehicle_time_s: float | None) -> RangeScan | None:
    """Route one decoded MAVLink message into the flight pipeline: LOCAL_POSITION_NED and
    ATTITUDE update ``estimator`` (their own time_boot_ms); an OBSTACLE_DISTANCE becomes the
    returned :class:`RangeScan`, stamped with the vehicle time it arrived at. Shared by the
    runtime and the in-the-loop training environment, so both see the same inputs."""
    name = msg.get_type()
    if name == "LOCAL_POSITION_NED":
        estimator.update_local_position(msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.vx, msg.vy)
    elif name == "ATTITUDE":
        estimator.update_attitude(msg.time_boot_ms / 1000.0, msg.yaw, msg.yawspeed)
    elif name == "OBSTACLE_DISTANCE" and vehicle_time_s is not None:
        return RangeScan.from_obstacle_distance(msg, vehicle_time_s)
    return None


def feed_tracker(tracker: Any, estimator: Any, scan: RangeScan) -> None:
    """Give a tracker of moving obstacles (:mod:`autonomy.perception`) a scan at the
    estimated pose of its time; nothing without a tracker, before the estimate is up or
    while it is unhealthy."""
    if tracker is None or not estimator.initialised or not estimator.health(scan.t_s).healthy:
        return
    est = estimator.predict_to(max(scan.t_s, estimator.time_s or scan.t_s))
    tracker.update(scan, (float(est.x[0]), float(est.x[1])), float(est.yaw_rad),
                   float(scan.t_s))


def shield_movers(tracker: Any, t_s: float, sigma_gain: float) -> MoverTracks | None:
    """What the shield predicts at vehicle time ``t_s``: the tracker's
    :func:`autonomy.perception.shield_tracks` predicted to then (None: no tracker or none)."""
    if tracker is None:
        return None
    from autonomy.perception import shield_tracks

    tracks = shield_tracks(tracker)
    if not tracks:
        return None
    return MoverTracks.from_tracks(tracks, tracker.predict, t_s, sigma_gain)


class StatusTextJoiner:
    """Whole STATUSTEXT texts from their chunks: MAVLink 2 splits a text over 50 characters
    into messages with the same nonzero ``id`` (``chunk_seq`` 0, 1, ...), the last one
    shorter than 50 characters (or empty); ``id`` 0 is a text in one message."""

    def __init__(self) -> None:
        self._pending: dict[int, str] = {}

    def add(self, msg: Any) -> str | None:
        """The whole text once ``msg`` completes it, else None (more chunks to come)."""
        chunk = str(getattr(msg, "text", "")).rstrip("\x00")
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            return chunk
        whole = self._pending.pop(text_id, "") + chunk
        if len(chunk) >= STATUSTEXT_CHUNK_CHARS and len(whole) < 10 * STATUSTEXT_CHUNK_CHARS:
            self._pending[text_id] = whole
            return None
        return whole


class PolicyRuntime:
    """Flies ``goals`` with ``policy`` through ``link``. Build, then ``await run()``."""

    def __init__(self, link: VehicleLink, policy: Policy, goals: Any, *,
                 shield: SafetyShield | None = None, config: RuntimeConfig | None = None,
                 estimator: VehicleEstimator | None = None,
                 log_dir: str | Path | None = None,
                 navigator: Navigator | None = None, recorder: Any = None,
                 tracker: Any = None) -> None:
        self.link = link
        # autonomy.perception.MovingObstacleTracker: fed every scan; the shield predicts its
        # moving tracks, the map leaves their scan elements out
        self.tracker = tracker
        self.recorder = recorder  # autonomy.recording.Recorder: hears every record, never waits
        self.navigator = navigator
        self._map_logged_s = -math.inf
        self.trajectory: list[tuple[float, float]] = []  # estimated [north, east] per decision
        self._unreachable_logged = False
        self._off_since_s: float | None = None
        self._offboard_seen = False
        self._in_failsafe = False
        self._hb_at_offboard: Any = None
        self._autopilot_texts: list[str] = []  # STATUSTEXT of severity WARNING or worse
        self._text_chunks = StatusTextJoiner()
        self.policy = policy
        self.goals = _parse_goals(goals)
        self.shield = shield if shield is not None else SafetyShield()
        self.config = config if config is not None else RuntimeConfig()
        self.estimator = estimator if estimator is not None else VehicleEstimator()
        self.altitude = AltitudeHold(self.config.altitude_hold)
        self.period_s = float(policy.spec.decision_period_s)
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"bundle decision period {self.period_s} s must be positive")
        # the braking shield predicts a setpoint held for the bundle's decision period
        self.shield.config = replace(self.shield.config, decision_period_s=self.period_s)
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self._log: TextIO | None = None
        self._scan: RangeScan | None = None
        self._goal_index = 0
        self.decisions = 0
        self._progress_ref: tuple[float, float] | None = None  # (t_s, distance_m)
        self._recover_until_s = -math.inf
        self._recovery_rng = np.random.default_rng(self.config.recovery_seed)
        self.stall_recoveries = 0
        self.events: list[str] = []
        self._queue: asyncio.Queue | None = None

    # ---------------------------------------------------------------- logging
    def _open_log(self) -> None:
        if self.log_dir is not None and self._log is None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self._log = (self.log_dir / FLIGHT_LOG).open("w")

    def _write(self, record: dict[str, Any]) -> None:
        if self._log is not None:
            self._log.write(json.dumps(record, default=_json_default) + "\n")
            self._log.flush()  # a crash or kill must not lose the flight log
        if self.recorder is not None:
            self.recorder.record(record)

    def event(self, text: str, **fields: Any) -> None:
        log.info("%s", text)
        self.events.append(text)
        self._write({"event": text, "t_s": self.link.vehicle_time_s,
                     "wall_s": time.time(), **fields})

    def close(self) -> None:
        if self._queue is not None:
            self.link.unsubscribe(self._queue)
            self._queue = None
        if self._log is not None:
            self._log.close()
            self._log = None

    # ---------------------------------------------------------------- telemetry
    def _ensure_queue(self) -> asyncio.Queue:
        if self._queue is None:
            self._queue = self.link.subscribe()
        return self._queue

    def feed(self, msg: Any) -> None:
        """Pass one decoded message to the estimator / range store; the autopilot's
        STATUSTEXT of severity WARNING or worse goes into the flight log as an event."""
        scan = feed_pipeline(self.estimator, msg, self.link.vehicle_time_s)
        if scan is not None:
            self._scan = scan
            self._track(scan)
        elif msg.get_type() == "STATUSTEXT" and int(getattr(msg, "severity", 7)) <= \
                MAV_SEVERITY_WARNING:
            text = self._text_chunks.add(msg)
            if text is not None:
                self._autopilot_texts.append(text)
                self.event(f"autopilot: {text}", source="autopilot",
                           severity=int(msg.severity))

    def _track(self, scan: RangeScan) -> None:
        feed_tracker(self.tracker, self.estimator, scan)

    def _movers(self, t: float) -> MoverTracks | None:
        return shield_movers(self.tracker, t, self.shield.config.sigma_gain)

    async def _drain(self, timeout_s: float) -> None:
        q = self._ensure_queue()
        if q.empty():
            # asyncio.timeout, not wait_for: on Python 3.11 wait_for swallows a cancellation
            # (Ctrl-C) that arrives as the message does, and telemetry arrives all the time.
            try:
                async with asyncio.timeout(timeout_s):
                    msg = await q.get()
            except TimeoutError:
                return
        else:
            msg = q.get_nowait()
        self.feed(msg)
        # Work through the backlog, yielding to the event loop between batches: messages
        # waiting in the socket or in MAVSDK's callback queue are then received (and their
        # arrival counted for link loss) before the caller reads telemetry_age_s. A runtime
        # that is busy, not a link that is silent. Bounded by timeout_s of wall time so that
        # decisions stay on time when messages come faster than they are processed.
        deadline = time.monotonic() + timeout_s
        while True:
            while not q.empty():
                self.feed(q.get_nowait())
            await asyncio.sleep(0)
            if q.empty() or time.monotonic() >= deadline:
                return

    # ---------------------------------------------------------------- phases
    async def wait_ready(self) -> None:
        """Wait (wall ``ready_timeout_s``) for a healthy estimate and a range scan."""
        deadline = time.monotonic() + self.config.ready_timeout_s
        while time.monotonic() < deadline:
            await self._drain(0.05)
            t = self.link.vehicle_time_s
            if t is not None and self.estimator.initialised and self._scan is not None:
                if self.estimator.health(t).healthy:
                    return
        t = self.link.vehicle_time_s
        reason = self.estimator.health(t).reason if t is not None else "no telemetry"
        raise LinkError(f"vehicle not ready after {self.config.ready_timeout_s} s: {reason}"
                        + ("" if self._scan is not None else "; no OBSTACLE_DISTANCE received"))

    async def takeoff(self) -> None:
        """Arm, take off to MIS_TAKEOFF_ALT and wait until 90 % of it is reached."""
        try:
            alt = await self.link.get_param("MIS_TAKEOFF_ALT")
        except LinkError:
            alt = 2.5
        await self.link.arm()
        self.event("armed")
        await self.link.takeoff()
        self.event("takeoff commanded", altitude_m=alt)
        deadline = time.monotonic() + self.config.takeoff_timeout_s
        while time.monotonic() < deadline:
            await self._drain(0.05)
            lp = self.link.latest("LOCAL_POSITION_NED")
            if lp is not None and -lp.z >= 0.9 * alt:
                self.event("takeoff altitude reached", altitude_m=-lp.z)
                return
        raise LinkError(f"takeoff did not reach {0.9 * alt:.2f} m within "
                        f"{self.config.takeoff_timeout_s} s")

    async def run(self, *, takeoff: bool = False, land_at_end: bool = False) -> FlightResult:
        """The whole flight: (arm + takeoff), offboard, goals, then hold (or land)."""
        self._open_log()
        self._ensure_queue()
        # what the link learns of the MAVLink system (a GCS, other components, a second
        # route, a second range source) goes into the flight log as it happens
        self.link.add_event_sink(lambda text: self.event(text, source="link"))
        try:
            if takeoff:
                await self.takeoff()
            await self.wait_ready()
            self._check_goals()
            self.link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
            await self.link.start_offboard()
            self._hb_at_offboard = self.link.latest("HEARTBEAT")  # older than the mode change
            z, _ = reported_z(self.link.latest("LOCAL_POSITION_NED"), None)
            self.altitude.set_reference(z)
            self.event("offboard started", goals_ne_m=[list(g) for g in self.goals],
                       hold_z_m=self.altitude.reference_z_m,
                       planner=self.navigator is not None)
            if self.navigator is not None:
                self.navigator.set_goal(self.goals[self._goal_index])
            status = await self.fly()
            if status == "link_lost":
                await self._failsafe()
            elif status not in ("offboard_lost", "disarmed"):
                # else the autopilot or the pilot has it, or nothing can move it
                await self._finish(land_at_end)
            return self._result(status)
        except asyncio.CancelledError:
            self.event("interrupted")
            raise
        finally:
            self.close()

    def _check_goals(self) -> None:
        """With a planner: map the scan seen before offboard and refuse a goal that lies in
        or against an obstacle it shows (GoalError), before the vehicle moves."""
        nav = self.navigator
        t = self.link.vehicle_time_s
        if nav is None or self._scan is None or t is None:
            return
        est = self.estimator.predict_to(max(t, self.estimator.time_s or t))
        sc = self._scan
        nav.set_goal(self.goals[0])
        nav.grid.update((float(est.x[0]), float(est.x[1])), est.yaw_rad, sc.distances_cm,
                        sc.increment_deg, sc.angle_offset_deg, sc.max_distance_cm)
        nav.costs.sync()
        for k, goal in enumerate(self.goals):
            why = nav.goal_problem(goal, self.config.goal_radius_m)
            if why is not None:
                self.event(f"goal {k} refused: {why}")
                raise GoalError(f"goal {k} {why}; choose a goal in free space")

    async def _finish(self, land: bool) -> None:
        self.link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        try:
            await self.link.stop_offboard()
            self.event("hold")
            if land:
                await self.link.land()
                self.event("land")
        except CommandError as exc:
            self.event(f"end of flight command failed: {exc}")

    async def _failsafe(self) -> None:
        """Link lost: zero setpoint, then Hold/Land, retried until answered or 10 s pass."""
        self.link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        action = self.shield.config.link_loss_action
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                await (self.link.land() if action == "land" else self.link.hold())
                self.event(f"link-loss failsafe: {action} accepted")
                return
            except CommandError as exc:
                self.event(f"link-loss failsafe: {action} not confirmed yet ({exc})")
        self.event(f"link-loss failsafe: {action} never confirmed; the autopilot's own "
                   "offboard-loss failsafe applies")

    async def fly(self) -> str:
        """Decision loop on the vehicle clock until goals done, link lost or timeout."""
        start_t = self.link.vehicle_time_s
        next_t: float | None = None
        me = asyncio.current_task()
        while True:
            await self._drain(self.config.loop_poll_s)
            if me is not None and me.cancelling():
                # a cancellation (Ctrl-C) that Python 3.11's wait_for swallowed when its
                # inner wait finished at the same moment: honour it here
                raise asyncio.CancelledError
            t = self.link.vehicle_time_s
            age = self.link.telemetry_age_s
            if age > self.shield.config.link_loss_timeout_s:
                self.decide(t if t is not None else 0.0)
                return "link_lost"
            if t is None:
                continue
            if start_t is None:
                start_t = t
            if t - start_t > self.config.max_flight_s:
                self.event("flight time limit reached")
                return "timeout"
            if next_t is None or t >= next_t - 1e-9:
                next_t = t + self.period_s if next_t is None or t - next_t > self.period_s \
                    else next_t + self.period_s
                if self.decide(t):
                    return "goals_reached"
                if self._disarmed():
                    return "disarmed"
                if self._left_offboard(t):
                    return "offboard_lost"
                nav = self.navigator
                if nav is not None and nav.unreachable_since_s is not None and \
                        t - nav.unreachable_since_s >= self.config.unreachable_timeout_s:
                    self.event(f"goal {self._goal_index} unreachable for "
                               f"{self.config.unreachable_timeout_s:g} s: giving up")
                    return "unreachable"

    def _disarmed(self) -> bool:
        """True (and logged) once a heartbeat newer than offboard's start shows the vehicle
        disarmed: a crash, a kill switch, a GCS or the autopilot's own failsafe stopped the
        motors, and no setpoint can move it any more."""
        hb = self.link.latest("HEARTBEAT")
        if hb is None or hb is self._hb_at_offboard or hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
            return False
        said = "; ".join(self._autopilot_texts[-2:]) or "no reason given"
        self.event(f"vehicle disarmed in flight (autopilot: {said}); the runtime stops: "
                   "check the vehicle before arming it again")
        return True

    def _left_offboard(self, t: float) -> bool:
        """True once the heartbeats since offboard started (the first one newer than the
        mode change's acknowledgement, or one showing offboard) have shown another mode
        outside a failsafe (system_status not CRITICAL, PX4-COMPAT: CRITICAL in failsafe)
        for ``offboard_lost_s`` of vehicle time (then logged as an event)."""
        mode = self.link.flight_mode
        if mode[0] == PX4_MODE_OFFBOARD[0]:
            self._off_since_s = None
            self._offboard_seen = True
            self._in_failsafe = False
            return False
        hb = self.link.latest("HEARTBEAT")
        if not self._offboard_seen and hb is self._hb_at_offboard:
            return False  # the heartbeat after the mode change is yet to come
        if hb is not None and hb.system_status == MAV_STATE_CRITICAL:
            # PX4's offboard-loss failsafe (the setpoints lapsed): the user's intention is
            # still Offboard and PX4 resumes it when setpoints flow again; keep them flowing
            self._off_since_s = None
            if not self._in_failsafe:
                self._in_failsafe = True
                self.event(f"offboard-loss failsafe: PX4 mode {px4_mode_name(mode)}; the "
                           "vehicle resumes offboard when the setpoints flow again",
                           mode=list(mode))
            return False
        if self._off_since_s is None:
            self._off_since_s = t
        if t - self._off_since_s < self.config.offboard_lost_s:
            return False
        self.event(f"vehicle left offboard: PX4 mode {px4_mode_name(mode)} (an RC or GCS mode "
                   "switch: the pilot has the vehicle); the runtime stops sending commands",
                   mode=list(mode))
        return True

    def decide(self, t: float) -> bool:
        """One decision at vehicle time ``t``; True when the last goal has been reached."""
        est_ok = self.estimator.initialised
        health = self.estimator.health(t) if est_ok else None
        healthy = bool(health and health.healthy)
        pos = yaw = vel = verr = sigma = yaw_rate = sigma_v = None
        record: dict[str, Any] = {"t_s": t, "wall_s": time.time(), "goal_index": self._goal_index}
        obs = None
        action = None
        fwd = right = rate = 0.0
        stochastic = False
        if est_ok:
            est = self.estimator.predict_to(max(t, self.estimator.time_s or t))
            pos, yaw = (float(est.x[0]), float(est.x[1])), est.yaw_rad
            vel = (float(est.x[2]), float(est.x[3]))
            sigma = float(est.sigma_position_m)
            sigma_v = est.sigma_velocity_m_s
            yaw_rate = est.yaw_rate_rad_s
            if est.velocity_error_ne_m_s is not None:
                verr = (float(est.velocity_error_ne_m_s[0]), float(est.velocity_error_ne_m_s[1]))
            self.trajectory.append(pos)
            record["estimate"] = {
                "north_m": pos[0], "east_m": pos[1], "v_north_m_s": float(est.x[2]),
                "v_east_m_s": float(est.x[3]), "yaw_rad": yaw,
                "yaw_rate_rad_s": est.yaw_rate_rad_s, "sigma_position_m": est.sigma_position_m,
                "sigma_velocity_m_s": est.sigma_velocity_m_s,
            }
            goal = self.goals[self._goal_index]
            dist = float(distance_to_goal_m(np.array(pos), np.array(goal))[0])
            record["goal_distance_m"] = dist
            if healthy and dist < self.config.goal_radius_m:
                self.event(f"goal {self._goal_index} reached", goal_ne_m=list(goal),
                           distance_m=dist)
                self._goal_index += 1
                if self._goal_index >= len(self.goals):
                    self.link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
                    return True
                goal = self.goals[self._goal_index]
                dist = float(distance_to_goal_m(np.array(pos), np.array(goal))[0])
                self._progress_ref = None
                if self.navigator is not None:
                    self.navigator.set_goal(goal)
                    self._unreachable_logged = False
            if healthy and self._scan is not None:
                sc = self._scan
                spec = self.policy.spec
                msg = self.link.latest("OBSTACLE_DISTANCE")
                min_cm = float(getattr(msg, "min_distance", 0)) if msg is not None else 0.0
                target = self._navigate(t, pos, yaw, sc, min_cm, record) \
                    if self.navigator is not None else goal
                # progress is the route's length with a planner (a detour is progress)
                route = record.get("planner", {}).get("route_m")
                stochastic = self._stalled(t, dist if route is None else route)
                if target is not None:
                    obs = build_observation(spec.observation, np.array(pos), yaw,
                                            np.array(target), sc.distances_cm, sc.increment_deg,
                                            sc.angle_offset_deg, min_cm, sc.max_distance_cm,
                                            vel_ne_m_s=np.array(vel))[0]
                    action = int(self.policy.act(obs, deterministic=not stochastic,
                                                 rng=self._recovery_rng))
                    fwd, right, rate = spec.actions.to_frd(action)
        movers = self._movers(t) if healthy else None
        if movers is not None:
            record["tracks"] = [{"north_m": float(p[0]), "east_m": float(p[1]),
                                 "v_north_m_s": float(v[0]), "v_east_m_s": float(v[1]),
                                 "radius_m": float(r)}
                                for p, v, r in zip(movers.pos_ne_m, movers.vel_ne_m_s,
                                                   movers.radius_m, strict=True)]
        situation = SafetyInput(
            t_s=t, telemetry_age_s=self.link.telemetry_age_s, estimator_healthy=healthy,
            pos_ne_m=pos, yaw_rad=yaw, scan=self._scan,
            estimator_reason=health.reason if health is not None else "not initialised",
            vel_ne_m_s=vel, velocity_error_ne_m_s=verr,
            sigma_position_m=sigma, yaw_rate_rad_s=yaw_rate, sigma_velocity_m_s=sigma_v,
            movers=movers)
        decision = self.shield.filter(fwd, rate, situation, right_m_s=right)
        send_fwd, send_right = self.shield.compensated(decision, situation)
        down = self.altitude.down_m_s(*reported_z(self.link.latest("LOCAL_POSITION_NED"),
                                                  self.link.vehicle_time_s)) \
            if decision.action in ("fly", "hold") else 0.0
        self.link.set_velocity_body(send_fwd, send_right, down, decision.yaw_rate_rad_s)
        record["sent_m_s"] = [send_fwd, send_right]
        record["down_m_s"] = down
        if self._scan is not None:
            sc = self._scan
            record["scan"] = {"t_s": sc.t_s, "increment_deg": sc.increment_deg,
                              "angle_offset_deg": sc.angle_offset_deg,
                              "max_distance_cm": sc.max_distance_cm,
                              "distances_cm": np.asarray(sc.distances_cm).tolist()}
        self.decisions += 1
        record.update({
            "observation": None if obs is None else [float(v) for v in obs],
            "action": action, "policy_setpoint": [fwd, rate, right],
            "setpoint": [decision.forward_m_s, decision.yaw_rate_rad_s],
            "right_m_s": decision.right_m_s,
            "safety_action": decision.action,
            "interventions": list(decision.interventions)
            + (["stall_recovery"] if obs is not None and stochastic else []),
            "reasons": list(decision.reasons),
        })
        self._write(record)
        nav = self.navigator
        if nav is not None and self.recorder is not None and self.recorder.wants_map(t):
            g = nav.grid  # after the setpoint went out: the copy never delays it
            self.recorder.map_state(t, g.log_odds, g.origin_ne_m, g.res, g.config.free_below,
                                    g.config.occupied_above)
        return False

    def _navigate(self, t: float, pos: tuple[float, float], yaw: float, sc: RangeScan,
                  min_cm: float, record: dict[str, Any]) -> tuple[float, float] | None:
        """Map the scan, plan, and return the subgoal (None: no route, hold)."""
        nav = self.navigator
        assert nav is not None
        movers = None if self.tracker is None else self.tracker.mover_elements(sc, pos, yaw)
        d = nav.update(t, pos, yaw, sc.distances_cm, sc.increment_deg, sc.angle_offset_deg,
                       sc.max_distance_cm, min_cm, movers=movers)
        rec: dict[str, Any] = {"status": d.status, "subgoal_ne_m": d.subgoal_ne_m,
                               "route_m": d.route_m, "replanned": d.replanned}
        if d.replanned and nav.path_ne_m is not None:
            rec["path_ne_m"] = nav.path_points()
        if d.stalled:
            self.event("planner: stalled, blocked the cells ahead and replanned",
                       goal_index=self._goal_index)
        record["planner"] = rec
        if t - self._map_logged_s >= self.config.map_log_period_s:
            self._map_logged_s = t
            self._write({"event": "planner map", "t_s": t, "map": nav.snapshot()})
        if d.subgoal_ne_m is None:
            if not self._unreachable_logged:
                self._unreachable_logged = True
                self.event(f"goal {self._goal_index} unreachable: {d.reason}; holding",
                           goal_ne_m=list(self.goals[self._goal_index]))
            return None
        if self._unreachable_logged:
            self._unreachable_logged = False
            self.event(f"goal {self._goal_index}: route found again")
        return d.subgoal_ne_m

    def _stalled(self, t: float, dist: float) -> bool:
        """True while a stall recovery runs (see RuntimeConfig); starts one when due."""
        cfg = self.config
        if cfg.stall_window_s <= 0:
            return False
        if t < self._recover_until_s:
            return True
        ref = self._progress_ref
        if ref is None or dist <= ref[1] - cfg.stall_progress_m:
            self._progress_ref = (t, dist)
            return False
        if t - ref[0] >= cfg.stall_window_s:
            self.stall_recoveries += 1
            self._recover_until_s = t + cfg.recovery_s
            self._progress_ref = (t + cfg.recovery_s, dist)
            self.event("stall recovery", distance_m=dist, until_s=self._recover_until_s)
            return True
        return False

    def _result(self, status: str) -> FlightResult:
        final = None
        if self.estimator.initialised:
            x = self.estimator.state.x
            final = (float(x[0]), float(x[1]))
        interventions = dict(self.shield.counts)
        if self.stall_recoveries:
            interventions["stall_recovery"] = self.stall_recoveries
        return FlightResult(status, self._goal_index, self.decisions, interventions,
                            final, self.link.setpoints_sent, self.log_dir, list(self.events))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")

