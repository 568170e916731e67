"""People in the fast environment: walkers in the scan, collisions counted apart, eval."""

from __future__ import annotations

import json

import numpy as np

from simvehicle.world import Scenario
from simvehicle.world.people import Person
from training.cli import main
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim

HOVER = 12  # the paper table's 0 m/s, yaw rate 0 (autonomy.actions)


def _sim(config: NavEnvConfig, n: int, seed: int = 0) -> BatchedNavSim:
    sim = BatchedNavSim(config, n)
    sim.seed(seed)
    sim.reset_slots(np.arange(n))
    sim.observe()
    return sim


def test_no_people_no_crowd_and_the_same_episodes():
    a = _sim(NavEnvConfig(scenario="paper-room"), 8)
    assert a.crowd is None
    b = _sim(NavEnvConfig(scenario="paper-room", people_per_400m2=0.0), 8)
    for _ in range(20):
        oa, ob = a.step(np.full(8, 2)), b.step(np.full(8, 2))
        np.testing.assert_array_equal(oa.obs, ob.obs)
        assert oa.collision_by_person is None


def test_walkers_show_in_the_scan_and_walk_into_a_hovering_vehicle(tmp_path):
    # a walker walks east along the vehicle's row, straight at it
    sc = Scenario(name="row", size_n_m=10.0, size_e_m=20.0,
                  points_ne=((5.0, 15.0), (5.0, 3.0)),
                  people=(Person(((5.0, 5.0), (5.0, 18.0)), speed_m_s=1.0),))
    path = tmp_path / "row.toml"
    path.write_text(sc.to_toml())
    sim = BatchedNavSim(NavEnvConfig(scenario=str(path)), 1)
    sim.seed(0)
    sim.place(0, (5.0, 15.0), 0.0, (5.0, 3.0))
    sim.observe()
    distances = sim.last_scan[0][0]
    # beam pointing west (270 deg body, yaw 0 = north): the walker 10 m - 0.25 m away
    west = 27  # 36 beams of 10 deg
    assert distances[west] == 975
    outcome = None
    for step in range(40):
        out = sim.step(np.array([HOVER]))
        if out.terminated[0]:
            outcome = step
            break
    assert outcome is not None and out.collision[0] and out.person_contact[0]
    # it could have backed away east: the vehicle's fault
    assert not out.collision_by_person[0]
    assert sim.person_distance_m[0] < 0.0
    # walkers arrive at 1 m/s: contact when 0.55 m apart, 9.45 m after the start
    assert (outcome + 1) * 0.5 >= 9.45 - 1e-9 and outcome * 0.5 < 9.45


def test_density_fills_rooms_seeded():
    cfg = NavEnvConfig(scenario="paper-room", people_per_400m2=4.0)
    a, b = _sim(cfg, 4, seed=3), _sim(cfg, 4, seed=3)
    assert a.crowd.max_people == 8  # 800 m^2 free in the paper-room
    for _ in range(30):
        oa, ob = a.step(np.full(4, 2)), b.step(np.full(4, 2))
        np.testing.assert_array_equal(oa.obs, ob.obs)
        np.testing.assert_array_equal(a.crowd.pos_ne_m, b.crowd.pos_ne_m)


def test_eval_reports_people(capsys):
    rc = main(["eval", "default", "--scenario", "paper-room", "--episodes", "12", "--people", "4",
               "--planner", "off", "--no-progress", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    people = res["details"]["people"]
    assert people["walkers_median"] == 8
    assert people["min_gap_m_median"] is not None
    assert res["collision_by_person_rate"] >= 0.0
    assert people["collision_with_person_at_fault_rate"] <= res["collision_rate"]
    assert people["collision_by_person_rate"] == res["collision_by_person_rate"]
