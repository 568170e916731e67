"""Training presets: ``paper`` (the study's RLlib setup mapped onto SB3) and ``fast``.

``paper`` stays faithful (docs/training.md has the mapping); speed-ups go into ``fast``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from autonomy.actions import HOLONOMIC_ACTIONS, PAPER_ACTIONS, ActionSpace
from training.curriculum import PAPER, Curriculum, Stage


@dataclass(frozen=True)
class PPOSettings:
    """PPO hyperparameters. ``num_envs * n_steps`` is the train batch of one iteration."""

    num_envs: int = 50
    n_steps: int = 200
    learning_rate: float = 5e-5
    gamma: float = 0.99
    gae_lambda: float = 1.0
    clip_range: float = 0.3
    n_epochs: int = 30
    minibatch_size: int = 128
    hidden_sizes: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    ent_coef: float = 0.0
    vf_coef: float = 1.0
    max_grad_norm: float = float("inf")
    kl_penalty: bool = True
    kl_coeff: float = 0.2
    kl_target: float = 0.01
    vf_clip: float | None = 10.0
    normalize_advantage: bool = True
    reward_scale: float = 1.0  # the learner sees reward * scale; metrics use raw rewards
    torch_threads: int = 1

    @property
    def batch_steps(self) -> int:
        return self.num_envs * self.n_steps


@dataclass(frozen=True)
class Preset:
    name: str
    ppo: PPOSettings
    curriculum: Curriculum
    max_episode_steps: int = 300
    decision_period_s: float = 0.5
    description: str = ""
    eval_episodes: int = 200
    extra: dict = field(default_factory=dict)
    # route-subgoal stages: each episode's lookahead is drawn from [min, max] m
    subgoal_lookahead_m: tuple[float, float] = (4.0, 4.0)
    # the action space every env of the preset flies and its bundle carries
    actions: ActionSpace = PAPER_ACTIONS
    # rays per lidar beam in the fast env (the beam reports the nearest; the bundle records it)
    lidar_rays_per_beam: int = 1
    # the observation layout (autonomy.observation): 1 the study's, 2 with the body velocity
    observation_version: int = 1


PAPER_PRESET = Preset(
    name="paper",
    ppo=PPOSettings(),
    curriculum=PAPER,
    description="RLlib 2021 PPO defaults + the study's lr/lambda/kl_coeff, 10,000-step "
    "iterations, 200 iterations in empty-room then 100 in paper-room",
)

FAST_PRESET = Preset(
    name="fast",
    ppo=PPOSettings(
        num_envs=128, n_steps=64, learning_rate=1e-3, gamma=0.99, gae_lambda=0.95,
        clip_range=0.2, n_epochs=4, minibatch_size=1024, hidden_sizes=(128, 128),
        ent_coef=0.003, vf_coef=0.5, max_grad_norm=0.5, kl_penalty=False, vf_clip=None,
        reward_scale=0.01,
    ),
    curriculum=Curriculum((
        Stage("no-obstacles", "empty-room", promote_goal_rate=0.95, min_iterations=5,
              max_iterations=60),
        Stage("obstacles", "paper-room", promote_goal_rate=0.97, min_iterations=20,
              max_iterations=140),
        # Generalisation: the paper's room (half the vehicles) among generated rooms whose
        # seeds never overlap the evaluation's unseen rooms (1000+).
        Stage("mixed-rooms", "paper-room*64,procedural:0-63", promote_goal_rate=0.97,
              min_iterations=30, max_iterations=200),
    )),
    description="our wall-clock settings: 8,192-step iterations, 4 epochs of 1,024, larger "
    "lr, reward scaled by 0.01, promotion by goal rate, a third stage mixing paper-room with "
    "generated rooms",
)

# Training seeds of the building family: 0-191 (uavnav eval's buildings, 5000-5099, are never
# drawn in training)
BUILDING_POOL = "procedural:0-63,procedural-building:0-191"

BUILDING_PRESET = replace(
    FAST_PRESET,
    name="building",
    curriculum=Curriculum((
        *FAST_PRESET.curriculum.stages,
        Stage("buildings", BUILDING_POOL, iterations=250, subgoals="route"),
    )),
    subgoal_lookahead_m=(1.0, 4.0),
    description="the fast preset's three stages, then a local controller for the navigation "
    "layer: 250 iterations in generated rooms and buildings flying to the true map's route "
    "subgoals (each episode's lookahead drawn from 1-4 m: the navigator's subgoals come "
    "closer than its 4 m lookahead in narrow passages), progress measured along the route",
)

# The door benchmark's rooms in training: 8 entries per width, candidate points of seeds 1-4
# (the evaluation's door:W rooms have the points of seed 0)
DOOR_POOL = "door:0.8:1*8,door:0.85:2*8,door:0.9:3*8,door:1:4*8"

HOLONOMIC_PRESET = replace(
    BUILDING_PRESET,
    name="holonomic",
    actions=HOLONOMIC_ACTIONS,
    lidar_rays_per_beam=3,
    curriculum=Curriculum((
        *FAST_PRESET.curriculum.stages,
        Stage("buildings", f"{BUILDING_POOL},{DOOR_POOL}", iterations=250, subgoals="route"),
    )),
    description="the building preset's curriculum for a multicopter: the holonomic action "
    "table (16 body-frame directions x 0.5/1/2 m/s and hover, x -1/0/1 rad/s), its last "
    "stage also flying the door benchmark's rooms (0.8-1.0 m doors); a dense lidar (3 rays per "
    "10 deg beam, the nearest reported: what `uavnav sim` and a real 2-D lidar give), so that "
    "thin obstacles are seen from far enough to brake from 2 m/s",
)

# The holonomic preset with the velocity in the observation (version 2): better in the fast
# evaluation and in the loop in lockstep, not shipped yet (docs/navigation.md: it crashes
# into a door jamb in 1 of 8 real-time door flights where the shipped bundle flies 8 of 8)
HOLONOMIC_VELOCITY_PRESET = replace(
    HOLONOMIC_PRESET,
    name="holonomic-velocity",
    observation_version=2,
    curriculum=Curriculum((
        *FAST_PRESET.curriculum.stages,
        Stage("buildings", f"{BUILDING_POOL},{DOOR_POOL}", iterations=300, subgoals="route"),
        # (a fifth stage of the same rooms with the shield in the loop, Stage(shield=True),
        # reaches 99.5 % of the unseen buildings' goals in the fast evaluation but collides in
        # 6 % of them in the loop over MAVLink: it learns to leave the braking to a shield
        # that knows the state exactly; docs/training.md)
    )),
    description="the holonomic preset with the body-frame velocity in the observation "
    "(version 2: a policy flying 2 m/s with a 0.6 s velocity lag cannot tell from one scan "
    "whether it can still stop) and 300 iterations in the last stage",
)

PRESETS = {p.name: p for p in (PAPER_PRESET, FAST_PRESET, BUILDING_PRESET, HOLONOMIC_PRESET,
                               HOLONOMIC_VELOCITY_PRESET)}


def get_preset(name: str, **overrides) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    p = PRESETS[name]
    return replace(p, **overrides) if overrides else p
