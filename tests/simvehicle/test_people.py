"""Walking people: routes, the crowd's stepping, the lidar seeing them, contacts, TOML."""

from __future__ import annotations

import numpy as np
import pytest

from simvehicle.lidar import LidarConfig, cast
from simvehicle.world import Box, Cylinder, Geometry, Scenario, ScenarioError, parse_scenario
from simvehicle.world.building import generate_building
from simvehicle.world.people import (
    ABSENT_NE_M,
    Crowd,
    Person,
    contacts_with_people,
    random_walkers,
    scenario_walkers,
    walker_count,
    walker_roadmap,
)

ROOM = Geometry(20.0, 20.0)


def _walk(crowd: Crowd, seconds: float, dt: float = 0.1) -> list[np.ndarray]:
    out = []
    for _ in range(int(round(seconds / dt))):
        crowd.step(dt)
        out.append(crowd.pos_ne_m.copy())
    return out


def test_hand_drawn_walker_keeps_its_timetable():
    # 10 m leg at 1 m/s, appears at t = 2 s, pauses 1 s at each end, walks back and forth
    p = Person(((5.0, 5.0), (5.0, 15.0)), speed_m_s=1.0, start_time_s=2.0, pause_s=1.0)
    crowd = Crowd(1, 2)
    crowd.reset_slot(0, scenario_walkers((p,)), [p.radius_m])
    assert not crowd.present[0, 0]
    assert crowd.radius_m[0, 1] == 0.0  # the padding column holds nobody
    track = _walk(crowd, 40.0)

    def at(t):
        return track[int(round(t / 0.1)) - 1][0, 0]

    assert at(1.9)[0] == ABSENT_NE_M  # not yet there
    np.testing.assert_allclose(at(2.5), [5.0, 5.5], atol=1e-9)
    np.testing.assert_allclose(at(12.0), [5.0, 15.0], atol=1e-9)
    np.testing.assert_allclose(at(12.9), [5.0, 15.0], atol=1e-9)  # pausing
    np.testing.assert_allclose(at(14.0), [5.0, 14.0], atol=1e-9)  # walking back
    np.testing.assert_allclose(at(24.0), [5.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(at(34.5), [5.0, 15.0], atol=1e-9)  # there again at 24 + 10
    np.testing.assert_allclose(at(36.0), [5.0, 14.0], atol=1e-9)


def test_a_looping_walker_goes_round_and_steps_through_corners_exactly():
    p = Person(((2.0, 2.0), (2.0, 6.0), (6.0, 6.0)), speed_m_s=2.0, loop=True)
    crowd = Crowd(1, 1)
    crowd.reset_slot(0, scenario_walkers((p,)))
    crowd.step(2.5)  # 5 m: round the first corner by 1 m
    np.testing.assert_allclose(crowd.pos_ne_m[0, 0], [3.0, 6.0], atol=1e-9)
    np.testing.assert_allclose(crowd.step_ne_m[0, 0], [1.0, 4.0], atol=1e-9)
    crowd.step(1.5 + np.hypot(4, 4) / 2.0 + 0.5)  # to (6, 6), down the diagonal, 1 m on
    np.testing.assert_allclose(crowd.pos_ne_m[0, 0], [2.0, 3.0], atol=1e-9)


def test_random_walkers_never_enter_walls_and_cross_doors():
    sc = generate_building(3)
    rm = walker_roadmap(sc.geometry)
    assert rm.num_points >= 16
    n_walkers = walker_count(4.0, rm.free_area_m2)
    walkers = random_walkers(sc.geometry, 4.0, np.random.default_rng(7), np.array([5.0, 5.0]))
    assert len(walkers) == n_walkers
    crowd = Crowd(1, n_walkers)
    crowd.reset_slot(0, walkers)
    start = crowd.pos_ne_m[0].copy()
    assert (np.hypot(*(start - [5.0, 5.0]).T) >= 2.0 - 1e-9).all()
    least = np.inf
    far = 0.0
    for pos in _walk(crowd, 120.0):
        least = min(least, float(sc.geometry.clearance(pos[0]).min()))
        far = max(far, float(np.hypot(*(pos[0] - start).T).max()))
    # the roadmap's grid keeps the centre 0.35 m off walls, up to its 0.2 m cells' error
    assert least >= 0.25
    assert far > 10.0  # they go places, not round one room's corner


def test_walkers_are_seeded():
    sc = generate_building(3)

    def run(seed):
        crowd = Crowd(1, 8)
        crowd.reset_slot(0, random_walkers(sc.geometry, 2.0, np.random.default_rng(seed)))
        return np.array(_walk(crowd, 30.0, 0.5))

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))


def test_the_lidar_sees_a_walker_as_the_cylinder_it_is():
    cfg = LidarConfig(num_beams=72, rays_per_beam=3)
    pos = np.array([[10.0, 10.0], [4.0, 15.0]])
    yaw = np.array([0.3, -1.2])
    person = [(12.0, 11.0), (6.0, 13.0)]
    movers = (np.array([[person[0], [ABSENT_NE_M, ABSENT_NE_M]],
                        [person[1], [ABSENT_NE_M, ABSENT_NE_M]]]),
              np.array([[0.25, 0.0], [0.25, 0.0]]))
    got = cast(ROOM, pos, yaw, cfg, movers=movers)
    for i in range(2):
        static = Geometry(20.0, 20.0, (), (Cylinder(*person[i], 0.25),))
        np.testing.assert_array_equal(got[i], cast(static, pos[i:i + 1], yaw[i:i + 1], cfg)[0])
    # without movers the room's walls only
    assert (cast(ROOM, pos, yaw, cfg) >= got).all()
    with pytest.raises(ValueError, match="movers must be"):
        cast(ROOM, pos, yaw, cfg, movers=(np.zeros((3, 1, 2)), np.zeros((3, 1))))


def _contact(vehicle, people_before, people_after, escape=True, dt=0.5):
    vb, va = (np.array([v], dtype=float) for v in vehicle)
    return contacts_with_people(vb, va, np.array([people_before], dtype=float),
                                np.array([people_after], dtype=float), np.array([[0.25]]),
                                np.array([0.3]), dt, lambda s, p, a: np.full(len(s), escape))


def test_contacts_tell_whose_fault_a_collision_is():
    # the vehicle flies 1 m into a standing walker: its fault
    hit, by_person, gap = _contact(([0.0, 0.0], [1.0, 0.0]), [[1.2, 0.0]], [[1.2, 0.0]])
    assert hit[0] and not by_person[0] and gap[0] < 0
    # a walker walks into a hovering vehicle that could have moved away: still its fault
    hit, by_person, _ = _contact(([0.0, 0.0], [0.0, 0.0]), [[1.5, 0.0]], [[0.5, 0.0]])
    assert hit[0] and not by_person[0]
    # ... and one that was cornered against a wall: the walker's
    hit, by_person, _ = _contact(([0.0, 0.0], [0.0, 0.0]), [[1.5, 0.0]], [[0.5, 0.0]],
                                 escape=False)
    assert hit[0] and by_person[0]
    # a walker passing 1 m to the side: no contact, the gap is 1 - 0.55
    hit, _, gap = _contact(([0.0, 0.0], [0.0, 0.0]), [[-2.0, 1.0]], [[2.0, 1.0]])
    assert not hit[0]
    assert gap[0] == pytest.approx(0.45)
    # a walker appearing this step (absent before) is no contact, whatever the line says
    hit, _, gap = _contact(([0.0, 0.0], [0.0, 0.0]), [[ABSENT_NE_M, ABSENT_NE_M]], [[3.0, 0.0]])
    assert not hit[0] and gap[0] == np.inf


def test_scenario_toml_takes_people_and_says_what_is_wrong():
    text = """
name = "corridor"
people = 2.5
[room]
size_n_m = 20.0
size_e_m = 10.0
[[box]]
center_n_m = 10.0
center_e_m = 5.0
size_n_m = 1.0
size_e_m = 4.0
[points]
ne_m = [[2.0, 2.0], [18.0, 8.0]]
[[person]]
route_ne_m = [[2.0, 8.0], [18.0, 8.0]]
speed_m_s = 1.4
pause_s = 2.0
loop = true
"""
    sc = parse_scenario(text)
    assert sc.people_per_400m2 == 2.5
    assert sc.people == (Person(((2.0, 8.0), (18.0, 8.0)), speed_m_s=1.4, pause_s=2.0,
                                loop=True),)
    again = parse_scenario(sc.to_toml())
    assert again.people == sc.people and again.people_per_400m2 == 2.5
    through_wall = text.replace("[[2.0, 8.0], [18.0, 8.0]]", "[[2.0, 5.0], [18.0, 5.0]]")
    with pytest.raises(ScenarioError, match=r":15: person\[0\]\.route_ne_m: leg 0 -> 1 "
                       r"passes within 0.25 m of a wall"):
        parse_scenario(through_wall)
    with pytest.raises(ScenarioError, match=r"person\[0\]\.speed: unknown key"):
        parse_scenario(text.replace("speed_m_s", "speed"))
    with pytest.raises(ScenarioError, match=r"person\[0\]\.speed_m_s: .* must be in \(0, 3\]"):
        parse_scenario(text.replace("1.4", "-1.0"))
    with pytest.raises(ScenarioError, match="people: .* must be a density"):
        Scenario(name="x", points_ne=((2.0, 2.0), (8.0, 8.0)), people_per_400m2=-1.0)


def test_a_hand_drawn_walker_must_stay_off_obstacles():
    geo = Geometry(10.0, 10.0, (Box(5.0, 5.0, 1.0, 1.0),))
    ok = Person(((2.0, 2.0), (2.0, 8.0)))
    assert ok.problems(geo) == []
    bad = Person(((5.0, 2.0), (5.0, 8.0)))
    assert "passes within 0.25 m" in bad.problems(geo)[0][1]
    assert Person(((2.0, 2.0),)).problems(geo)[0][0] == "route_ne_m"
