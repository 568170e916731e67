"""MCAP recordings of selected episodes of a fast evaluation (``uavnav eval --mcap DIR``).

The first ``episodes`` episodes (the first episode of slots 0 .. episodes - 1) are written as
``DIR/episode-K.mcap`` through the runtime's recorder (:mod:`autonomy.recording`), with the
same channels as a flight: per decision the pose the decision was taken from (the fast
simulation's, which is the truth unless sensor noise is configured), the scan it saw (its
OBSTACLE_DISTANCE view), the plan and subgoal, the setpoint asked and the one flown (after
the shield), and the room's true layout; the online map every vehicle second; an event at
the start and the end with the outcome.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from training.envs.scenarios import layout_drawing


class EvalRecordings:
    """See the module docstring. Call :meth:`decision` after the actions (and the shield's
    setpoints) are known and before the step, :meth:`end` when a slot's episode ends."""

    def __init__(self, out_dir: str | Path, episodes: int, sim: Any, period_s: float) -> None:
        from autonomy.recording import Recorder, RecorderConfig

        self.out = Path(out_dir)
        self.period_s = float(period_s)
        self.paths: list[Path] = []
        self._rec: dict[int, Any] = {}
        self._prev: dict[int, np.ndarray] = {}
        for i in range(min(episodes, sim.num_envs)):
            path = self.out / f"episode-{i}.mcap"
            scenario = sim.scenarios[int(sim.slot_room[i])]
            rec = Recorder(RecorderConfig(mcap_path=path, worker="inline"),
                           goals_ne_m=[sim.goal_ne_m[i].tolist()],
                           layout=layout_drawing(scenario))
            rec.record({"event": f"episode {i} in {scenario.name}", "t_s": 0.0,
                        "start_ne_m": sim.start_ne_m[i].tolist(),
                        "goals_ne_m": [sim.goal_ne_m[i].tolist()]})
            self._rec[i] = rec
            self.paths.append(path)

    def decision(self, sim: Any, plan: Any, frd_asked: np.ndarray,
                 setpoints: np.ndarray | None, changed: np.ndarray | None) -> None:
        """One decision of every recorded slot: ``frd_asked`` (N, 3) the policy's [forward,
        right, yaw rate]; ``setpoints`` (N, 3) what is flown instead where finite (shield,
        hold); ``changed`` (N,) slots whose setpoint the shield changed."""
        if not self._rec:
            return
        distances, od = sim.last_scan
        pos, yaw = sim.last_pose
        for i, rec in self._rec.items():
            t = float(sim.steps[i]) * self.period_s
            p = np.asarray(pos[i], dtype=float)
            prev = self._prev.get(i)
            v = (p - prev) / self.period_s if prev is not None else np.zeros(2)
            self._prev[i] = p
            asked = [float(x) for x in frd_asked[i]]
            flown = asked
            if setpoints is not None and np.isfinite(setpoints[i]).all():
                flown = [float(x) for x in setpoints[i]]
            record: dict[str, Any] = {
                "t_s": t, "goal_index": 0,
                "estimate": {"north_m": float(p[0]), "east_m": float(p[1]),
                             "v_north_m_s": float(v[0]), "v_east_m_s": float(v[1]),
                             "yaw_rad": float(yaw[i]), "yaw_rate_rad_s": 0.0,
                             "sigma_position_m": 0.0, "sigma_velocity_m_s": 0.0},
                "goal_distance_m": float(math.dist(p, sim.goal_ne_m[i])),
                "scan": {"t_s": t, "increment_deg": float(od.increment_deg),
                         "angle_offset_deg": float(od.angle_offset_deg),
                         "max_distance_cm": float(od.max_distance_cm),
                         "distances_cm": np.asarray(distances[i]).astype(int).tolist()},
                "policy_setpoint": [asked[0], asked[2], asked[1]],
                "sent_m_s": [flown[0], flown[1]], "setpoint": [flown[0], flown[2]],
                "right_m_s": flown[1],
                "safety_action": "fly" if changed is None or not changed[i] else "shield",
                "interventions": ["shield"] if changed is not None and changed[i] else [],
            }
            if plan is not None:
                nav = plan.nav.navs[i]
                record["planner"] = {
                    "status": "hold" if plan.hold[i] else "path",
                    "subgoal_ne_m": None if plan.hold[i] else
                    [float(x) for x in plan.subgoal_ne_m[i]],
                    "path_ne_m": nav.path_points()}
                if rec.wants_map(t):
                    g = nav.grid
                    rec.map_state(t, g.log_odds, g.origin_ne_m, g.res, g.config.free_below,
                                  g.config.occupied_above)
            rec.record(record)

    def end(self, i: int, t_s: float, reason: str) -> None:
        """Slot ``i``'s episode ended (``reason``: goal, collision, timeout, unreachable)."""
        rec = self._rec.pop(int(i), None)
        if rec is not None:
            rec.record({"event": f"episode end: {reason}", "t_s": float(t_s)})
            rec.close()

    def close(self) -> None:
        for i in list(self._rec):
            self.end(i, 0.0, "not finished")
