"""Cost per decision of the navigation layer (map update + plan + subgoal) on 60 x 60 m
buildings, and the map's memory; prints JSON.

The bundled policy flies episodes with the planner in the fast simulation, one vehicle at a
time, in 60 x 60 m procedural buildings (a room grid and a shelf hall); every call of
``Navigator.update`` is timed (wall clock, ``time.perf_counter``), split into the map update
and the rest (cost grid sync, replanning, subgoal). Run on an idle machine:

    python bench/navigation.py --json [--resolution 0.2] [--episodes 6]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autonomy.navigation import NavigatorConfig  # noqa: E402
from autonomy.navigation import grid as grid_mod  # noqa: E402
from autonomy.policy import Policy  # noqa: E402
from simvehicle.world import BuildingConfig, generate_building  # noqa: E402
from training.envs.config import NavEnvConfig  # noqa: E402
from training.envs.core import BatchedNavSim  # noqa: E402
from training.evaluate import _FastPlanner  # noqa: E402

DEFAULT_BUNDLE = Path(__file__).resolve().parents[1] / "training" / "bundled" / "default"


def run(resolution_m: float, episodes: int, seed: int) -> dict:
    policy = Policy.load(DEFAULT_BUNDLE)
    nav_cfg = NavigatorConfig(grid=replace(NavigatorConfig().grid, resolution_m=resolution_m))
    map_s: list[float] = []
    orig = grid_mod.OccupancyGrid.update

    def timed(self, *a, **k):
        t0 = time.perf_counter()
        orig(self, *a, **k)
        map_s.append(time.perf_counter() - t0)

    grid_mod.OccupancyGrid.update = timed
    out: dict = {"resolution_m": resolution_m, "fence": "room", "buildings": []}
    total: list[float] = []
    peak_bytes, peak_shape = 0, (0, 0)
    try:
        for family in ("rooms", "hall"):
            bld = generate_building(seed, BuildingConfig(family=family, size_m=(60.0, 60.0)))
            path = Path(tempfile.mkdtemp()) / f"{family}.toml"
            path.write_text(bld.to_toml())
            sim = BatchedNavSim(NavEnvConfig(scenario=str(path), max_episode_steps=800), 1)
            sim.seed(seed)
            # fenced to the building's footprint, as `uavnav eval --fence room` plans
            plan = _FastPlanner(nav_cfg, sim, fence=True)
            goals = plans = fallbacks = kept = widened = 0
            for _ in range(episodes):
                sim.reset_slots(np.arange(1))
                sim.observe()
                plan.reset(np.arange(1))
                obs = plan.observe(np.ones(1, bool))
                while True:
                    sp = None
                    if plan.hold.any():
                        sp = np.zeros((1, 3))
                    res = sim.step(np.asarray(policy.act(obs)), sp)
                    if res.terminated[0] or res.truncated[0]:
                        goals += int(res.goal[0])
                        break
                    obs = plan.observe(np.ones(1, bool))
                nav = plan.nav.navs[0]  # its counters start again at the next reset
                plans, fallbacks = plans + nav.plans, fallbacks + nav.fallbacks
                kept += nav.kept
                widened += nav.widened
                g = nav.grid
                if g.nbytes > peak_bytes:
                    peak_bytes, peak_shape = g.nbytes, g.shape
            c = np.array(plan.cost_s) * 1e3
            total.extend(plan.cost_s)
            out["buildings"].append({
                "family": family, "size_m": [bld.size_n_m, bld.size_e_m],
                "episodes": episodes, "goals": goals, "decisions": int(c.size),
                # replans, and those whose fine window had no route (A* on the whole map)
                "plans": plans, "full_map_fallbacks": fallbacks,
                # fine windows that held no route, searched again with a wider one
                "windows_widened": widened,
                # periodic replans whose route was not enough cheaper (switch_gain)
                "routes_kept": kept,
                "decision_ms_median": round(float(np.median(c)), 3),
                "decision_ms_p99": round(float(np.percentile(c, 99)), 3),
                "decision_ms_max": round(float(c.max()), 3)})
    finally:
        grid_mod.OccupancyGrid.update = orig
    c = np.array(total) * 1e3
    m = np.array(map_s) * 1e3
    out.update({
        "decisions": int(c.size),
        "decision_ms_median": round(float(np.median(c)), 3),
        "decision_ms_p99": round(float(np.percentile(c, 99)), 3),
        "map_update_ms_median": round(float(np.median(m)), 3),
        "map_update_ms_p99": round(float(np.percentile(m, 99)), 3),
        "target_p99_ms": 5.0,
        "largest_map_cells": list(peak_shape),
        "largest_map_bytes": int(peak_bytes),
        # the cost grid keeps a float32 weight and a bool per cell beside the log-odds
        "largest_map_with_cost_grid_bytes": int(peak_bytes * 9 // 4),
    })
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=float, action="append",
                    help="cell size in m (repeatable; default 0.2)")
    ap.add_argument("--episodes", type=int, default=6, help="episodes per building")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = [run(r, args.episodes, args.seed) for r in (args.resolution or [0.2])]
    if args.json:
        print(json.dumps(results if len(results) > 1 else results[0]))
    else:
        for r in results:
            print(f"{r['resolution_m']} m cells: {r['decisions']} decisions, median "
                  f"{r['decision_ms_median']} ms, p99 {r['decision_ms_p99']} ms "
                  f"(target 5 ms), map {r['largest_map_cells']} cells "
                  f"{r['largest_map_bytes'] / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
