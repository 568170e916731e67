"""Typed configuration of the navigation environments (one source of defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from autonomy.actions import PAPER_ACTIONS, ActionSpace
from simvehicle.disturbance import DisturbanceConfig

SUBGOAL_MODES = ("goal", "route")
STEP_BUDGETS = ("fixed", "path")


@dataclass(frozen=True)
class NavEnvConfig:
    """What an IndoorNav environment simulates.

    scenario: built-in name, TOML path, or ``procedural:A-B`` (a pool of generated rooms
      with seeds A..B; each vehicle slot flies one room of the pool, assigned round-robin).
    reward_model: 1 or 2 (paper.md).
    decision_period_s: time between two policy decisions (the study does not state it).
    goal_radius_m: None = the scenario's.
    max_episode_steps: decisions before the episode is truncated (a timeout).
    step_budget: ``"fixed"``: every episode gets max_episode_steps. ``"path"`` (what
      ``uavnav eval`` uses unless given --max-episode-steps): each episode (and each leg of a
      goal list) gets at least that, and more where its shortest collision-free path on the
      true map (:func:`training.spl.shortest_path_length_m`) is long: the decisions that
      path takes at ``budget_speed_m_s`` on average, so a 60 x 40 m floor is not cut at the
      150 s a room needs.
    budget_speed_m_s: the average speed a path budget allows for (m/s; 0.25: the 150 s of
      300 decisions cover a 37 m path, a paper-room's diagonal).
    max_rooms: at most this many pool entries are flown at once (one physics batch per
      distinct room); larger pools rotate (see ``BatchedNavSim.rotate_rooms``).
    disturbance: sensor noise / gusts of the simulated vehicle (off by default).
    subgoals: what the policy flies to. ``"goal"``: the episode's goal (the study's task).
      ``"route"``: the subgoal a planner would give, from the true map
      (:mod:`training.envs.routes`: the point of the cheapest route at most
      ``subgoal_lookahead_m`` ahead and in sight, the goal once in sight within it); the
      progress reward then measures the route's cost to go, not the straight line, and the
      heading reward the heading to the subgoal. Episodes still end at the goal.
      ``subgoal_lookahead_min_m`` (None = the lookahead): each episode draws its lookahead
      uniformly from [min, subgoal_lookahead_m], so the policy also meets the close
      subgoals a planner gives in narrow passages.
    lidar_rays_per_beam: rays cast across each beam's sector, the beam reporting the nearest
      (``simvehicle.lidar.LidarConfig.rays_per_beam``); a bundle's spec names its own.
    actions: the action space (:mod:`autonomy.actions`): the paper's 15-action table or the
      multicopter's holonomic table; a bundle's spec names its own.
    observation_version: the observation layout (:class:`autonomy.observation.ObservationSpec`):
      1 the study's (heading, distance, beams), 2 with the body-frame velocity appended; a
      bundle's spec names its own.
    shield: fly every action through the braking shield (``uavnav eval --shield on``'s, with
      the ``autonomy.safety.SafetyConfig`` defaults; :mod:`training.envs.fast_shield`), so
      that a policy learns the margin it is flown with; the reward's speed and heading are
      then those of the setpoint flown.
    people_per_400m2: random walkers per 400 m^2 of free floor in every room
      (:mod:`simvehicle.world.people`); 0 = each scenario's own (``people = N`` in its TOML,
      0 for the built-in rooms and families). Hand-drawn ``[[person]]`` walkers always walk.
      A walker reaching a vehicle ends the episode as a collision (``collision_by_person``
      when the vehicle could not get away).
    people_scan_period_s: with walkers, the decision period is flown in chunks of this
      length (contacts checked, a scan cast at the end of each): the scans a vehicle's
      tracker of moving obstacles gets between decisions, at the 10 Hz PX4 and the
      simulator send OBSTACLE_DISTANCE at.
    """

    scenario: str = "empty-room"
    reward_model: int = 2
    lidar_beams: int = 36
    lidar_range_m: float = 10.0
    lidar_noise_std_m: float = 0.0
    lidar_dropout_prob: float = 0.0
    lidar_rays_per_beam: int = 1
    decision_period_s: float = 0.5
    goal_radius_m: float | None = None
    max_episode_steps: int = 300
    step_budget: str = "fixed"
    budget_speed_m_s: float = 0.25
    max_rooms: int = 8
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    subgoals: str = "goal"
    subgoal_lookahead_m: float = 4.0
    subgoal_lookahead_min_m: float | None = None
    actions: ActionSpace = PAPER_ACTIONS
    observation_version: int = 1
    shield: bool = False
    people_per_400m2: float = 0.0
    people_scan_period_s: float = 0.1

    def episode_steps(self, scenario: Any, start_ne_m: Any, goal_ne_m: Any) -> int:
        """The step budget of an episode (or a goal list's leg) from ``start_ne_m`` to
        ``goal_ne_m`` in ``scenario`` (a :class:`simvehicle.world.Scenario`): see
        ``step_budget``; a pair with no collision-free path gets max_episode_steps."""
        if self.step_budget == "fixed":
            return self.max_episode_steps
        from training.spl import shortest_path_length_m

        shortest = shortest_path_length_m(scenario, start_ne_m, goal_ne_m)
        need = 0 if shortest is None else int(math.ceil(
            shortest / self.budget_speed_m_s / self.decision_period_s - 1e-9))
        return max(self.max_episode_steps, need)

    def __post_init__(self) -> None:
        if self.reward_model not in (1, 2):
            raise ValueError(f"reward_model must be 1 or 2, got {self.reward_model!r}")
        if not self.decision_period_s > 0:
            raise ValueError(f"decision_period_s must be > 0, got {self.decision_period_s!r}")
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps!r}")
        if self.step_budget not in STEP_BUDGETS:
            raise ValueError(f"step_budget must be one of {STEP_BUDGETS}, got "
                             f"{self.step_budget!r}")
        if not self.budget_speed_m_s > 0:
            raise ValueError(f"budget_speed_m_s must be > 0, got {self.budget_speed_m_s!r}")
        if self.subgoals not in SUBGOAL_MODES:
            raise ValueError(f"subgoals must be one of {SUBGOAL_MODES}, got {self.subgoals!r}")
        if not self.subgoal_lookahead_m > 0:
            raise ValueError(f"subgoal_lookahead_m must be > 0, got {self.subgoal_lookahead_m!r}")
        lo = self.subgoal_lookahead_min_m
        if lo is not None and not 0 < lo <= self.subgoal_lookahead_m:
            raise ValueError(f"subgoal_lookahead_min_m must be in (0, subgoal_lookahead_m], "
                             f"got {lo!r}")
        if self.observation_version not in (1, 2):
            raise ValueError(f"observation_version must be 1 or 2, got "
                             f"{self.observation_version!r}")
        if not (math.isfinite(self.people_per_400m2) and 0 <= self.people_per_400m2 <= 100):
            raise ValueError(f"people_per_400m2 must be in [0, 100], got "
                             f"{self.people_per_400m2!r}")
        if not (0 < self.people_scan_period_s <= self.decision_period_s):
            raise ValueError(f"people_scan_period_s must be in (0, decision_period_s], got "
                             f"{self.people_scan_period_s!r}")
        if self.goal_radius_m is not None and not self.goal_radius_m > 0:
            raise ValueError(f"goal_radius_m must be > 0, got {self.goal_radius_m!r}")

    def with_scenario(self, scenario: str) -> NavEnvConfig:
        from dataclasses import replace

        return replace(self, scenario=scenario)
