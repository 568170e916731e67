"""Grouped bars of goal rate (and SPL) per layout kind from ``uavnav eval --json`` outputs.

Each input is one JSON file printed by ``uavnav eval ... --json`` (its ``by_layout``); files
given under the same label are pooled, weighted by their episodes (e.g. two seeds of 500).

    python bench/plot_eval_by_layout.py --out docs/img/navigation-families.png \\
        "policy alone=alone.json" "policy + planner=s0.json,s1.json"
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def pooled(paths: list[Path]) -> dict[str, dict[str, float]]:
    """Per layout kind: episodes, goal rate and SPL pooled over ``paths``."""
    rows: dict[str, dict[str, float]] = {}
    for path in paths:
        data = json.loads(path.read_text())
        by = data.get("by_layout") or {}
        if not by:
            raise SystemExit(f"{path}: no by_layout (a pool of one layout kind?)")
        for kind, row in by.items():
            acc = rows.setdefault(kind, {"episodes": 0, "goal": 0.0, "spl": 0.0})
            k = row["episodes"]
            acc["episodes"] += k
            acc["goal"] += row["goal_rate"] * k
            acc["spl"] += (row["spl"] or 0.0) * k
    for acc in rows.values():
        acc["goal"] /= acc["episodes"]
        acc["spl"] /= acc["episodes"]
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("series", nargs="+", help='"LABEL=FILE[,FILE...]"')
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--title", default="")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    series = []
    for item in args.series:
        label, sep, files = item.partition("=")
        if not sep or not files:
            ap.error(f"{item!r}: expected LABEL=FILE[,FILE...]")
        series.append((label, pooled([Path(f) for f in files.split(",")])))
    kinds = sorted({k for _, rows in series for k in rows})
    x = np.arange(len(kinds))
    width = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(1.6 * len(kinds) + 2, 4))
    for s, (label, rows) in enumerate(series):
        goal = [100 * rows[k]["goal"] if k in rows else 0.0 for k in kinds]
        spl = [rows[k]["spl"] if k in rows else 0.0 for k in kinds]
        bars = ax.bar(x + (s - (len(series) - 1) / 2) * width, goal, width, label=label)
        for b, g, p in zip(bars, goal, spl, strict=True):
            ax.text(b.get_x() + b.get_width() / 2, g + 1, f"{g:.0f}%\nSPL {p:.2f}",
                    ha="center", va="bottom", fontsize=7)
    # episodes of each series, in legend order (e.g. "100 / 200 ep")
    n = {k: " / ".join(f"{rows[k]['episodes']:.0f}" for _, rows in series if k in rows)
         for k in kinds}
    ax.set_xticks(x, [f"{k.split('/')[-1]}\n({n[k]} ep)" for k in kinds])
    ax.set_ylabel("goal rate (%)")
    ax.set_ylim(0, 118)
    ax.legend(loc="lower right", fontsize=8)
    if args.title:
        ax.set_title(args.title, fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(json.dumps({label: rows for label, rows in series}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
