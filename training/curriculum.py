"""Curriculum stages as data: which room, for how long, and when to move on.

A stage lasts a fixed number of PPO iterations (the study: 200 in ``empty-room``, then 100 in
``paper-room``, continuing from the same weights) or until the moving average of the goal
rate over the last ``window`` iterations reaches ``promote_goal_rate`` (bounded by
``max_iterations``). A stage's ``scenario`` is a built-in name, a TOML path, or
``procedural:A-B`` — a pool of generated rooms with seeds A..B. ``subgoals = "route"``
makes the policy fly to the true map's route subgoals there (a local controller for the
navigation layer, see :mod:`training.envs.routes`); ``"goal"`` is the study's task.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Stage:
    name: str
    scenario: str
    iterations: int | None = None
    promote_goal_rate: float | None = None
    min_iterations: int = 0
    max_iterations: int | None = None
    subgoals: str = "goal"  # what the policy flies to: NavEnvConfig.subgoals
    shield: bool = False  # the braking shield in the loop: NavEnvConfig.shield

    def __post_init__(self) -> None:
        if self.subgoals not in ("goal", "route"):
            raise ValueError(f"stage {self.name!r}: subgoals must be 'goal' or 'route', got "
                             f"{self.subgoals!r}")
        if self.iterations is None and self.promote_goal_rate is None:
            raise ValueError(
                f"stage {self.name!r}: give a fixed `iterations` or a `promote_goal_rate`"
            )
        if self.iterations is not None and self.iterations <= 0:
            raise ValueError(f"stage {self.name!r}: iterations must be > 0")
        if self.promote_goal_rate is not None and not 0.0 < self.promote_goal_rate <= 1.0:
            raise ValueError(f"stage {self.name!r}: promote_goal_rate must be in (0, 1]")

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in (
            "name", "scenario", "iterations", "promote_goal_rate", "min_iterations",
            "max_iterations", "subgoals", "shield")}

    @classmethod
    def from_json(cls, d: dict) -> Stage:
        return cls(**d)


@dataclass(frozen=True)
class Curriculum:
    stages: tuple[Stage, ...]
    window: int = 5  # moving-average window (iterations), as in the study's figures

    def __post_init__(self) -> None:
        if not self.stages:
            raise ValueError("a curriculum needs at least one stage")

    def require_goal_subgoals(self, where: str) -> None:
        """Refuse route-subgoal stages where they are not simulated (``where``: which
        trainer), naming what does train them."""
        routed = [s.name for s in self.stages if s.subgoals != "goal"]
        if routed:
            raise ValueError(f"stages {routed} fly route subgoals, which only the fast "
                             f"Stable-Baselines3 trainer simulates ({where} does not): train "
                             "them with --mode fast --backend sb3")
        shielded = [s.name for s in self.stages if s.shield]
        if shielded:
            raise ValueError(f"stages {shielded} fly with the shield in the loop, which only "
                             f"the fast Stable-Baselines3 trainer simulates ({where} does "
                             "not): train them with --mode fast --backend sb3")

    @property
    def fixed_iterations(self) -> int | None:
        """Total iterations when every stage has a fixed length, else None."""
        if any(s.iterations is None for s in self.stages):
            return None
        return sum(s.iterations or 0 for s in self.stages)

    def to_json(self) -> dict:
        return {"window": self.window, "stages": [s.to_json() for s in self.stages]}

    @classmethod
    def from_json(cls, d: dict) -> Curriculum:
        return cls(tuple(Stage.from_json(s) for s in d["stages"]), d.get("window", 5))


@dataclass
class CurriculumState:
    """Where a run stands in its curriculum; serialisable for resume."""

    curriculum: Curriculum
    stage_index: int = 0
    iteration_in_stage: int = 0
    finished: bool = False
    _recent: deque = field(default_factory=deque)

    @property
    def stage(self) -> Stage:
        return self.curriculum.stages[self.stage_index]

    def moving_average(self) -> float | None:
        return sum(self._recent) / len(self._recent) if self._recent else None

    def record(self, goal_rate: float) -> bool:
        """Record one finished iteration's goal rate. True when the stage changes (or the
        curriculum finishes); the moving average restarts with each stage."""
        if self.finished:
            raise RuntimeError("the curriculum has already finished")
        self.iteration_in_stage += 1
        self._recent.append(goal_rate)
        while len(self._recent) > self.curriculum.window:
            self._recent.popleft()
        s = self.stage
        done = False
        if s.iterations is not None:
            done = self.iteration_in_stage >= s.iterations
        else:
            ma = self.moving_average()
            full = len(self._recent) >= self.curriculum.window
            done = (
                self.iteration_in_stage >= s.min_iterations
                and full and ma is not None and ma >= (s.promote_goal_rate or 1.0)
            )
            if s.max_iterations is not None and self.iteration_in_stage >= s.max_iterations:
                done = True
        if done:
            if self.stage_index + 1 < len(self.curriculum.stages):
                self.stage_index += 1
                self.iteration_in_stage = 0
                self._recent.clear()
            else:
                self.finished = True
        return done

    def to_json(self) -> dict:
        return {"stage_index": self.stage_index, "iteration_in_stage": self.iteration_in_stage,
                "finished": self.finished, "recent": list(self._recent)}

    @classmethod
    def from_json(cls, curriculum: Curriculum, d: dict) -> CurriculumState:
        st = cls(curriculum, d["stage_index"], d["iteration_in_stage"], d["finished"])
        st._recent.extend(d["recent"])
        last = curriculum.stages[-1]
        if (st.finished and st.stage_index == len(curriculum.stages) - 1
                and last.iterations is not None and st.iteration_in_stage < last.iterations):
            st.finished = False  # the last stage was made longer: the run goes on in it
        if st.finished and st.stage_index < len(curriculum.stages) - 1:
            # stages were added after the one the run finished: it goes on with the next
            st.stage_index += 1
            st.iteration_in_stage = 0
            st._recent.clear()
            st.finished = False
        return st


PAPER = Curriculum((
    Stage("no-obstacles", "empty-room", iterations=200),
    Stage("obstacles", "paper-room", iterations=100),
))
