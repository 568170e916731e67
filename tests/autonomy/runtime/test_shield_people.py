"""The braking shield with people: tracks predicted along every path, yielding, evading.

Unit cases put one walker head-on, crossing or overtaking a vehicle (body frame, open
space); closed loops fly the fast simulation's shield with the walkers' true motion (the
shield's own share: what a perfect tracker gives) against hand-drawn walkers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.braking import (
    BrakingConfig,
    Movers,
    ResponseState,
    ScanArcs,
    admissible_speeds,
    mover_clearance_m,
    predict_paths,
)
from autonomy.safety import MoverTracks, SafetyConfig, SafetyInput, SafetyShield
from simvehicle.world import Scenario
from simvehicle.world.people import Person
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.fast_shield import FastShield

CFG = BrakingConfig()
OPEN = ScanArcs.from_scans(np.full((1, 36), 1001), 10.0, 0.0, 1000.0, CFG)  # nothing seen


def _state(v_fwd: float = 0.0, v_right: float = 0.0) -> ResponseState:
    v = np.array([[v_fwd, v_right]])
    return ResponseState.steady(v, v, CFG)


def _one(pos, vel, radius=0.25, sigma=0.0) -> Movers:
    return Movers(np.array([[pos]], dtype=float), np.array([[vel]], dtype=float),
                  np.array([[radius]]), np.array([[sigma]]))


def _verdict(asked, movers, state=None, direction=0.0):
    return admissible_speeds(np.array([asked]), np.zeros(1), OPEN,
                             state if state is not None else _state(asked), CFG,
                             direction_rad=np.array([direction]), movers=movers)


def test_mover_clearance_follows_both_motions():
    paths = predict_paths(np.array([[0.0]]), np.zeros(1), _state(), CFG)  # hovering
    keep = 0.25 + CFG.mover_margin_m  # the walker's radius and the margin kept from people
    # a walker 3 m ahead walking at the vehicle at 1 m/s: 2 s later it is 1 m away
    got = mover_clearance_m(paths, _one([3.0, 0.0], [-1.0, 0.0]), CFG)[0, 0]
    assert got == pytest.approx(3.0 - 2.0 - keep, abs=1e-9)
    # walking away: the present distance
    assert mover_clearance_m(paths, _one([3.0, 0.0], [1.0, 0.0]), CFG)[0, 0] == \
        pytest.approx(3.0 - keep)
    # a velocity sigma grows the radius per second of the horizon
    assert mover_clearance_m(paths, _one([3.0, 0.0], [0.0, 0.0], sigma=0.2), CFG)[0, 0] == \
        pytest.approx(3.0 - keep - 0.4)
    # padding (radius 0) is nobody
    assert mover_clearance_m(paths, _one([0.5, 0.0], [0.0, 0.0], radius=0.0), CFG)[0, 0] \
        == np.inf


def test_no_movers_leave_every_verdict_as_it_was():
    rng = np.random.default_rng(3)
    d = rng.integers(80, 600, size=(16, 36)).astype(np.uint16)
    arcs = ScanArcs.from_scans(d, 10.0, 0.0, 1000.0, CFG)
    asked = rng.uniform(0.0, 2.0, 16)
    v = rng.uniform(-1, 1, (16, 2))
    state = ResponseState.steady(v, v, CFG)
    direction = rng.uniform(-math.pi, math.pi, 16)
    a = admissible_speeds(asked, np.zeros(16), arcs, state, CFG, direction_rad=direction)
    empty = Movers(np.zeros((16, 1, 2)), np.zeros((16, 1, 2)), np.zeros((16, 1)),
                   np.zeros((16, 1)))
    b = admissible_speeds(asked, np.zeros(16), arcs, state, CFG, direction_rad=direction,
                          movers=empty)
    np.testing.assert_array_equal(a.forward_m_s, b.forward_m_s)
    np.testing.assert_array_equal(a.right_m_s, b.right_m_s)
    assert a.limited_by == b.limited_by


def test_head_on_walker_stops_the_vehicle_then_it_evades():
    # flying 1 m/s forward, a walker 4 m ahead walking at it at 1.4 m/s
    v = _verdict(1.0, _one([4.0, 0.0], [-1.4, 0.0]))
    assert v.limited_by[0] in ("person", "person_evade")
    assert v.forward_m_s[0] < 1.0
    # hovering, the walker 2.5 m ahead coming at 1.4 m/s: standing still is hit, so it evades
    v = _verdict(0.0, _one([2.5, 0.0], [-1.4, 0.0]), state=_state())
    assert v.limited_by[0] == "person_evade"
    # sideways (or back and sideways), never towards the walker
    assert v.forward_m_s[0] <= 1e-9 and abs(v.right_m_s[0]) > 0.3
    # the evasion keeps farther from the walker's predicted path than standing still would
    hover = predict_paths(np.array([[0.0]]), np.zeros(1), _state(), CFG)
    standing = mover_clearance_m(hover, _one([2.5, 0.0], [-1.4, 0.0]), CFG)[0, 0]
    assert standing < 0.0 < v.clearance_m[0]


def test_crossing_walker_slows_the_vehicle_before_the_crossing_point():
    # the vehicle flies forward at 1.5 m/s; a walker 2 m ahead walks across from the left
    v = _verdict(1.5, _one([2.5, -1.5], [0.0, 1.4]), state=_state(1.5))
    assert v.limited_by[0] in ("person", "person_evade")
    assert v.forward_m_s[0] < 1.5
    # one crossing behind the vehicle does not slow it
    v = _verdict(1.5, _one([-2.5, -1.5], [0.0, 1.4]), state=_state(1.5))
    assert v.limited_by[0] == "" and v.forward_m_s[0] == pytest.approx(1.5)


def test_an_overtaking_walker_is_let_past():
    # hovering; a walker 1.2 m behind, 0.5 m to the right, catching up at 1.4 m/s
    v = _verdict(0.0, _one([-1.2, 0.5], [1.4, 0.0]), state=_state())
    assert v.limited_by[0] == "person_evade"
    assert v.right_m_s[0] < 0.0  # away from the walker's side


def test_the_runtime_shield_names_person_interventions():
    shield = SafetyShield(SafetyConfig())
    tracks = MoverTracks(np.array([[12.5, 10.0]]), np.array([[-1.4, 0.0]]),
                         np.array([0.25]), np.array([0.0]))
    s = SafetyInput(t_s=1.0, telemetry_age_s=0.0, estimator_healthy=True,
                    pos_ne_m=(10.0, 10.0), yaw_rad=0.0, vel_ne_m_s=(0.0, 0.0),
                    yaw_rate_rad_s=0.0, movers=tracks, scan=None)
    # no scan at all: every sector is without data, so nothing may move -- the evasion is
    # only allowed where the scan shows room
    d = shield.filter(0.0, 0.0, s)
    assert "person_evade" not in d.interventions
    from autonomy.safety import RangeScan
    scan = RangeScan(np.full(72, 1001, dtype=np.uint16), 5.0, 0.0, 1000.0, 1.0)
    s = SafetyInput(t_s=1.0, telemetry_age_s=0.0, estimator_healthy=True,
                    pos_ne_m=(10.0, 10.0), yaw_rad=0.0, vel_ne_m_s=(0.0, 0.0),
                    yaw_rate_rad_s=0.0, movers=tracks, scan=scan)
    d = shield.filter(0.0, 0.0, s)
    assert d.interventions == ("person_evade",)
    assert abs(d.right_m_s) > 0.3 and d.forward_m_s <= 1e-9
    assert shield.counts["person_evade"] == 1


def _corridor_sim(tmp_path, person: Person, start, goal, yaw=0.0):
    sc = Scenario(name="hall", size_n_m=20.0, size_e_m=12.0,
                  points_ne=(tuple(start), tuple(goal)), people=(person,))
    path = tmp_path / "hall.toml"
    path.write_text(sc.to_toml())
    sim = BatchedNavSim(NavEnvConfig(scenario=str(path)), 1)
    sim.seed(0)
    sim.place(0, start, yaw, goal)
    sim.observe()
    return sim


@pytest.mark.parametrize("route, speed", [
    (((18.0, 6.0), (2.0, 6.0)), 1.4),   # head-on along the vehicle's row
    (((10.0, 1.0), (10.0, 11.0)), 1.4),  # crossing just ahead of it
    (((2.0, 6.2), (18.0, 6.2)), 1.5),   # catching it up from behind
])
def test_a_hovering_vehicle_gets_out_of_a_walkers_way(tmp_path, route, speed):
    walker = Person(route, speed_m_s=speed)
    hover = np.array([12])  # paper table: 0 m/s, no yaw rate

    def run(people: str | None) -> bool:
        sim = _corridor_sim(tmp_path, walker, (10.0, 6.0), (10.0, 1.5))
        guard = FastShield(SafetyConfig(), sim, 0, log_interventions=False,
                           people=people or "off") if people else None
        for _ in range(30):
            setpoints = None
            acts = hover
            if guard is not None:
                acts, setpoints, _ = guard.filter(hover, np.ones(1, dtype=bool))
            out = sim.step(acts, setpoints)
            if out.collision[0]:
                return True
        return False

    assert run(None)  # left alone, the walker walks into it
    assert not run("truth")  # the shield predicts the walker and steps aside
    # and with its own trackers, fed the scans between decisions (training's shield)
    assert not run("tracked")
