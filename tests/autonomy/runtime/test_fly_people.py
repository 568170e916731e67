"""`uavnav fly holonomic` with people over real UDP against `uavnav sim` (subprocess): the
runtime's tracker (``--track-people``, on by default) sees a walker in OBSTACLE_DISTANCE,
and the shield yields to it or steps aside; without the tracker the walker walks into a
vehicle that holds still; a flight through a door makes no person intervention, and no
track stays on the door's wall.

The hall: 20 m (north) x 10 m (east), empty; a walker walks its centre line (east 5 m)
from north 19 m to north 1 m and back at 1.3 m/s, from ``start_time_s`` on.

Timing. The walkers walk on the vehicle's clock from its boot. Offboard starts about 3 s
after boot when the runtime connects as the simulator boots (a test process that has loaded
torch already), about 9 s when it loads the policy first, later on a loaded machine. The
walkers set off at 8 s (flying) and 10 s (holding), so that the walker is 14-17 m from the
vehicle when they both are under way, and still more than 6 m away if offboard starts as
late as 16 s: the tracker confirms it (a track needs three scans and a speed clear of its
sigma) before the shield needs it.

Speed factors: 5 (``running_sim``'s) for the holding vehicle, 2.5 for the flying ones (see
the tests): at 5 the runtime with the tracker falls behind the vehicle clock.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from autonomy import fly_cli
from autonomy.runtime import FLIGHT_LOG
from simvehicle.world import Scenario
from simvehicle.world.door import DOOR_CENTRE_E_M, DOOR_WALL_N_M
from simvehicle.world.people import Person
from tests.autonomy.runtime.conftest import running_sim

pytestmark = pytest.mark.timeout(120)

HALL_N_M, HALL_E_M = 20.0, 10.0
LINE_E_M = 5.0  # the walker's line and the vehicle's
WALKER_SPEED_M_S = 1.3
PERSON_INTERVENTIONS = ("person_slow", "person_stop", "person_evade")


def _hall(tmp_path: Path, start_time_s: float, points_ne: tuple) -> str:
    walker = Person(((19.0, LINE_E_M), (1.0, LINE_E_M)), speed_m_s=WALKER_SPEED_M_S,
                    start_time_s=start_time_s)
    sc = Scenario(name="people-hall", size_n_m=HALL_N_M, size_e_m=HALL_E_M,
                  points_ne=points_ne, people=(walker,))
    path = tmp_path / "people-hall.toml"
    path.write_text(sc.to_toml())
    return str(path)


def _fly(scenario: str, start_ne: tuple[float, float], goal_ne: tuple[float, float],
         log: Path, *extra: str, speed_factor: float | None = None) -> tuple[int, list[dict]]:
    """One flight of the holonomic bundle (tracker as ``extra`` says; MCAP off) against the
    simulator at ``running_sim``'s speed factor 5, or ``speed_factor``; returns the exit code
    and the flight log's records."""
    sim_args = () if speed_factor is None else ("--speed-factor", f"{speed_factor:g}")
    with running_sim(scenario, f"{start_ne[0]},{start_ne[1]},0", extra_args=sim_args) as sim:
        rc = fly_cli.main(["holonomic", "--connect", sim.url, "--goal",
                           f"{goal_ne[0]},{goal_ne[1]}", "--takeoff", "--log", str(log),
                           "--mcap", "off", *extra])
    return rc, [json.loads(line) for line in (log / FLIGHT_LOG).read_text().splitlines()]


def _events(records: list[dict]) -> list[str]:
    return [r["event"] for r in records if "event" in r]


def _decisions(records: list[dict]) -> list[dict]:
    return [r for r in records if "event" not in r and "estimate" in r]


def _person_hits(records: list[dict]) -> list[str]:
    return [e for e in _events(records) if e.startswith("autopilot: Person hit")]


def _person_interventions(decisions: list[dict]) -> list[str]:
    return [i for r in decisions for i in r["interventions"] if i in PERSON_INTERVENTIONS]


def _tracked_walker(decisions: list[dict]) -> list[dict]:
    """The decisions whose tracks hold the walker: a track on its line (within 0.5 m)
    walking along it at its speed (within 0.5 m/s)."""
    out = []
    for r in decisions:
        for tr in r.get("tracks", []):
            if abs(tr["east_m"] - LINE_E_M) < 0.5 and abs(tr["v_east_m_s"]) < 0.5 and \
                    abs(abs(tr["v_north_m_s"]) - WALKER_SPEED_M_S) < 0.5:
                out.append(r)
                break
    return out


def _walker_gap_m(decision: dict) -> float:
    """Distance (m) from the vehicle's estimate to the nearest track of the walker."""
    est = decision["estimate"]
    return min(float(np.hypot(tr["north_m"] - est["north_m"], tr["east_m"] - est["east_m"]))
               for tr in decision["tracks"] if abs(tr["east_m"] - LINE_E_M) < 0.5)


def _longest_run(decisions: list[dict], pred) -> int:
    """The most consecutive decisions for which ``pred`` holds."""
    best = run = 0
    for r in decisions:
        run = run + 1 if pred(r) else 0
        best = max(best, run)
    return best


# -- a vehicle holding still, a walker walking straight at it ------------------------------

HOLD_START = (5.0, 5.0)
# against the geofence (north 12 m), with a goal radius of 0.25 m: the planner has no
# route to it ("goal 0 unreachable: ... within the vehicle radius of mapped obstacles") and
# the runtime holds the vehicle where offboard started, the shield still in charge of its
# setpoint (with the default 1 m radius the goal is reachable from north 10.9 m)
HOLD_GOAL = (11.9, 5.0)
HOLD_FLAGS = ("--geofence", "0,12,0,10", "--goal-radius", "0.25", "--max-flight", "20")


@pytest.mark.parametrize("track", ["on", "off"])
def test_a_walker_walking_at_a_holding_vehicle_is_evaded_only_when_tracked(tmp_path, track):
    # the walker sets off from north 19 m at 10 s: 14 m from the vehicle, it reaches it
    # about 11 s later; with the tracker the vehicle steps aside, without it the braking
    # shield sees an obstacle that stands still and only backs away at 0.5 m/s inside 0.7 m
    scenario = _hall(tmp_path, 10.0, (HOLD_START, (16.0, LINE_E_M)))
    rc, records = _fly(scenario, HOLD_START, HOLD_GOAL, tmp_path / "log", *HOLD_FLAGS,
                       "--track-people", track)
    events = _events(records)
    decisions = _decisions(records)
    assert any(e.startswith("goal 0 unreachable") for e in events), events[:8]
    assert rc == 1  # the goal is never reached: the flight ends at --max-flight or a crash
    crashed = any(e.startswith("vehicle disarmed in flight") for e in events)  # SIM_COLLIDE 1
    if track == "off":
        # the walker hit it: a crash more than 3 m from every wall, nothing else near. (The
        # simulator's "Person hit" STATUSTEXT is in the log when it arrived before the
        # runtime saw the disarmed heartbeat and stopped; not always)
        assert crashed, events
        last = decisions[-1]["estimate"]
        assert min(last["north_m"], HALL_N_M - last["north_m"], last["east_m"],
                   HALL_E_M - last["east_m"]) > 3.0, last
        assert not any("tracks" in r for r in decisions)
        return
    assert not crashed and not _person_hits(records), events
    assert "flight time limit reached" in events
    # the walker was tracked, and from afar: more than 4 m off when first in a record
    seen = _tracked_walker(decisions)
    assert seen, [r.get("tracks") for r in decisions]
    assert _walker_gap_m(seen[0]) > 4.0, seen[0]["tracks"]
    assert _person_interventions(decisions), [r["interventions"] for r in decisions]
    # the vehicle got out of the walker's line: more than 0.55 m (vehicle radius 0.3 m +
    # person radius 0.25 m) off it
    track_ne = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]]
                         for r in decisions])
    assert np.abs(track_ne[:, 1] - LINE_E_M).max() > 0.55


# -- a flying vehicle, a walker walking head-on at it --------------------------------------


def test_a_flying_vehicle_tracks_a_walker_head_on_and_reaches_its_goal_untouched(tmp_path):
    # 16 m up the hall's centre line towards a walker coming down it; they meet near the
    # middle. The tracker follows the walker from a flying, turning vehicle; the shield
    # yields or steps aside in most flights (person_evade / person_stop), while in some the
    # policy flies round the walker, which it sees as an obstacle ahead, before the shield
    # has to act. For the same reason a hit is not certain without the tracker here: the
    # holding case above is the one that fails without it. Speed factor 2.5, not 5: with a
    # second core busy (a loaded machine), at 5 the runtime's setpoints reach the vehicle
    # late in its time, and in 1 of 7 such flights the vehicle, still flying north at 1.2 m/s
    # a second after its first person_evade, met the walker
    start, goal = (2.0, LINE_E_M), (18.0, LINE_E_M)
    scenario = _hall(tmp_path, 8.0, (start, goal))
    rc, records = _fly(scenario, start, goal, tmp_path / "log", "--max-flight", "60",
                       speed_factor=2.5)
    events = _events(records)
    assert rc == 0, events[-8:]
    assert not _person_hits(records), events
    decisions = _decisions(records)
    seen = _tracked_walker(decisions)
    assert len(seen) >= 4, [r.get("tracks") for r in decisions]  # 2 s of it, at least
    assert _walker_gap_m(seen[0]) > 4.0, seen[0]["tracks"]


# -- a door without people: no track on its jambs ------------------------------------------

DOOR_START, DOOR_GOAL = (3.0, 4.0), (12.0, 8.0)


def test_a_flight_through_a_door_makes_no_person_intervention_and_leaves_no_track(tmp_path):
    # door:1 as in test_fly_holonomic: a wall across at north 7.5 m with a 1.0 m door; the
    # vehicle turns and slides past the jambs at a few decimetres, the tracker on (default).
    # Speed factor 2.5, not 5: at 5 the runtime with the tracker (an update per scan, ~2 ms
    # here, 50 scans a wall second) falls behind the vehicle clock, decisions come up to
    # 0.3 s of vehicle time late, and the vehicle touched a jamb in 5 of 14 flights (0 of 10
    # without the tracker); at 2.5 in 1 of 33 (none late; 0 of 6 without the tracker)
    rc, records = _fly("door:1", DOOR_START, DOOR_GOAL, tmp_path / "log", "--max-flight", "300",
                       speed_factor=2.5)
    events = _events(records)
    assert rc == 0, events[-8:]
    assert "goal 0 reached" in events
    decisions = _decisions(records)
    track = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]] for r in decisions])
    crossing = track[np.argmax(track[:, 0] > DOOR_WALL_N_M)]
    assert abs(crossing[1] - DOOR_CENTRE_E_M) < 0.5  # it did fly through the door
    assert not _person_interventions(decisions), [r["interventions"] for r in decisions]
    assert not _person_hits(records)
    # no track stays on the wall or a jamb. Known limit (autonomy/perception/tracker.py:
    # 36 sectors, a turning vehicle): the ray that sees the wall beside the east jamb end-on
    # slides along it, and in about 1 flight in 4 that is a moving track (north 7.5 m, east
    # 6.9 m, 1.2-1.7 m/s east) for one decision; it never lasted longer, nor made the shield act
    with_tracks = [(r["t_s"], r["tracks"]) for r in decisions if r.get("tracks")]
    assert _longest_run(decisions, lambda r: bool(r.get("tracks"))) <= 2, with_tracks

