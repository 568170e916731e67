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
        ax.set_title(f"{st} ({sel[0]['scenario']})")
        ax.set_xlabel("iteration in stage")
        ax.set_ylabel("goal rate (%)")
        ax.set_ylim(0, 100)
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
                      title: str | None = None) -> Path:
    from simvehicle.world.plot import save_top_view

    return save_top_view(scenario, png_path, trajectories=trajectories, goals_ne_m=goals_ne_m,
                         title=title)
