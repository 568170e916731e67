"""People in the MAVLink simulator, over real UDP with a pymavlink client: a walker shows
in OBSTACLE_DISTANCE only, walks on the vehicle's clock, and walking into a hovering
vehicle is a crash with a STATUSTEXT that says so."""

from __future__ import annotations

import numpy as np
import pytest

from simvehicle.world import Scenario
from simvehicle.world.people import Person

from .mavclient import Client

pytestmark = pytest.mark.timeout(90)


def _room(tmp_path) -> str:
    # a walker walks north along e = 5 at 1 m/s, from 2 m south of the vehicle's spawn
    # (5, 5) through it, after 3 s of standing at (1, 5)
    sc = Scenario(name="people-room", size_n_m=20.0, size_e_m=10.0,
                  points_ne=((5.0, 5.0), (15.0, 5.0)),
                  people=(Person(((1.0, 5.0), (19.0, 5.0)), speed_m_s=1.0, start_time_s=3.0),))
    path = tmp_path / "people-room.toml"
    path.write_text(sc.to_toml())
    return str(path)


def test_a_walker_is_seen_in_the_scan_and_walks_into_the_hovering_vehicle(sim_factory, tmp_path):
    sim = sim_factory(speed_factor=4.0, scenario=_room(tmp_path), spawn=((5.0, 5.0, 0.0),))
    c = Client(sim.api_port())
    try:
        c.connect()
        c.take_off()
        # facing north: the walker is behind (180 deg), closing; the room's south wall
        # is 5 m behind, so the back sector reads less than 5 m once the walker stands there
        back = []
        texts: list[str] = []

        def watch(m) -> None:
            if m.get_type() == "OBSTACLE_DISTANCE":
                d = np.asarray(m.distances[:36], dtype=float)
                back.append(float(d[18]))
            elif m.get_type() == "STATUSTEXT":
                texts.append(m.text)

        c.on_message = watch
        c.pump(12.0, until=lambda: any(t.startswith("Person hit") for t in texts))
        hit = [t for t in texts if t.startswith("Person hit")]
        assert hit, texts
        # it had room to move away: the vehicle's fault
        assert hit[0].endswith("vehicle's fault")
        seen = [b for b in back if b < 480.0]  # cm: nearer than the wall behind
        assert seen, back
        # the walker came closer scan by scan (its range shrinks while it walks at us)
        assert min(seen) < 100.0 and seen[0] > min(seen)
        c.pump(1.0, until=lambda: any(t.startswith("Crash:") for t in texts))
        assert any(t.startswith("Crash:") for t in texts)  # SIM_COLLIDE 1 (PX4's default)
    finally:
        c.close()


def test_the_people_flag_walks_random_walkers_in_every_instance():
    import argparse

    from simvehicle.sim_cli import add_arguments, build_core, load_room, settings_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    settings = settings_from_args(parser.parse_args(["--people", "4", "--instances", "2"]))
    assert settings.people_per_400m2 == 4.0
    room = load_room(settings.scenario)
    cores = [build_core(settings, room, i) for i in range(2)]
    people = [core.flight.people for core in cores]
    assert all(p is not None and p.count == 8 for p in people)  # paper-room: 800 m^2 free
    # instance i is seeded with seed + i: different walkers
    assert not np.array_equal(people[0].crowd.pos_ne_m, people[1].crowd.pos_ne_m)
    with pytest.raises(SystemExit):
        parser.parse_args(["--people", "-1"])
