"""Top view of the navigator's map (matplotlib, no screen needed): unknown grey, free white,
occupied black; the planned path, the trajectory flown and the goals on top. Axes: east
right, north up (local NED seen from above), metres."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_navigation(snapshot: dict, trajectory_ne_m, goals_ne_m, path: str | Path,
                    title: str = "") -> Path:
    """Write a PNG of a :meth:`Navigator.snapshot`, a flown trajectory (K, 2) and goals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from autonomy.navigation.navigator import decode_map

    state = decode_map(snapshot)
    img = np.full(state.shape, 0.75)
    img[state == 0] = 1.0
    img[state == 1] = 0.0
    res = snapshot["resolution_m"]
    n0, e0 = snapshot["origin_ne_m"]
    h, w = state.shape
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower",
              extent=(e0, e0 + w * res, n0, n0 + h * res), interpolation="nearest")
    traj = np.asarray(trajectory_ne_m, dtype=float).reshape(-1, 2)
    if len(traj):
        ax.plot(traj[:, 1], traj[:, 0], "-", color="tab:blue", lw=1.5, label="flown")
        ax.plot(traj[0, 1], traj[0, 0], "o", color="tab:blue", ms=6, label="start")
    if snapshot.get("path_ne_m"):
        p = np.asarray(snapshot["path_ne_m"])
        ax.plot(p[:, 1], p[:, 0], "--", color="tab:orange", lw=1.5, label="planned path")
    g = np.asarray(goals_ne_m, dtype=float).reshape(-1, 2)
    if len(g):
        ax.plot(g[:, 1], g[:, 0], "*", color="tab:red", ms=14, label="goal")
    if len(traj):  # frame what was flown and mapped, not the whole grid
        known = np.argwhere(state >= 0)
        if known.size:
            lo = known.min(axis=0) * res + (n0, e0)
            hi = (known.max(axis=0) + 1) * res + (n0, e0)
            pts = np.vstack([traj, g, lo, hi])
            ax.set_xlim(pts[:, 1].min() - 1, pts[:, 1].max() + 1)
            ax.set_ylim(pts[:, 0].min() - 1, pts[:, 0].max() + 1)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
