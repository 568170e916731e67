"""Simulation control over the vehicle's own MAVLink link: MAV_CMD_USER_1 .. USER_5.

For episode resets in the training loop. Refused with MAV_RESULT_UNSUPPORTED unless the
autopilot runs with ``sim_control=True`` (``uavnav sim --sim-control``). Send them
as COMMAND_LONG (over COMMAND_INT param5/param6 would be x / 1e7, y / 1e7 as in PX4).
NaN means "not given" for every optional param. Layout (docs/mavlink.md has the table):

USER_1 (31010) place the vehicle: p1 north (m), p2 east (m), p3 yaw (rad, NaN keeps it),
    p4 0 = landed and disarmed / 1 = hovering (armed, Hold, or Offboard if the offboard
    signal is present), p5 hover altitude above the floor (m, NaN: the scenario's).
    DENIED (with a STATUSTEXT) if the point is outside the room or closer to a wall or
    obstacle than the vehicle radius. Clears crash contact, failsafes and termination.
USER_2 (31011) pick scenario and start/goal: p1 scenario (NaN keep; 0.. built-in index in
    BUILTIN_NAMES order: 0 empty-room, 1 paper-room, 2 pillar-forest, 3 cross-wall, 4 l-walls,
    5 hall, 6 open; -1 procedural room with seed p2; -2 procedural building with seed p2;
    -3 the door room with a door p2 m wide),
    p3 start point index (NaN: do not move), p4 goal point index (NaN: no goal),
    p5 0 landed / 1 hovering at the start, p6 yaw at the start (rad, NaN: face the goal,
    or 0 without one). ack.result_param2 = the scenario's number of candidate points.
    DENIED for a bad index; TEMPORARILY_REJECTED when changing the room under a flying
    vehicle without giving a start point.
USER_3 (31012) report: NAMED_VALUE_INT "crash_cnt", NAMED_VALUE_FLOAT "goal_n" / "goal_e"
    (NaN without a goal) to the sender, then the ack with result_param2 = crash count.
USER_4 (31013) goal marker / counters: p1 1 = reset the crash counter, p2 goal north and
    p3 goal east (m, both given: set the goal marker). result_param2 = crash count.
USER_5 (31014) freeze: p1 1 = freeze the vehicle where it is (its clock stops: physics,
    failsafe timers and timestamped telemetry; HEARTBEAT goes on), 0 = resume.
    result_param2 = 1 while frozen.
    Lockstep: p1 0 with p2 = T > 0 resumes for T simulated seconds, after which the vehicle
    freezes by itself (however late the next command comes); result_param2 = the simulated
    time it freezes at, in ms (time_boot_ms, on the 4 ms estimator grid), and the run ends with
    one frame of the pose and range streams stamped with it. p2 0 or NaN: resume until told
    otherwise.
    p3 = a step number >= 1 (0/NaN: none): a copy with the same number as the last run (a
    resend after a lost or late ack) is answered with that run's end and runs nothing; a
    placement (USER_1/USER_2) forgets the number. DENIED for T < 0 or above MAX_RUN_S.
"""

from __future__ import annotations

import math
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.commands import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    Command,
    Outcome,
)
from simvehicle.world.building import BuildingConfig, generate_building
from simvehicle.world.procedural import ProceduralConfig, generate_room
from simvehicle.world.scenario import BUILTIN_NAMES, Scenario, ScenarioError, load_scenario

USER_PLACE = mavlink2.MAV_CMD_USER_1
USER_SCENARIO = mavlink2.MAV_CMD_USER_2
USER_REPORT = mavlink2.MAV_CMD_USER_3
USER_GOAL = mavlink2.MAV_CMD_USER_4
USER_FREEZE = mavlink2.MAV_CMD_USER_5
SIM_COMMANDS = frozenset({USER_PLACE, USER_SCENARIO, USER_REPORT, USER_GOAL, USER_FREEZE})
MAX_HOVER_ALT_M = 50.0
MAX_RUN_S = 3600.0


class SimTarget(Protocol):
    """What sim control needs from the autopilot core."""

    scenario: Scenario
    goal_ne_m: tuple[float, float] | None
    frozen: bool

    @property
    def crash_count(self) -> int: ...
    @property
    def in_air(self) -> bool: ...

    def place(self, north_m: float, east_m: float, yaw_rad: float | None, hovering: bool,
              altitude_m: float | None, now_s: float) -> str: ...
    def set_scenario(self, scenario: Scenario, now_s: float) -> None: ...
    def reset_crash_count(self) -> None: ...
    def sim_text(self, text: str) -> None: ...
    def report_messages(self, now_s: float) -> list: ...
    def run_for(self, duration_s: float, now_s: float, step_id: float | None = None) -> float: ...


def _given(v: float) -> bool:
    return math.isfinite(v)


def handle_sim_command(cmd: Command, sim: SimTarget, enabled: bool, now_s: float) -> Outcome:
    """Execute a MAV_CMD_USER_1..5 (see module doc)."""
    if not enabled:
        return Outcome(UNSUPPORTED)
    if cmd.command == USER_PLACE:
        return _place(cmd, sim, now_s)
    if cmd.command == USER_SCENARIO:
        return _scenario(cmd, sim, now_s)
    if cmd.command == USER_REPORT:
        return Outcome(ACCEPTED, sim.crash_count, tuple(sim.report_messages(now_s)))
    if cmd.command == USER_GOAL:
        if cmd.p_int(1) == 1:
            sim.reset_crash_count()
        if _given(cmd.p(2)) and _given(cmd.p(3)):
            sim.goal_ne_m = (cmd.p(2), cmd.p(3))
        return Outcome(ACCEPTED, sim.crash_count)
    if cmd.command == USER_FREEZE:
        freeze, run_s = cmd.p_int(1) == 1, cmd.p(2)
        if not freeze and _given(run_s) and run_s != 0.0:
            if not 0.0 < run_s <= MAX_RUN_S:
                sim.sim_text(f"Sim control: run for {run_s:g} s is outside (0, {MAX_RUN_S:g}] s")
                return Outcome(DENIED)
            step_id = cmd.p(3) if _given(cmd.p(3)) and cmd.p(3) != 0.0 else None
            return Outcome(ACCEPTED, int(round(sim.run_for(run_s, now_s, step_id) * 1000.0)))
        sim.frozen = freeze
        return Outcome(ACCEPTED, int(sim.frozen))
    return Outcome(UNSUPPORTED)


def _place(cmd: Command, sim: SimTarget, now_s: float) -> Outcome:
    n, e = cmd.p(1), cmd.p(2)
    if not (_given(n) and _given(e)):
        sim.sim_text("Sim control: place needs param1 north and param2 east (m)")
        return Outcome(DENIED)
    yaw = cmd.p(3) if _given(cmd.p(3)) else None
    alt = cmd.p(5) if _given(cmd.p(5)) and cmd.p(5) > 0 else None
    if alt is not None and alt > MAX_HOVER_ALT_M:
        sim.sim_text(f"Sim control: hover altitude {alt:g} m above {MAX_HOVER_ALT_M:g} m")
        return Outcome(DENIED)
    problem = sim.place(n, e, yaw, cmd.p_int(4) == 1, alt, now_s)
    if problem:
        sim.sim_text(f"Sim control: place denied: {problem}")
        return Outcome(DENIED)
    return Outcome(ACCEPTED)


def _pick_scenario(cmd: Command, current: Scenario) -> Scenario | str:
    if not _given(cmd.p(1)):
        return current
    which = cmd.p_int(1)
    if which == -1:
        if not _given(cmd.p(2)) or not 0 <= cmd.p(2) < 2**32:
            return "procedural room (param1 -1) needs a seed 0..2^32-1 in param2"
        try:
            return generate_room(ProceduralConfig(), seed=cmd.p_int(2))
        except ScenarioError as exc:
            return f"procedural room {cmd.p_int(2)} failed: {exc}"
    if which == -2:
        if not _given(cmd.p(2)) or not 0 <= cmd.p(2) < 2**32:
            return "procedural building (param1 -2) needs a seed 0..2^32-1 in param2"
        try:
            return generate_building(cmd.p_int(2), BuildingConfig())
        except ScenarioError as exc:
            return f"procedural building {cmd.p_int(2)} failed: {exc}"
    if which == -3:
        from simvehicle.world.door import door_scenario

        try:
            return door_scenario(cmd.p(2))
        except ScenarioError as exc:
            return f"door room (param1 -3, width m in param2) failed: {exc}"
    if 0 <= which < len(BUILTIN_NAMES):
        return load_scenario(BUILTIN_NAMES[which])
    return (f"scenario index {which} unknown: 0..{len(BUILTIN_NAMES) - 1} "
            f"({', '.join(BUILTIN_NAMES)}), -1 (procedural), -2 (building) or -3 (door)")


def _scenario(cmd: Command, sim: SimTarget, now_s: float) -> Outcome:
    picked = _pick_scenario(cmd, sim.scenario)
    if isinstance(picked, str):
        sim.sim_text(f"Sim control: {picked}")
        return Outcome(DENIED)
    points = picked.points_ne_m
    count = len(points)
    start = cmd.p_int(3, -1) if _given(cmd.p(3)) else None
    goal = cmd.p_int(4, -1) if _given(cmd.p(4)) else None
    for label, idx in (("start", start), ("goal", goal)):
        if idx is not None and not 0 <= idx < count:
            sim.sim_text(f"Sim control: {label} index {idx} outside 0..{count - 1}")
            return Outcome(DENIED, count)
    if picked is not sim.scenario and start is None and sim.in_air:
        sim.sim_text("Sim control: give a start point (param3) to change the room in flight")
        return Outcome(TEMPORARILY_REJECTED, count)
    if picked is not sim.scenario:
        sim.set_scenario(picked, now_s)
    sim.goal_ne_m = None if goal is None else (float(points[goal][0]), float(points[goal][1]))
    if start is not None:
        sn, se = float(points[start][0]), float(points[start][1])
        if _given(cmd.p(6)):
            yaw = cmd.p(6)
        elif sim.goal_ne_m is not None:
            yaw = math.atan2(sim.goal_ne_m[1] - se, sim.goal_ne_m[0] - sn)
        else:
            yaw = 0.0
        problem = sim.place(sn, se, yaw, cmd.p_int(5) == 1, None, now_s)
        if problem:
            sim.sim_text(f"Sim control: place denied: {problem}")
            return Outcome(DENIED, count)
    return Outcome(ACCEPTED, count)
