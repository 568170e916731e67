"""The ``uavnav`` console script: one entry point, one subcommand per job.

Subcommands import their packages lazily, so ``uavnav fly`` on a companion computer never
imports torch, gymnasium or the simulator unless asked.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]


def _world_show(args: argparse.Namespace) -> int:
    from simvehicle.world import ProceduralConfig, ScenarioError, generate_room, load_scenario
    from simvehicle.world.plot import save_top_view

    try:
        if args.scenario.startswith("procedural:"):
            seed = int(args.scenario.split(":", 1)[1])
            scenario = generate_room(ProceduralConfig(), seed=seed)
        else:
            scenario = load_scenario(args.scenario)
    except (ScenarioError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    n_obs = len(scenario.boxes) + len(scenario.cylinders)
    print(
        f"{scenario.name}: {scenario.size_n_m:g} m x {scenario.size_e_m:g} m, {n_obs} obstacles, "
        f"{len(scenario.points_ne)} candidate points, altitude {scenario.altitude_m:g} m"
    )
    if args.png:
        out = save_top_view(scenario, args.png)
        print(f"wrote {out}")
    if args.toml:
        print(scenario.to_toml())
    return 0


def _add_world(sub: argparse._SubParsersAction) -> None:
    world = sub.add_parser("world", help="inspect scenarios (rooms, obstacles, points)")
    wsub = world.add_subparsers(dest="world_cmd", required=True)
    show = wsub.add_parser("show", help="describe a scenario and draw its top view")
    show.add_argument(
        "scenario",
        help="built-in name (empty-room, paper-room), a TOML file, or procedural:SEED",
    )
    show.add_argument("--png", help="write a top-view PNG here")
    show.add_argument("--toml", action="store_true", help="print the scenario as TOML")
    show.set_defaults(handler=_world_show)


def _add_sim(sub: argparse._SubParsersAction) -> None:
    try:
        from simvehicle import sim_cli
    except ImportError:  # the simulator's transport is not part of this install
        return
    sim = sub.add_parser("sim", help="run simulated PX4-like vehicles on MAVLink/UDP")
    sim_cli.add_arguments(sim)
    sim.set_defaults(handler=sim_cli.run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavnav",
        description="Indoor UAV autonomy: simulated PX4-like vehicle, policy runtime, training.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_world(sub)
    _add_sim(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    return int(handler(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
