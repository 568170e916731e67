"""`uavnav fly holonomic` over real UDP against `uavnav sim` (subprocess): the same runtime
loop flies the multicopter's table (sideways, backwards, fast turns) as the paper's.

door:1: a wall across a 15 x 12 m room at north 7.5 m with one 1.0 m door at east 5.5-6.5
m. From (3, 4) the goal (12, 8) lies behind it; the vehicle must go through the door, which
the shield's former fixed 0.5 m centre distance made impassable (with the runtime's estimate,
docs/runtime.md: up to 1.03 m/s centred).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from autonomy import fly_cli
from autonomy.runtime import FLIGHT_LOG
from simvehicle.world.door import DOOR_CENTRE_E_M, DOOR_WALL_N_M
from tests.autonomy.runtime.conftest import running_sim

pytestmark = pytest.mark.timeout(180)

START, GOAL = (3.0, 4.0), (12.0, 8.0)


def test_the_holonomic_bundle_flies_through_a_1_m_door(tmp_path):
    log = tmp_path / "log"
    with running_sim("door:1", f"{START[0]},{START[1]},0") as sim:
        # the controller's door flight at 5x: the people tracker's cost per scan (about
        # 2 ms, 50 scans per wall second) made decisions late on 2 cores; the door with
        # the tracker is flown at 2.5x in test_fly_people.py
        rc = fly_cli.main(["holonomic", "--connect", sim.url, "--goal", f"{GOAL[0]},{GOAL[1]}",
                           "--takeoff", "--max-flight", "300", "--log", str(log),
                           "--track-people", "off"])
    records = [json.loads(line) for line in (log / FLIGHT_LOG).read_text().splitlines()]
    assert rc == 0, [r["event"] for r in records if "event" in r][-8:]
    decisions = [r for r in records if "event" not in r and "estimate" in r]
    track = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]] for r in decisions])
    crossing = track[np.argmax(track[:, 0] > DOOR_WALL_N_M)]
    assert abs(crossing[1] - DOOR_CENTRE_E_M) < 0.5  # through the door, not the wall
    # the policy asked for sideways motion: the table is not the paper's forward-only one
    asked = np.array([r["policy_setpoint"] for r in decisions if r.get("action") is not None])
    assert np.abs(asked[:, 2]).max() >= 0.5
    texts = [r for r in records if "Crash" in json.dumps(r)]
    assert not texts
