"""Braking shield in the fast evaluation: collisions and goal rates with and without it.

Runs ``training.evaluate.evaluate`` with the bundled policy over a set of layouts (paper-room,
unseen procedural rooms, the pillar forest and the building-like layouts), each with the
shield off and on, optionally with lidar noise and dropped scans, and prints one JSON object
(``--json``) or a table. Seeds are fixed; the layouts are those no training run uses except
paper-room (docs/runtime.md says how they were drawn).

    python bench/shield.py --episodes 500 --json
    python bench/shield.py --episodes 500 --noise-m 0.05 --drop-pct 10 --json
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from autonomy.policy import Policy  # noqa: E402
from autonomy.safety import SafetyConfig  # noqa: E402
from training.bundled import default_bundle_path  # noqa: E402
from training.envs.config import NavEnvConfig  # noqa: E402
from training.evaluate import evaluate  # noqa: E402

LAYOUTS = ("paper-room", "procedural:9000-9099", "pillar-forest", "cross-wall", "l-walls", "hall")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=500, help="per layout and shield setting")
    ap.add_argument("--layouts", default=",".join(LAYOUTS),
                    help="comma-separated scenario specs (default: all six)")
    ap.add_argument("--noise-m", type=float, default=0.0, help="lidar range noise std (m)")
    ap.add_argument("--drop-pct", type=float, default=0.0, help="scans lost per decision (%%)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-off", action="store_true", help="skip the shield-off runs")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logging.getLogger("uavnav.safety").setLevel(logging.ERROR)
    policy = Policy.load(default_bundle_path())
    merged = [s for s in args.layouts.split(",") if s]
    rows = []
    for spec in merged:
        cfg = NavEnvConfig(scenario=spec, lidar_noise_std_m=args.noise_m)
        for on in ([True] if args.no_off else [False, True]):
            t0 = time.perf_counter()
            res = evaluate(policy, cfg, episodes=args.episodes, seed=args.seed,
                           shield=SafetyConfig() if on else None, scan_drop_pct=args.drop_pct)
            rows.append({
                "layout": spec, "shield": on, "episodes": res.episodes,
                "goal_rate": res.goal_rate, "collision_rate": res.collision_rate,
                "timeout_rate": res.timeout_rate, "collisions": res.outcomes.count("collision"),
                "interventions": res.interventions, "wall_s": time.perf_counter() - t0,
            })
            if not args.json:
                r = rows[-1]
                print(f"{spec:28s} shield {'on ' if on else 'off'} goal {r['goal_rate']:.3f} "
                      f"collisions {r['collisions']:4d} timeouts {r['timeout_rate']:.3f} "
                      f"({r['wall_s']:.0f} s)", flush=True)
    on_rows = [r for r in rows if r["shield"]]
    summary = {
        "episodes_shield_on": sum(r["episodes"] for r in on_rows),
        "collisions_shield_on": sum(r["collisions"] for r in on_rows),
        "noise_m": args.noise_m, "drop_pct": args.drop_pct, "seed": args.seed,
    }
    if args.json:
        print(json.dumps({"summary": summary, "runs": rows}))
    else:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
