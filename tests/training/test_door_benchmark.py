"""The door benchmark (``door:W``), the multicopter's reward, and the eval's user metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.actions import HOLONOMIC_ACTIONS, PAPER_ACTIONS
from simvehicle.world import ScenarioError, parse_scenario
from simvehicle.world.door import DOOR_WALL_N_M, door_scenario
from training.envs.config import NavEnvConfig
from training.envs.core import BatchedNavSim
from training.envs.scenarios import resolve_scenarios
from training.rewards import RewardConfig, compute_rewards, heading_term, velocity_heading


@pytest.mark.parametrize("width_m", [0.8, 0.9, 1.0])
def test_door_room_has_one_gap_of_the_width_and_points_either_side(width_m):
    sc = door_scenario(width_m)
    (a, b) = sc.boxes
    gap = (b.center_e_m - b.size_e_m / 2) - (a.center_e_m + a.size_e_m / 2)
    assert gap == pytest.approx(width_m)
    pts = sc.points_ne_m
    side = np.asarray(sc.point_groups)
    dist = np.abs(pts[:, 0] - DOOR_WALL_N_M)
    assert ((dist >= 4.0) & (dist <= 6.0)).all()
    assert ((pts[:, 0] < DOOR_WALL_N_M) == (side == 0)).all()
    assert resolve_scenarios(f"door:{width_m}")[0] == sc
    assert parse_scenario(sc.to_toml()) == sc  # the groups round-trip through TOML


def test_every_episode_crosses_the_door():
    sim = BatchedNavSim(NavEnvConfig(scenario="door:0.9", actions=HOLONOMIC_ACTIONS), 64)
    sim.seed(5)
    for _ in range(3):
        sim.reset_slots(np.arange(64))
        assert ((sim.start_ne_m[:, 0] < DOOR_WALL_N_M)
                != (sim.goal_ne_m[:, 0] < DOOR_WALL_N_M)).all()


def test_door_specs_and_groups_are_checked():
    with pytest.raises(ScenarioError, match="door:WIDTH_M"):
        resolve_scenarios("door:wide")
    with pytest.raises(ScenarioError, match="door:WIDTH_M"):
        resolve_scenarios("door:0.9:x")
    with pytest.raises(ScenarioError, match=r"\[0.3, 6.0\]"):
        resolve_scenarios("door:0.1")
    text = door_scenario(0.9).to_toml().replace("groups = [0, 0,", "groups = [0,", 1)
    with pytest.raises(ScenarioError, match="one group per point"):
        parse_scenario(text)
    single = door_scenario(0.9).to_toml().replace(", 1", ", 0")
    with pytest.raises(ScenarioError, match="single group"):
        parse_scenario(single)


def test_velocity_heading_is_the_papers_for_forward_flight():
    h = np.array([-3.0, -0.3, 0.0, 0.2, 2.9])
    fwd = PAPER_ACTIONS.frd_table[:5, 0]  # the 1 m/s row
    speed, along = velocity_heading(h, fwd, np.zeros(5))
    np.testing.assert_allclose(speed, fwd)
    np.testing.assert_allclose(np.abs(along), np.abs(h))
    # hover keeps the body's heading
    _, hover = velocity_heading(h, np.zeros(5), np.zeros(5))
    np.testing.assert_allclose(np.abs(hover), np.abs(h))


def test_flying_sideways_towards_the_goal_earns_the_aligned_heading_reward():
    cfg = RewardConfig(model=2)
    # the goal 90 deg to the right of the body; flying right at 1 m/s is flying at it
    speed, along = velocity_heading(np.array([math.pi / 2]), np.array([0.0]), np.array([1.0]))
    assert along[0] == pytest.approx(0.0)
    assert heading_term(along, speed, cfg)[0] == pytest.approx(5.0)
    # flying forward instead is 90 deg off: a penalty
    speed2, along2 = velocity_heading(np.array([math.pi / 2]), np.array([1.0]), np.array([0.0]))
    assert heading_term(along2, speed2, cfg)[0] < 0.0
    total, _ = compute_rewards(cfg, prev_distance_m=np.array([5.0]), distance_m=np.array([4.5]),
                               heading_rad=along, speed_m_s=speed,
                               reached_goal=np.array([False]), collided=np.array([False]))
    assert total[0] == pytest.approx(-1.0 + 40 * 0.5 + 5.0)


def test_the_env_flies_the_holonomic_table_sideways():
    sim = BatchedNavSim(NavEnvConfig(scenario="empty-room", actions=HOLONOMIC_ACTIONS), 1)
    sim.seed(0)
    sim.reset_slots(np.arange(1))
    sim.place(0, (10.0, 10.0), 0.0, (10.0, 20.0))
    right = HOLONOMIC_ACTIONS.index(4, 1, 1)  # 1 m/s to the right, no yaw
    for _ in range(6):
        out = sim.step(np.array([right]))
    pos, yaw = sim.true_pose()
    assert pos[0, 1] - 10.0 > 1.5 and abs(pos[0, 0] - 10.0) < 0.05 and abs(yaw[0]) < 1e-6
    assert out.terms["progress_heading"][0] > 0.0  # flying at the goal


def test_training_flies_door_points_the_evaluation_never_draws():
    from training.envs.scenarios import parse_spec
    from training.presets import get_preset

    stage = get_preset("holonomic").curriculum.stages[-1].scenario
    doors = [e for e in parse_spec(stage) if type(e).__name__ == "DoorWidth"]
    assert doors and all(e.points_seed != 0 for e in doors)
    for e in {(d.width_m, d.points_seed) for d in doors}:
        train = set(door_scenario(*e).points_ne)
        assert not train & set(door_scenario(e[0]).points_ne)  # door:W (seed 0) is eval's
