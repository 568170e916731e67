"""Estimator cost: wall time per message and CPU per simulated second at PX4's rates.

Feeds ``VehicleEstimator`` a seeded synthetic flight (1 m/s, turning at 1/6 rad/s) as PX4's
API link sends it: LOCAL_POSITION_NED at 30 Hz and ATTITUDE at 100 Hz with white noise.
Each configuration runs ``--repeats`` times over ``--duration-s`` simulated seconds; the
figures are medians over the repeats:

* ``us_per_update``: wall microseconds per fused (or gated) message of each kind;
* ``cpu_s_per_sim_s``: wall seconds spent in the estimator per simulated second, i.e. the
  share of a core it needs at speed factor 1 (multiply by the speed factor);
* ``decimated_share``: ATTITUDE messages skipped by ``attitude_fusion_interval_s``.

    .venv/bin/python bench/estimator.py            # table
    .venv/bin/python bench/estimator.py --json     # one JSON object {"results": [...]}
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(REPO_ROOT))

from autonomy.estimator import EstimatorConfig, VehicleEstimator  # noqa: E402

POS_HZ, ATT_HZ = 30.0, 100.0
SPEED_M_S, YAW_RATE_RAD_S = 1.0, 1.0 / 6.0


def _messages(duration_s: float, seed: int) -> list[tuple[float, str, tuple[float, ...]]]:
    """Time-ordered (t_s, kind, values) of the synthetic flight."""
    rng = np.random.default_rng(seed)
    out = []
    for hz, kind in ((POS_HZ, "pos"), (ATT_HZ, "att")):
        for t in np.arange(0.0, duration_s, 1.0 / hz) + rng.uniform(0.0, 1.0 / hz):
            yaw = YAW_RATE_RAD_S * t
            if kind == "pos":
                r = SPEED_M_S / YAW_RATE_RAD_S  # circle of radius r
                vals = (r * math.sin(yaw), r * (1 - math.cos(yaw)),
                        SPEED_M_S * math.cos(yaw), SPEED_M_S * math.sin(yaw))
                noise = rng.normal(0.0, 0.1, 4)
            else:
                vals = (math.remainder(yaw, 2 * math.pi), YAW_RATE_RAD_S)
                noise = rng.normal(0.0, [0.03, 0.02])
            out.append((float(t), kind, tuple(float(v) for v in np.add(vals, noise))))
    return sorted(out)


def run_once(interval_s: float, duration_s: float, seed: int, states: int = 8) -> dict:
    """``states`` 8: the default filter (velocity-error states); 6: without them."""
    cfg = EstimatorConfig(attitude_fusion_interval_s=interval_s)
    if states == 6:
        cfg = EstimatorConfig(attitude_fusion_interval_s=interval_s,
                              reported_velocity_error_std_m_s=0.0)
    est = VehicleEstimator(cfg)
    spent = {"pos": 0.0, "att": 0.0}
    taken = {"pos": 0, "att": 0}
    att_total = 0
    for t, kind, vals in _messages(duration_s, seed):
        t0 = time.perf_counter()
        if kind == "pos":
            res = est.update_local_position(t, *vals)
        else:
            res = est.update_attitude(t, *vals)
            att_total += 1
        spent[kind] += time.perf_counter() - t0
        if res.status in ("fused", "gated"):
            taken[kind] += 1
    return {
        "us_per_update": {k: 1e6 * spent[k] / max(taken[k], 1) for k in spent},
        "cpu_s_per_sim_s": sum(spent.values()) / duration_s,
        "decimated_share": est.stats.decimated / max(att_total, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    results = []
    for states, interval in ((8, 0.0), (8, EstimatorConfig().attitude_fusion_interval_s),
                             (6, EstimatorConfig().attitude_fusion_interval_s)):
        runs = [run_once(interval, args.duration_s, args.seed + k, states)
                for k in range(args.repeats)]
        results.append({
            "states": states, "attitude_fusion_interval_s": interval,
            "us_per_update": {k: float(np.median([r["us_per_update"][k] for r in runs]))
                              for k in ("pos", "att")},
            "cpu_s_per_sim_s": float(np.median([r["cpu_s_per_sim_s"] for r in runs])),
            "decimated_share": float(np.median([r["decimated_share"] for r in runs])),
        })
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(),
                          "duration_s": args.duration_s, "repeats": args.repeats,
                          "results": results}))
        return 0
    print(f"{'states':>6} {'interval s':>10} {'us/pos':>8} {'us/att':>8} {'core share at 1x':>17} "
          f"{'decimated':>10}")
    for r in results:
        print(f"{r['states']:>6} {r['attitude_fusion_interval_s']:>10.2f} {r['us_per_update']['pos']:>8.0f} "
              f"{r['us_per_update']['att']:>8.0f} {r['cpu_s_per_sim_s']:>17.3f} "
              f"{r['decimated_share']:>10.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
