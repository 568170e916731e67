"""The ``uavnav`` console script: one entry point, one subcommand per job.

Subcommands import their packages lazily, so ``uavnav fly`` on a companion computer never
imports torch, gymnasium or the simulator unless asked.
"""

from __future__ import annotations

import argparse
import json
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


def _train(args: argparse.Namespace) -> int:
    import warnings

    from training.trainer import TrainConfig, Trainer

    warnings.filterwarnings("ignore", message=".*mini-batch size.*", category=UserWarning)
    out = args.out or f"runs/{args.preset}-m{args.reward_model}-s{args.seed}"
    cfg = TrainConfig(preset=args.preset, reward_model=args.reward_model, seed=args.seed,
                      out_dir=out, max_iterations=args.max_iterations,
                      progress=not args.no_progress, checkpoint_every=args.checkpoint_every)
    trainer = Trainer(cfg)
    result = trainer.run()
    from training.summary import write_run_summary

    summary = write_run_summary(trainer, result, eval_episodes=args.eval_episodes)
    print(json.dumps(summary["final"], indent=2))
    print(f"bundle: {result['bundle']}\nsummary: {summary['path']}")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train", help="train a policy with PPO and the curriculum")
    t.add_argument("--preset", choices=["paper", "fast"], default="fast")
    t.add_argument("--reward-model", type=int, choices=[1, 2], default=2)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", help="run directory (default runs/PRESET-mMODEL-sSEED); an "
                   "existing run there is resumed from its last checkpoint")
    t.add_argument("--max-iterations", type=int, help="stop after this many iterations")
    t.add_argument("--checkpoint-every", type=int, default=10)
    t.add_argument("--eval-episodes", type=int, default=1000,
                   help="episodes per room of the final evaluation (0 = skip)")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(handler=_train)


def _resolve_bundle(name: str) -> str:
    if name == "default":
        from training.bundled import default_bundle_path

        return str(default_bundle_path())
    return name


def _eval(args: argparse.Namespace) -> int:
    from autonomy.policy import Policy, PolicyBundleError
    from simvehicle.world import ScenarioError
    from training.envs.config import NavEnvConfig
    from training.evaluate import evaluate

    try:
        policy = Policy.load(_resolve_bundle(args.bundle))
        spec = policy.spec
        cfg = NavEnvConfig(scenario=args.scenario,
                           reward_model=int(spec.raw.get("reward_model", 2)),
                           lidar_beams=spec.observation.num_beams,
                           lidar_range_m=spec.observation.max_range_m,
                           decision_period_s=spec.decision_period_s,
                           max_episode_steps=int(spec.raw.get("max_episode_steps", 300)))
        res = evaluate(policy, cfg, episodes=args.episodes, seed=args.seed,
                       keep_trajectories=12 if args.png else 0, progress=not args.json)
    except (PolicyBundleError, ScenarioError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.png:
        from training.envs.scenarios import resolve_scenarios
        from training.report import plot_trajectories

        plot_trajectories(resolve_scenarios(args.scenario)[0], res.trajectories, res.goals_ne_m,
                          args.png, title=f"{args.scenario}: goal rate {res.goal_rate:.1%}")
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        t = res.mean_time_to_goal_s
        e = res.path_efficiency
        print(f"{args.scenario}: {res.episodes} episodes  goal {res.goal_rate:.1%}  "
              f"collision {res.collision_rate:.1%}  timeout {res.timeout_rate:.1%}  "
              f"time to goal {t if t is None else f'{t:.1f} s'}  "
              f"path efficiency {e if e is None else f'{e:.3f}'}")
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("eval", help="evaluate a policy bundle (fast batched simulation)")
    e.add_argument("bundle", help="bundle directory, or `default` for the bundled policy")
    e.add_argument("--scenario", default="paper-room",
                   help="built-in name, TOML file, or procedural:A-B")
    e.add_argument("--episodes", type=int, default=1000)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--png", help="write a top view of some evaluation trajectories")
    e.set_defaults(handler=_eval)


def _add_demo(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("demo", help="fly the bundled policy through a tour of goals")
    d.add_argument("--bundle", help="policy bundle (default: the bundled policy)")
    d.add_argument("--out", default="runs/demo", help="where to write the PNG and flight log")
    d.add_argument("--fast", action="store_true",
                   help="fly the tour in the batched training simulation, not over MAVLink")
    d.add_argument("--speed-factor", type=float, default=10.0,
                   help="simulated seconds per wall second of the background simulator")

    def handler(args: argparse.Namespace) -> int:
        from training.demo import main_demo

        return main_demo(args)

    d.set_defaults(handler=handler)


def _add_fly(sub: argparse._SubParsersAction) -> None:
    from autonomy import fly_cli

    f = sub.add_parser("fly", help="fly a policy bundle over MAVLink (simulator, SITL, real)")
    fly_cli.add_arguments(f)
    f.set_defaults(handler=fly_cli.run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavnav",
        description="Indoor UAV autonomy: simulated PX4-like vehicle, policy runtime, training.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_world(sub)
    _add_sim(sub)
    _add_train(sub)
    _add_eval(sub)
    _add_demo(sub)
    _add_fly(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    return int(handler(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
