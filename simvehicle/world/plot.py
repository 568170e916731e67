"""Top-view drawings of a scenario (and optional trajectories), PNG via matplotlib Agg.

The axes show east to the right and north up, as a map: x axis = east (m), y axis = north (m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from simvehicle.world.scenario import Scenario


def draw_scenario(ax, scenario: Scenario, *, label_points: bool = True) -> None:
    """Draw walls, obstacles and candidate points of ``scenario`` onto a matplotlib axis."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    ax.add_patch(Rectangle((0, 0), scenario.size_e_m, scenario.size_n_m, fill=False,
                           lw=2.5, ec="black"))
    for b in scenario.boxes:
        ne = b.corners()
        ax.add_patch(Polygon(ne[:, ::-1], closed=True, fc="#7a7a7a", ec="#333333"))
    for c in scenario.cylinders:
        ax.add_patch(Circle((c.center_e_m, c.center_n_m), c.radius_m, fc="#7a7a7a",
                            ec="#333333"))
    pts = scenario.points_ne_m
    ax.scatter(pts[:, 1], pts[:, 0], marker="s", s=60, c="#2a7fd4", zorder=3,
               label="candidate start/goal points")
    if label_points:
        for i, (n, e) in enumerate(pts):
            ax.annotate(str(i), (e, n), textcoords="offset points", xytext=(5, 5), fontsize=8)
    pad = 1.0
    ax.set_xlim(-pad, scenario.size_e_m + pad)
    ax.set_ylim(-pad, scenario.size_n_m + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def save_top_view(
    scenario: Scenario,
    path: str | Path,
    *,
    trajectories: Sequence[np.ndarray] = (),
    goals_ne_m: Sequence[Sequence[float]] = (),
    title: str | None = None,
    people: Sequence[np.ndarray] = (),
) -> Path:
    """Write a top-view PNG. ``trajectories`` are (T, 2) [north, east] arrays; ``people``
    the walkers of those episodes, (T, P, 2) each (NaN where a walker is absent), drawn as
    thin grey tracks ending in a disc of the person radius."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(6.5, 6.5), dpi=110)
    draw_scenario(ax, scenario)
    for k, traj in enumerate(trajectories):
        traj = np.asarray(traj)
        ax.plot(traj[:, 1], traj[:, 0], lw=1.6, label="trajectory" if k == 0 else None)
        ax.plot(traj[0, 1], traj[0, 0], "o", c="green", ms=6)
    first = True
    for walk in people:
        walk = np.asarray(walk, dtype=np.float64)
        for k in range(walk.shape[1]):
            track = walk[:, k]
            seen = np.isfinite(track).all(axis=1)
            if not seen.any():
                continue
            ax.plot(track[:, 1], track[:, 0], lw=0.8, ls="--", c="#888888",
                    label="walkers" if first else None)
            last = track[np.flatnonzero(seen)[-1]]
            ax.add_patch(Circle((last[1], last[0]), 0.25, fc="#bbbbbb", ec="#555555", lw=0.8))
            first = False
    for g in goals_ne_m:
        ax.add_patch(Circle((g[1], g[0]), scenario.goal_radius_m, fc="none", ec="red", lw=1.5))
        ax.plot(g[1], g[0], "*", c="red", ms=11)
    n_obs = len(scenario.boxes) + len(scenario.cylinders)
    ax.set_title(title or f"{scenario.name}: {n_obs} obstacles, {len(scenario.points_ne)} points")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.25)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def heading_arrow(ax, pos_ne_m: Sequence[float], yaw_rad: float, length_m: float = 1.5) -> None:
    """Draw the vehicle heading (yaw clockwise from north) as an arrow."""
    ax.arrow(pos_ne_m[1], pos_ne_m[0], length_m * math.sin(yaw_rad),
             length_m * math.cos(yaw_rad), head_width=0.4, color="green")
