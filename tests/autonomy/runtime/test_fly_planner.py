"""`uavnav fly` with the navigation layer, over real UDP against `uavnav sim` (subprocess).

cross-wall: a wall across the room at north 15 m with one 2 m door at east 22-24 m. The
goal (25, 5) is behind the wall from the start (5, 5) and the door is 17 m off the straight
line: the bundled policy alone hovers and turns in front of the wall, with the planner it
flies through the door.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pytest

from autonomy import fly_cli
from autonomy.navigation import decode_map
from autonomy.runtime import FLIGHT_LOG
from tests.autonomy.runtime.conftest import SimProcess, running_sim

pytestmark = pytest.mark.timeout(150)

START, GOAL = (5.0, 5.0), (25.0, 5.0)


@pytest.fixture()
def door_sim() -> Iterator[SimProcess]:
    with running_sim("cross-wall", f"{START[0]},{START[1]},0") as sim:
        yield sim


def _fly(url: str, tmp_path, planner: str, max_flight_s: float) -> tuple[int, list[dict]]:
    log = tmp_path / f"log-{planner}"
    rc = fly_cli.main(["default", "--connect", url, "--goal", f"{GOAL[0]},{GOAL[1]}",
                       "--takeoff", "--max-flight", str(max_flight_s), "--log", str(log),
                       "--planner", planner, "--png", str(tmp_path / f"{planner}.png")])
    return rc, [json.loads(line) for line in (log / FLIGHT_LOG).read_text().splitlines()]


def test_the_planner_takes_the_policy_through_the_door(door_sim, tmp_path):
    rc, records = _fly(door_sim.url, tmp_path, "on", 150.0)
    assert rc == 0, [r["event"] for r in records if "event" in r][-8:]
    decisions = [r for r in records if "event" not in r and "estimate" in r]
    track = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]] for r in decisions])
    crossing = track[np.argmax(track[:, 0] > 15.0)]
    assert 21.0 < crossing[1] < 25.0  # through the door, not through the wall
    # the planner's state is in the log: subgoals, paths on replans, map snapshots
    planned = [r["planner"] for r in decisions if "planner" in r]
    assert planned and all(p["status"] in ("path", "direct") for p in planned)
    assert any(p.get("path_ne_m") for p in planned)
    maps = [r["map"] for r in records if r.get("event") == "planner map"]
    assert maps
    state = decode_map(maps[-1])
    assert (state == 1).sum() > 100 and (state == 0).sum() > 1000  # walls and free space
    assert (tmp_path / "on.png").stat().st_size > 10_000


def test_the_policy_alone_does_not_find_the_door(door_sim, tmp_path):
    rc, records = _fly(door_sim.url, tmp_path, "off", 60.0)
    assert rc == 1  # timeout
    decisions = [r for r in records if "event" not in r and "estimate" in r]
    track = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]] for r in decisions])
    assert track[:, 0].max() < 15.0  # never got past the wall
    assert not any("planner" in r for r in decisions)


def test_goals_outside_or_inside_obstacles_of_the_floor_plan_are_refused(capsys):
    from training.cli import main

    rc = main(["fly", "default", "--floor-plan", "paper-room", "--goal", "15,15",
               "--goal", "40,3", "--goal", "3,3", "--connect", "udpin://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "goal 0 (15, 15) m lies inside an obstacle of the floor plan 'paper-room'" in err
    assert "goal 1 (40, 3) m lies outside the floor plan 'paper-room'" in err
    assert "goal 2" not in err  # (3, 3) is free
    rc = main(["fly", "default", "--floor-plan", "no-such-room", "--goal", "1,1"])
    assert rc == 2 and "no-such-room" in capsys.readouterr().err


def test_a_goal_outside_the_geofence_is_refused_before_connecting(capsys):
    rc = fly_cli.main(["default", "--geofence", "0,30,0,30", "--goal", "5,5", "--goal", "31,2",
                       "--connect", "udpin://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert rc == 2 and "goal 1 (31, 2) m lies outside the geofence" in err
