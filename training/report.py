"""Plots people would rather look at: goal-rate curves per stage, top-view trajectories."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def read_metrics(csv_path: str | Path) -> list[dict]:
    with open(csv_path, newline="") as f:
        return list(csv.DictReader(f))


def plot_goal_rate(csv_path: str | Path, png_path: str | Path, title: str = "") -> Path:
    """Goal rate per iteration (thin) and its 5-iteration moving average (thick), one panel
    per curriculum stage, as in the study's figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(csv_path)
    stages: list[str] = []
    for r in rows:
        if r["stage"] not in stages:
            stages.append(r["stage"])
    fig, axes = plt.subplots(1, max(1, len(stages)), figsize=(5.5 * max(1, len(stages)), 4),
                             dpi=110, squeeze=False)
    for ax, st in zip(axes[0], stages, strict=False):
        sel = [r for r in rows if r["stage"] == st]
        it = np.array([int(r["stage_iteration"]) for r in sel])
        gr = np.array([float(r["goal_rate"]) for r in sel]) * 100
        ma = np.array([float(r["goal_rate_ma5"]) for r in sel]) * 100
        ax.plot(it, gr, lw=0.8, alpha=0.45, label="goal rate")
        ax.plot(it, ma, lw=2.2, label="moving average (5 it.)")
        rooms = sel[0]["scenario"]
        ax.set_title(f"{st} ({rooms if len(rooms) <= 28 else rooms[:25] + '...'})",
                     fontsize="medium")
        ax.set_xlabel("iteration in stage")
        ax.set_ylabel("goal rate (%)")
        ax.set_ylim(0, 102)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path)
    plt.close(fig)
    return png_path


def plot_trajectories(scenario, trajectories, goals_ne_m, png_path: str | Path,
                      title: str | None = None, people=()) -> Path:
    from simvehicle.world.plot import save_top_view

    return save_top_view(scenario, png_path, trajectories=trajectories, goals_ne_m=goals_ne_m,
                         title=title, people=people)


def run_row(run_dir: str | Path) -> dict:
    """The reproduction-table figures of one training run directory (metrics.csv +
    summary.json): goal-rate moving average at the end of the obstacle-free stage, its
    maximum over the obstacle stage, the final 1,000-episode evaluations, wall time."""
    import json

    run_dir = Path(run_dir)
    rows = read_metrics(run_dir / "metrics.csv")
    summary = json.loads((run_dir / "summary.json").read_text())
    stages: dict[str, list[float]] = {}
    for r in rows:
        stages.setdefault(r["stage"], []).append(float(r["goal_rate_ma5"]))
    final = summary["final"]
    wall = float(final["wall_s"])
    steps = int(rows[-1]["steps"]) if rows else 0
    return {
        "run": run_dir.name, **summary["config"],
        "free_stage_final_ma5": stages.get("no-obstacles", [None])[-1],
        "free_stage_iterations": len(stages.get("no-obstacles", [])),
        "obstacle_stage_max_ma5": max(stages["obstacles"]) if "obstacles" in stages else None,
        "obstacle_stage_iterations": len(stages.get("obstacles", [])),
        "paper_room_goal_rate": final.get("paper_room", {}).get("goal_rate"),
        "unseen_goal_rate": final.get("unseen_procedural", {}).get("goal_rate"),
        "iterations": final["iterations"], "steps": steps, "wall_s": wall,
        "steps_per_s": steps / wall if wall else None,
    }


def reproduction_table(run_dirs) -> str:
    """A markdown table of :func:`run_row` for several runs."""
    def pct(v):
        return "—" if v is None else f"{100 * v:.1f} %"

    lines = ["| run | preset | model | seed | MA5 end of obstacle-free stage | max MA5 with "
             "obstacles | paper-room (1,000 ep.) | unseen rooms (1,000 ep.) | iterations | "
             "steps | wall | steps/s |", "|" + "---|" * 12]
    for d in run_dirs:
        r = run_row(d)
        lines.append(
            f"| {r['run']} | {r['preset']} | {r['reward_model']} | {r['seed']} | "
            f"{pct(r['free_stage_final_ma5'])} ({r['free_stage_iterations']} it.) | "
            f"{pct(r['obstacle_stage_max_ma5'])} ({r['obstacle_stage_iterations']} it.) | "
            f"{pct(r['paper_room_goal_rate'])} | {pct(r['unseen_goal_rate'])} | "
            f"{r['iterations']} | {r['steps']:,} | {r['wall_s']:.0f} s | "
            f"{r['steps_per_s']:,.0f} |")
    return "\n".join(lines)
