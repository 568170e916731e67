"""``uavnav replay TLOG``: a recorded flight through the runtime's pipeline, offline.

Reads the telemetry log a flight wrote (``uavnav fly --log DIR`` writes DIR/telemetry.tlog
and DIR/flight.jsonl), replays it through the estimator, observation, policy and safety
shield on the recorded clock, and reports gate rejections, re-initialisations, health over
time, the estimate against the autopilot's own, NIS per message type, and the decisions it
would take next to the logged ones (see :mod:`autonomy.replay`). Exit code 0 = replayed,
2 = bad input (unreadable or damaged tlog, bad flight log, bundle refused); nothing is
written when the input is bad.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from autonomy.config_file import ConfigError, FlyConfig, load_fly_config
from autonomy.estimator import EstimatorConfig
from autonomy.fly_cli import goal_arg, resolve_bundle
from autonomy.link.tlog import read_tlog
from autonomy.policy import Policy, PolicyBundleError
from autonomy.replay import plot_replay, read_flight_log, replay
from autonomy.runtime import FLIGHT_LOG, RuntimeConfig
from autonomy.safety import SafetyShield


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("tlog", type=Path, help="telemetry log (.tlog) of the flight")
    parser.add_argument("--bundle", default="default",
                        help="policy bundle that takes the decisions ('default' = the bundled "
                             "policy; 'none' = estimator only)")
    parser.add_argument("--flight-log", type=Path, metavar="FILE",
                        help=f"the flight's decision log (default: {FLIGHT_LOG} beside TLOG, "
                             "if there): decisions are taken at its times and compared")
    parser.add_argument("--goal", type=goal_arg, action="append", default=[], metavar="N,E",
                        help="goal (local NED, m), repeatable; default: the flight log's goals")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="TOML runtime config of the flight (safety limits, goal radius)")
    parser.add_argument("--six-state", action="store_true",
                        help="replay with the estimator that does not model the autopilot's "
                             "velocity error (as the runtime was before it did)")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="take a damaged record as the end of the log instead of an error")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--mcap", type=Path, metavar="FILE",
                        help="write the replayed flight in Foxglove's schemas to this MCAP "
                             "file (scan, estimate, setpoints, shield; the flight log's plan and "
                             "maps when there is one; docs/recording.md)")
    parser.add_argument("--png", type=Path, metavar="FILE",
                        help="plot the estimate against the autopilot's, with rejection times")


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def with_flight_plan(records: list[dict], flight: list[dict]) -> list[dict]:
    """The replay's records with what the flown runtime knew that a replay does not
    recompute: the planner's state of each decision (matched by vehicle time) and its map
    snapshots, in time order."""
    plans = {r["t_s"]: r["planner"] for r in flight if "event" not in r and "planner" in r}
    maps = [r for r in flight if r.get("event") == "planner map"]
    out = [dict(r, planner=plans[r["t_s"]]) if "event" not in r and r.get("t_s") in plans
           else r for r in records]
    return sorted(out + maps, key=lambda r: r.get("t_s") or 0.0)


def run(args: argparse.Namespace) -> int:
    try:
        tlog = read_tlog(args.tlog, allow_truncated=args.allow_truncated)
        flight_path = args.flight_log
        if flight_path is None and (args.tlog.parent / FLIGHT_LOG).is_file():
            flight_path = args.tlog.parent / FLIGHT_LOG
        flight = read_flight_log(flight_path) if flight_path is not None else None
        cfg = load_fly_config(args.config) if args.config is not None else FlyConfig()
        policy = None
        if args.bundle != "none":
            policy = Policy.load(resolve_bundle(args.bundle))
        estimator = EstimatorConfig(reported_velocity_error_std_m_s=0.0) if args.six_state \
            else EstimatorConfig()
        report = replay(
            tlog, policy, list(args.goal) or None, flight_log=flight,
            estimator_config=estimator, shield=SafetyShield(cfg.safety),
            runtime_config=RuntimeConfig(goal_radius_m=cfg.goal_radius_m,
                                         max_flight_s=cfg.max_flight_s),
        )
    except (ValueError, PolicyBundleError, ConfigError) as exc:
        print(f"uavnav replay: {exc}", file=sys.stderr)
        return 2
    if tlog.truncated_at is not None:
        print(f"uavnav replay: the log ends in a damaged record at byte offset "
              f"{tlog.truncated_at} ({tlog.truncation_reason}); replayed the "
              f"{len(tlog.messages)} messages before it", file=sys.stderr)
    if args.png is not None:
        plot_replay(report, args.png)
    if args.mcap is not None:
        from autonomy.recording import record_flight_log

        counts = record_flight_log(with_flight_plan(report.records, flight or []), args.mcap)
        print(f"recording: {args.mcap} ({sum(counts.values())} messages)",
              file=sys.stderr if args.json else sys.stdout)  # --json: stdout stays JSON
    if args.json:
        print(json.dumps(_finite(report.to_json()), indent=1))
    else:
        print(report.summary())
        if args.png is not None:
            print(f"plot: {args.png}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="uavnav replay", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
