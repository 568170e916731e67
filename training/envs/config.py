"""Typed configuration of the navigation environments (one source of defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field

from autonomy.actions import PAPER_ACTIONS, ActionSpace
from simvehicle.disturbance import DisturbanceConfig

SUBGOAL_MODES = ("goal", "route")


@dataclass(frozen=True)
class NavEnvConfig:
    """What an IndoorNav environment simulates.

    scenario: built-in name, TOML path, or ``procedural:A-B`` (a pool of generated rooms
      with seeds A..B; each vehicle slot flies one room of the pool, assigned round-robin).
    reward_model: 1 or 2 (paper.md).
    decision_period_s: time between two policy decisions (the study does not state it).
    goal_radius_m: None = the scenario's.
    max_episode_steps: decisions before the episode is truncated (a timeout).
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
    max_rooms: int = 8
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    subgoals: str = "goal"
    subgoal_lookahead_m: float = 4.0
    subgoal_lookahead_min_m: float | None = None
    actions: ActionSpace = PAPER_ACTIONS

    def __post_init__(self) -> None:
        if self.reward_model not in (1, 2):
            raise ValueError(f"reward_model must be 1 or 2, got {self.reward_model!r}")
        if not self.decision_period_s > 0:
            raise ValueError(f"decision_period_s must be > 0, got {self.decision_period_s!r}")
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps!r}")
        if self.subgoals not in SUBGOAL_MODES:
            raise ValueError(f"subgoals must be one of {SUBGOAL_MODES}, got {self.subgoals!r}")
        if not self.subgoal_lookahead_m > 0:
            raise ValueError(f"subgoal_lookahead_m must be > 0, got {self.subgoal_lookahead_m!r}")
        lo = self.subgoal_lookahead_min_m
        if lo is not None and not 0 < lo <= self.subgoal_lookahead_m:
            raise ValueError(f"subgoal_lookahead_min_m must be in (0, subgoal_lookahead_m], "
                             f"got {lo!r}")
        if self.goal_radius_m is not None and not self.goal_radius_m > 0:
            raise ValueError(f"goal_radius_m must be > 0, got {self.goal_radius_m!r}")

    def with_scenario(self, scenario: str) -> NavEnvConfig:
        from dataclasses import replace

        return replace(self, scenario=scenario)
