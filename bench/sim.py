"""Simulator throughput: batched physics + lidar + OBSTACLE_DISTANCE + collisions.

One "vehicle-step" is one decision step of one vehicle: ``BatchedMulticopter.step`` over
the decision period (default 0.5 s, collisions included), a lidar ``cast`` at the new
pose, its conversion to the OBSTACLE_DISTANCE view, and a reset (to a random candidate
point) of every vehicle that collided. Actions are drawn uniformly from the paper's table:
forward speed in {1, 0.5, 0} m/s, yaw rate in {-2, -1, 0, 1, 2}/12 rad/s.

    .venv/bin/python bench/sim.py            # table
    .venv/bin/python bench/sim.py --json     # one JSON object {"results": [...]}

For every batch size the loop runs ``--repeats`` times for at least ``--min-time-s`` each;
figures are medians over the repeats. Phase times (physics, cast, OBSTACLE_DISTANCE,
resets) are medians of the per-step means, in ms per batched step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(REPO_ROOT))

from simvehicle.lidar import LidarConfig, cast, to_obstacle_distance  # noqa: E402
from simvehicle.physics import BatchedMulticopter  # noqa: E402
from simvehicle.world.scenario import load_scenario  # noqa: E402

SPEEDS_M_S = np.array([1.0, 0.5, 0.0])
YAW_RATES_RAD_S = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / 12.0
DEFAULT_SIZES = (1, 64, 256, 1024)


class SimLoop:
    """N vehicles flying random paper actions in one scenario, reset on collision."""

    def __init__(self, scenario_name: str, num_envs: int, lidar: LidarConfig, dt_s: float,
                 seed: int) -> None:
        self.scenario = load_scenario(scenario_name)
        self.geometry = self.scenario.geometry
        self.points = self.scenario.points_ne_m
        self.lidar = lidar
        self.dt_s = dt_s
        self.num_envs = num_envs
        self.rng = np.random.default_rng(seed)
        self.vehicles = BatchedMulticopter(
            num_envs,
            self.geometry,
            vehicle_radius_m=self.scenario.vehicle_radius_m,
            rng=np.random.default_rng(seed + 1),
        )
        self.setpoints = np.zeros((num_envs, 4))
        self.reset(np.arange(num_envs))
        self.collisions = 0
        self.substeps = 0

    def reset(self, idx: np.ndarray) -> None:
        k = idx.size
        ne = self.points[self.rng.integers(0, len(self.points), size=k)]
        pos = np.column_stack([ne, np.full(k, -self.scenario.altitude_m)])
        self.vehicles.reset(idx, pos, self.rng.uniform(-np.pi, np.pi, size=k))

    def step(self, timers: np.ndarray) -> None:
        """One decision step of every vehicle; adds phase times (s) into ``timers``."""
        t0 = time.perf_counter()
        self.setpoints[:, 0] = SPEEDS_M_S[self.rng.integers(0, 3, size=self.num_envs)]
        self.setpoints[:, 3] = YAW_RATES_RAD_S[self.rng.integers(0, 5, size=self.num_envs)]
        result = self.vehicles.step(self.setpoints, self.dt_s)
        t1 = time.perf_counter()
        state = self.vehicles.state
        ranges = cast(self.geometry, state.pos_ned_m[:, :2], state.yaw_rad, self.lidar)
        t2 = time.perf_counter()
        to_obstacle_distance(ranges, self.lidar)
        t3 = time.perf_counter()
        hit = np.flatnonzero(result.collided)
        if hit.size:
            self.reset(hit)
        t4 = time.perf_counter()
        self.collisions += hit.size
        self.substeps += result.num_substeps
        timers += (t1 - t0, t2 - t1, t3 - t2, t4 - t3)


def measure(scenario: str, num_envs: int, lidar: LidarConfig, dt_s: float, repeats: int,
            min_time_s: float, seed: int) -> dict:
    loop = SimLoop(scenario, num_envs, lidar, dt_s, seed)
    warm = np.zeros(4)
    for _ in range(5):
        loop.step(warm)
    loop.collisions = loop.substeps = 0
    rates, phases, steps_done = [], [], 0
    for _ in range(repeats):
        timers = np.zeros(4)
        steps = 0
        start = time.perf_counter()
        while True:
            loop.step(timers)
            steps += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time_s and steps >= 3:
                break
        rates.append(steps * num_envs / elapsed)
        phases.append(timers / steps * 1e3)
        steps_done += steps
    phase_ms = np.median(np.array(phases), axis=0)
    rate = float(np.median(rates))
    return {
        "num_envs": num_envs,
        "lidar_beams": lidar.num_beams,
        "scenario": scenario,
        "vehicle_steps_per_s": round(rate, 1),
        "step_ms": round(num_envs / rate * 1e3, 4),
        "physics_ms": round(float(phase_ms[0]), 4),
        "lidar_cast_ms": round(float(phase_ms[1]), 4),
        "obstacle_distance_ms": round(float(phase_ms[2]), 4),
        "reset_ms": round(float(phase_ms[3]), 4),
        "vehicle_steps_per_s_min": round(float(np.min(rates)), 1),
        "vehicle_steps_per_s_max": round(float(np.max(rates)), 1),
        "physics_substeps_per_step": round(loop.substeps / steps_done, 2),
        "collisions_per_1000_vehicle_steps": round(
            1000.0 * loop.collisions / (steps_done * num_envs), 3
        ),
        "dt_s": dt_s,
        "repeats": repeats,
        "steps": steps_done,
    }


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        # Other jobs on the machine slow every figure down; this says how busy it was.
        "load_avg_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--sizes", type=int, nargs="+", default=list(DEFAULT_SIZES),
                   help="batch sizes (vehicles stepped together)")
    p.add_argument("--scenario", default="paper-room")
    p.add_argument("--beams", type=int, default=36)
    p.add_argument("--dt", type=float, default=0.5, help="decision period, s")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--min-time-s", type=float, default=0.4,
                   help="minimum duration of one repeat, s")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if any(n < 1 for n in args.sizes):
        p.error("--sizes must all be >= 1")
    if args.repeats < 1 or args.min_time_s <= 0 or args.dt <= 0:
        p.error("--repeats must be >= 1, --min-time-s and --dt > 0")

    lidar = LidarConfig(num_beams=args.beams)
    results = [
        measure(args.scenario, n, lidar, args.dt, args.repeats, args.min_time_s, args.seed)
        for n in args.sizes
    ]
    if args.json:
        print(json.dumps({"results": results, "machine": machine()}))
        return 0
    cols = ("num_envs", "vehicle_steps_per_s", "step_ms", "physics_ms", "lidar_cast_ms",
            "obstacle_distance_ms", "reset_ms", "physics_substeps_per_step")
    print(f"scenario {args.scenario}, {args.beams} beams, dt {args.dt} s, "
          f"median of {args.repeats} repeats; {machine()}")
    print("  ".join(f"{c:>22}" for c in cols))
    for r in results:
        print("  ".join(f"{r[c]:>22}" for c in cols))
    return 0


if __name__ == "__main__":
    sys.exit(main())
