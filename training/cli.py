"""The ``uavnav`` console script: one entry point, one subcommand per job.

Subcommands import their packages lazily, so ``uavnav fly`` on a companion computer never
imports torch, gymnasium or the simulator unless asked.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

Handler = Callable[[argparse.Namespace], int]
SHIELD_MIN_DISTANCE_M = 0.35  # autonomy.safety.SafetyConfig's default (checked in tests)


def _world_show(args: argparse.Namespace) -> int:
    from simvehicle.world import (
        BuildingConfig,
        ProceduralConfig,
        ScenarioError,
        generate_building,
        generate_room,
        load_scenario,
    )
    from simvehicle.world.plot import save_top_view

    try:
        if args.scenario.startswith("procedural-building:"):
            seed = int(args.scenario.split(":", 1)[1])
            scenario = generate_building(seed, BuildingConfig())
        elif args.scenario.startswith("procedural:"):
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
        help="built-in name (empty-room, paper-room), a TOML file, procedural:SEED or "
        "procedural-building:SEED",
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
    rllib = args.backend == "rllib"
    if not rllib and (args.address is not None or args.num_env_runners):
        print("error: --address and --num-env-runners need --backend rllib", file=sys.stderr)
        return 2
    if args.mode == "mavlink":
        return _train_mavlink(args)
    given = [f"--{a.replace('_', '-')}" for a in ("instances", "connect", "init", "n_steps",
                                                   "speed_factor", "sim_logs", "scenario")
             if getattr(args, a) is not None]
    if given:
        print(f"error: {', '.join(given)} need --mode mavlink", file=sys.stderr)
        return 2
    prefix = "rllib-" if rllib else ""
    out = args.out or f"runs/{prefix}{args.preset}-m{args.reward_model}-s{args.seed}"
    cfg = TrainConfig(preset=args.preset, reward_model=args.reward_model, seed=args.seed,
                      out_dir=out, max_iterations=args.max_iterations,
                      progress=not args.no_progress, checkpoint_every=args.checkpoint_every)
    if rllib:
        try:
            import ray  # noqa: F401

            from training.rllib_backend import RayConfig, RayUnavailableError, RLlibTrainer
        except ImportError:
            print("error: --backend rllib needs Ray RLlib: pip install 'uavnav[rllib]'",
                  file=sys.stderr)
            return 2
        try:
            trainer = RLlibTrainer(cfg, RayConfig(address=args.address,
                                                  num_env_runners=args.num_env_runners))
            with trainer:
                result = trainer.run()
        except (RayUnavailableError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    else:
        trainer = Trainer(cfg)
        result = trainer.run()
    from training.summary import write_run_summary

    summary = write_run_summary(trainer, result, eval_episodes=args.eval_episodes)
    print(json.dumps(summary["final"], indent=2))
    print(f"bundle: {result['bundle']}\nsummary: {summary['path']}")
    return 0


IN_THE_LOOP_STAGE_ITERATIONS = 10_000
"""The one stage of `train --mode mavlink --scenario`: ended by --max-iterations (or Ctrl-C)."""


def _train_mavlink(args: argparse.Namespace) -> int:
    """``uavnav train --mode mavlink``: PPO in the loop on K simulated vehicles."""
    import logging

    from autonomy.link import LinkError
    from autonomy.policy import PolicyBundleError
    from training.envs.mavlink_vec import InstanceFailure
    from training.simproc import SimProcessError
    from training.trainer import TrainConfig
    from training.trainer_mavlink import MavlinkTrainer, MavlinkTrainSettings

    if args.backend == "rllib":
        print("error: --mode mavlink trains with Stable-Baselines3 (--backend sb3)",
              file=sys.stderr)
        return 2
    logging.basicConfig(format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    logging.getLogger("uavnav.train").setLevel(logging.INFO)
    connect = tuple(args.connect or ())
    instances = args.instances if args.instances is not None else (len(connect) or 2)
    out = args.out or f"runs/mavlink-{args.preset}-m{args.reward_model}-s{args.seed}"
    try:
        settings = MavlinkTrainSettings(
            instances=instances, connect=connect,
            speed_factor=args.speed_factor if args.speed_factor is not None else 20.0,
            init_bundle=_resolve_bundle(args.init) if args.init else None,
            n_steps=args.n_steps, sim_log_dir=args.sim_logs)
        curriculum = None
        if args.scenario:  # one stage in these rooms instead of the preset's curriculum
            from simvehicle.world import ScenarioError
            from training.curriculum import Curriculum, Stage
            from training.envs.mavlink_env import room_pool

            try:
                room_pool(args.scenario)  # names the room it cannot find
            except ScenarioError as exc:
                raise ValueError(str(exc)) from None
            curriculum = Curriculum((Stage("in-the-loop", args.scenario,
                                           iterations=IN_THE_LOOP_STAGE_ITERATIONS),))
        cfg = TrainConfig(preset=args.preset, reward_model=args.reward_model, seed=args.seed,
                          out_dir=out, max_iterations=args.max_iterations,
                          progress=not args.no_progress, curriculum=curriculum)
        trainer = MavlinkTrainer(cfg, settings)
    except (PolicyBundleError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import signal

    def interrupted(signum, frame):  # SIGTERM as Ctrl-C: a checkpoint, the simulators stopped
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupted)
    try:
        result = trainer.run()
    except KeyboardInterrupt:
        return 130
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (LinkError, SimProcessError, InstanceFailure) as exc:
        print(f"error: in-the-loop training stopped: {exc}; the last checkpoint is in "
              f"{trainer.ckpt} (run the same command again to resume)", file=sys.stderr)
        return 3
    finally:
        signal.signal(signal.SIGTERM, previous)
    from training.summary import write_run_summary

    summary = write_run_summary(trainer, result, eval_episodes=args.eval_episodes)
    print(json.dumps(summary["final"], indent=2))
    print(f"bundle: {result['bundle']}\nsummary: {summary['path']}")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train", help="train a policy with PPO and the curriculum")
    t.add_argument("--preset", choices=["paper", "fast", "building", "holonomic",
                                        "holonomic-velocity"], default="fast",
                   help="paper: the study's setup; fast: our wall-clock settings (the bundled "
                   "policy); building: fast, then a local controller for the navigation layer "
                   "trained on route subgoals in buildings; holonomic: that for a multicopter "
                   "(body-frame velocities); holonomic-velocity: with the velocity in the "
                   "observation (docs/training.md)")
    t.add_argument("--reward-model", type=int, choices=[1, 2], default=2)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", help="run directory (default runs/PRESET-mMODEL-sSEED); an "
                   "existing run there is resumed from its last checkpoint")
    t.add_argument("--max-iterations", type=int, help="stop after this many iterations")
    t.add_argument("--checkpoint-every", type=int, default=10)
    t.add_argument("--eval-episodes", type=int, default=1000,
                   help="episodes per room of the final evaluation (0 = skip)")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--backend", choices=["sb3", "rllib"], default="sb3",
                   help="PPO engine: Stable-Baselines3 on this machine, or Ray RLlib (local "
                   "Ray instance, or a cluster with --address); needs uavnav[rllib]")
    t.add_argument("--address", help="rllib: join a running Ray cluster (`auto` or HOST:PORT) "
                   "instead of starting a local instance")
    t.add_argument("--num-env-runners", type=int, default=0,
                   help="rllib: sampling processes, the preset's vehicles split over them "
                   "(0 = sample in the driver)")
    t.add_argument("--mode", choices=["fast", "mavlink"], default="fast",
                   help="fast: the batched simulation; mavlink: in the loop, over MAVLink, on "
                   "K `uavnav sim --sim-control` vehicles in lockstep (docs/training.md)")
    t.add_argument("--instances", type=int, metavar="K",
                   help="mavlink: simulated vehicles (default 2, or one per --connect URL)")
    t.add_argument("--speed-factor", type=float, metavar="F",
                   help="mavlink: speed factor of the simulators started (default 20)")
    t.add_argument("--connect", nargs="+", action="extend", metavar="URL",
                   help="mavlink: use these running simulators (one URL per instance, e.g. "
                   "udpin://0.0.0.0:14540) instead of starting them")
    t.add_argument("--init", metavar="BUNDLE",
                   help="mavlink: start from this policy bundle's weights (`default` = the "
                   "bundled policy); its spec must match the run's")
    t.add_argument("--n-steps", type=int, metavar="N",
                   help="mavlink: steps per vehicle per iteration (default: the preset's "
                   "train batch / K)")
    t.add_argument("--scenario", metavar="SPEC",
                   help="mavlink: train in these rooms (built-in, procedural:A-B, pools as in "
                   "the fast env) as one stage, ended by --max-iterations, instead of the "
                   "preset's curriculum (fine-tuning); give it again to resume")
    t.add_argument("--sim-logs", metavar="DIR",
                   help="mavlink: keep the started simulators' output in DIR")
    t.set_defaults(handler=_train)


def _resolve_bundle(name: str) -> str:
    """``default`` / ``building`` / ``holonomic``: the bundled policies; else a bundle path."""
    from training.bundled import BUNDLED, bundled_path

    if name in BUNDLED:
        return str(bundled_path(name))
    return name


def _eval(args: argparse.Namespace) -> int:
    import logging

    from autonomy.link import LinkError
    from autonomy.navigation import NavigatorConfig
    from autonomy.policy import Policy, PolicyBundleError
    from autonomy.safety import SafetyConfig
    from simvehicle.world import ScenarioError
    from training.envs.config import NavEnvConfig
    from training.evaluate import evaluate, evaluate_mavlink
    from training.simproc import SimProcessError

    # the shield logs each intervention it starts; the summary counts them all
    logging.getLogger("uavnav.safety").setLevel(logging.WARNING if args.verbose else logging.ERROR)
    episodes = args.episodes if args.episodes is not None else (
        1000 if args.mode == "fast" else 50)
    if args.mcap and args.mode != "fast":
        print("error: --mcap records episodes of the fast evaluation; to record a flight over "
              "MAVLink, fly it with `uavnav fly --mcap FILE`", file=sys.stderr)
        return 2
    if args.mcap_episodes < 1:
        print(f"error: --mcap-episodes must be >= 1, got {args.mcap_episodes}", file=sys.stderr)
        return 2
    if args.fence == "room" and args.mode != "fast":
        print("error: --fence room is a fast-mode option (the in-the-loop evaluation's planner "
              "runs without a fence); drop it or use --mode fast", file=sys.stderr)
        return 2
    planners = {"off": [False], "on": [True], "both": [False, True]}[args.planner]
    results = {}
    try:
        policy = Policy.load(_resolve_bundle(args.bundle))
        spec = policy.spec
        shield_arg = args.shield if args.shield is not None else (
            "on" if spec.shield_in_training else "off")
        shields = {"off": [False], "on": [True], "both": [False, True]}[shield_arg]
        steps = args.max_episode_steps if args.max_episode_steps is not None else int(
            spec.raw.get("max_episode_steps", 300))
        cfg = NavEnvConfig(scenario=args.scenario,
                           reward_model=int(spec.raw.get("reward_model", 2)),
                           lidar_beams=spec.observation.num_beams,
                           lidar_range_m=spec.observation.max_range_m,
                           decision_period_s=spec.decision_period_s,
                           max_episode_steps=steps,
                           step_budget="fixed" if args.max_episode_steps is not None else "path",
                           people_per_400m2=args.people)
        combos = [(p, s) for p in planners for s in shields]
        for plan_on, on in combos:
            shield = SafetyConfig(min_distance_m=args.min_distance,
                                  decision_period_s=spec.decision_period_s) if on else None
            planner = NavigatorConfig() if plan_on else None
            keep = 12 if args.png and (plan_on, on) == combos[-1] else 0
            record = args.mcap if (plan_on, on) == combos[-1] else None
            if args.mode == "fast":
                res = evaluate(policy, cfg, episodes=episodes, seed=args.seed,
                               keep_trajectories=keep, progress=not args.no_progress, shield=shield,
                               planner=planner, spl=True, fence=args.fence == "room",
                               record_dir=record, record_episodes=args.mcap_episodes,
                               person_tracks=args.person_tracks)
                if record is not None:
                    print(f"recorded episodes 0-{min(args.mcap_episodes, episodes) - 1} to "
                          f"{record}/episode-K.mcap", file=sys.stderr)
            else:
                from training.envs.mavlink_env import MavlinkEnvConfig

                link = MavlinkEnvConfig(url=args.connect, speed_factor=args.speed_factor,
                                        shield=shield, planner=planner,
                                        people_per_400m2=args.people,
                                        track_people=args.people > 0,
                                        pause_between_steps=args.pause_between_steps)
                res = evaluate_mavlink(policy, cfg, episodes=episodes, seed=args.seed, link=link,
                                       keep_trajectories=keep, progress=not args.no_progress,
                                       spl=True)
                _warn_late_steps(res.details, args.speed_factor)
            key = "shield_on" if on else "shield_off"
            if len(planners) > 1:
                key = ("planner_on" if plan_on else "planner_off") + (
                    f"+{key}" if len(shields) > 1 else "")
            results[key] = res
    except (PolicyBundleError, ScenarioError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (LinkError, SimProcessError) as exc:
        print(f"error: in-the-loop evaluation failed: {exc}", file=sys.stderr)
        return 3
    last = list(results.values())[-1]
    if args.png:
        from training.envs.scenarios import resolve_scenarios
        from training.report import plot_trajectories

        plot_trajectories(resolve_scenarios(args.scenario)[0], last.trajectories, last.goals_ne_m,
                          args.png, title=f"{args.scenario}: goal rate {last.goal_rate:.1%}",
                          people=last.people_trajectories)
    if args.json:
        if len(results) == 1:
            print(json.dumps(last.to_json()))
        else:
            print(json.dumps({k: r.to_json() for k, r in results.items()}))
        return 0
    for key, res in results.items():
        t = res.mean_time_to_goal_s
        e = res.path_length_ratio
        extra = ""
        if res.spl is not None:
            extra += f"  SPL {res.spl:.3f}"
        if res.time_efficiency is not None:
            extra += f"  time efficiency {res.time_efficiency:.3f}"
        if res.unreachable_rate:
            extra += f"  unreachable {res.unreachable_rate:.1%}"
        if res.shield:
            extra += (f"  interventions {res.interventions or 'none'} in "
                     f"{res.episodes_with_intervention} episodes")
        if res.collision_by_person_rate:
            extra += f"  collision by a walker {res.collision_by_person_rate:.1%}"
        print(f"{args.scenario} [{res.mode}, {key.replace('_', ' ')}]: {res.episodes} episodes  "
              f"goal {res.goal_rate:.1%}  collision {res.collision_rate:.1%}  "
              f"timeout {res.timeout_rate:.1%}  "
              f"time to goal {t if t is None else f'{t:.1f} s'}  "
              f"path/straight line {e if e is None else f'{e:.3f}'}{extra}")
        budget = res.details.get("step_budget")
        if budget:
            how = (f"from the shortest path at {budget['budget_speed_m_s']:g} m/s, at least "
                   f"{budget['base_steps']}" if budget["mode"] == "path" else "fixed")
            print(f"  step budget ({how}): {budget['min_steps']}-{budget['max_steps']} "
                  f"decisions, median {budget['median_steps']:g}")
        people = res.details.get("people")
        if people:
            gap = people["min_gap_m_median"]
            print(f"  people: {people['walkers_median']:g} walkers per episode (median); "
                  f"collisions with a walker at the vehicle's fault "
                  f"{people['collision_with_person_at_fault_rate']:.1%}; least gap to a walker "
                  f"median {'-' if gap is None else f'{gap:.2f} m'}")
        motion = res.details.get("motion")
        if motion:
            print(f"  decisions: moving {motion['moving']:.0%}, turning in place "
                  f"{motion['turning_in_place']:.0%}, standing {motion['standing']:.0%}")
        for kind, row in res.by_layout.items():
            spl = "" if row["spl"] is None else f"  SPL {row['spl']:.3f}"
            if row.get("time_efficiency") is not None:
                spl += f"  time efficiency {row['time_efficiency']:.3f}"
            turn = (motion or {}).get("by_layout", {}).get(kind)
            turning = "" if turn is None else f"  turning in place {turn['turning_in_place']:.0%}"
            print(f"  {kind}: {row['episodes']} episodes  goal {row['goal_rate']:.1%}  "
                  f"collision {row['collision_rate']:.1%}  timeout {row['timeout_rate']:.1%}"
                  f"{spl}{turning}")
    if set(results) == {"shield_off", "shield_on"}:
        print(f"goal rate without shield {results['shield_off'].goal_rate:.1%}, "
              f"with shield {results['shield_on'].goal_rate:.1%}")
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("eval", help="evaluate a policy bundle (fast simulation or over MAVLink)")
    e.add_argument("bundle",
                   help="bundle directory, or `default` / `building` / `holonomic` (bundled)")
    e.add_argument("--scenario", default="paper-room",
                   help="built-in name, TOML file, procedural:A-B or procedural-building:A-B")
    e.add_argument("--mode", choices=["fast", "mavlink"], default="fast",
                   help="fast: the batched training simulation; mavlink: the runtime's link, "
                        "estimator and observation against `uavnav sim` over UDP")
    e.add_argument("--episodes", type=int,
                   help="episodes to run (default 1000 fast, 50 mavlink)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--shield", choices=["off", "on", "both"], default=None,
                   help="filter setpoints with the safety shield; both: evaluate without and "
                        "with it and print both goal rates (default: on for a bundle trained "
                        "with the shield in the loop, as `holonomic`, which leans on it; off "
                        "otherwise, as the study's evaluation)")
    e.add_argument("--min-distance", type=float, default=SHIELD_MIN_DISTANCE_M,
                   help="braking shield: the vehicle centre keeps this far from every obstacle "
                        f"the scan shows, m (default {SHIELD_MIN_DISTANCE_M})")
    e.add_argument("--speed-factor", type=float, default=10.0,
                   help="mavlink: simulated seconds per wall second of the simulator started "
                        "in the background (default 10)")
    e.add_argument("--connect", metavar="URL",
                   help="mavlink: fly a running `uavnav sim --sim-control` at this URL "
                        "(e.g. udpin://0.0.0.0:14540) instead of starting one")
    e.add_argument("--pause-between-steps", action="store_true",
                   help="mavlink: freeze the simulator between decisions, so that a machine "
                        "slower than the speed factor asks still decides on time")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--png", help="write a top view of some evaluation trajectories")
    e.add_argument("--mcap", metavar="DIR",
                   help="fast mode: record the first episodes as DIR/episode-K.mcap in "
                   "Foxglove's schemas (docs/recording.md); with --shield/--planner both, "
                   "those of the last combination")
    e.add_argument("--mcap-episodes", type=int, default=3, metavar="K",
                   help="how many episodes --mcap records (default 3)")
    e.add_argument("-v", "--verbose", action="store_true",
                   help="log every start of a shield intervention to stderr")
    e.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (stdout stays the report or JSON)")
    e.add_argument("--planner", choices=["off", "on", "both"], default="on",
                   help="the navigation layer (online map + global planner; the policy flies to "
                        "its subgoals): on (default), off (the policy alone), or both")
    e.add_argument("--fence", choices=["none", "room"], default="none",
                   help="fast mode, with the planner: room = the planner knows each room's "
                        "outer walls as its geofence (as `uavnav fly --geofence` gives it), so "
                        "it does not route round the outside of a building; none (default)")
    e.add_argument("--people", type=float, default=0.0, metavar="N",
                   help="N walkers per 400 m^2 of free floor walk every room, 0.5-1.5 m/s "
                        "with pauses, and the vehicle tracks them (default 0: each scenario's "
                        "own, none in the built-in rooms and families); collisions they cause "
                        "where the vehicle could not get away count apart (collision by a "
                        "walker). mavlink: the simulator started is `uavnav sim --people N` "
                        "(with --connect, start yours so)")
    e.add_argument("--person-tracks", choices=["tracked", "truth", "off"], default="tracked",
                   help="fast mode with --people and the shield: what the shield predicts "
                        "walkers from: tracked (default: each vehicle's tracker on its own "
                        "scans, as on the vehicle), truth (the walkers' true motion: the "
                        "shield's share of a result), off (only what the scan shows now)")
    e.add_argument("--max-episode-steps", type=int, metavar="N",
                   help="decisions before every episode times out (default: from the floor: "
                        "the bundle's 300 (150 s) at least, more where the episode's shortest "
                        "path on the true map needs it at 0.25 m/s on average)")
    e.set_defaults(handler=_eval)


LATE_STEP_WARNING_RATE = 0.01
"""In-the-loop evaluation warns when more than this share of steps came late."""


def _warn_late_steps(details: dict, speed_factor: float) -> None:
    """Say so on stderr when the machine did not keep up with the simulator's speed factor:
    late decisions fly on stale data, so the rates then measure the machine, not the policy."""
    late, steps = details.get("late_steps", 0), details.get("steps", 0)
    if steps and late / steps > LATE_STEP_WARNING_RATE:
        print(f"warning: {late} of {steps} steps ({late / steps:.1%}) came late: this machine "
              f"did not keep up with --speed-factor {speed_factor:g}; lower it or add "
              "--pause-between-steps", file=sys.stderr)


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
    f.add_argument("--floor-plan", metavar="SCENARIO",
                   help="the building's floor plan (a scenario: built-in name, TOML file, "
                        "procedural-building:N) in the local frame: goals outside it or in or "
                        "against its obstacles are refused before flight, and the geofence "
                        "defaults to its bounds")
    f.set_defaults(handler=_fly)


def _fly(args: argparse.Namespace) -> int:
    """``uavnav fly``: with ``--floor-plan``, check the goals against it first."""
    from autonomy import fly_cli

    if getattr(args, "floor_plan", None):
        from autonomy.config_file import ConfigError, merge_fly_args
        from simvehicle.world import ScenarioError
        from training.envs.scenarios import parse_spec, scenario_of

        try:
            entries = parse_spec(args.floor_plan)
            if len(entries) != 1:
                raise ScenarioError(f"--floor-plan {args.floor_plan!r} names "
                                    f"{len(entries)} rooms; give one")
            plan = scenario_of(entries[0])
            goals = fly_cli.load_goals(merge_fly_args(args))
            problems = floor_plan_problems(plan, goals)
        except (ScenarioError, ConfigError, ValueError) as exc:
            print(f"uavnav fly: {exc}", file=sys.stderr)
            return 2
        if problems:
            for p in problems:
                print(f"uavnav fly: refused: {p}", file=sys.stderr)
            return 2
        if args.geofence is None:
            args.geofence = (0.0, plan.size_n_m, 0.0, plan.size_e_m)
        if args.layout is None:  # the recording draws the plan
            from training.envs.scenarios import layout_drawing

            args.layout_drawing = layout_drawing(plan)
    return fly_cli.run(args)


def floor_plan_problems(plan, goals) -> list[str]:
    """Why each goal cannot be flown to in ``plan`` (room frame): outside the room, or
    closer to an obstacle than the vehicle radius (inside one included)."""
    import numpy as np

    out = []
    for k, (n, e) in enumerate(goals):
        if not (0.0 <= n <= plan.size_n_m and 0.0 <= e <= plan.size_e_m):
            out.append(f"goal {k} ({n:g}, {e:g}) m lies outside the floor plan {plan.name!r} "
                       f"(north 0-{plan.size_n_m:g} m, east 0-{plan.size_e_m:g} m)")
            continue
        c = float(plan.geometry.clearance(np.array([[n, e]]))[0])
        if c < plan.vehicle_radius_m:
            where = "inside an obstacle" if c < 0 else f"{c:.2f} m from an obstacle"
            out.append(f"goal {k} ({n:g}, {e:g}) m lies {where} of the floor plan "
                       f"{plan.name!r}: the vehicle (radius {plan.vehicle_radius_m:g} m) "
                       "cannot reach it; choose a point in free space")
    return out


def _add_replay(sub: argparse._SubParsersAction) -> None:
    from autonomy import replay_cli

    r = sub.add_parser("replay", help="replay a recorded flight (.tlog) through the runtime's "
                       "pipeline offline: estimator, decisions, against the autopilot's own")
    replay_cli.add_arguments(r)
    r.set_defaults(handler=replay_cli.run)


def _export(args: argparse.Namespace) -> int:
    from autonomy.policy import PolicyBundleError
    from training.export import export_bundle

    try:
        res = export_bundle(_resolve_bundle(args.bundle), args.out, force=args.force)
    except PolicyBundleError as exc:
        print(f"uavnav export: {exc}", file=sys.stderr)
        return 2
    print(f"uavnav export: wrote {', '.join(res.files)} to {res.out_dir}")
    if res.max_abs_logit_diff is None:
        print("uavnav export: onnxruntime is not installed here: the ONNX model was not run; "
              "the runtime checks it against the weights when it loads it")
    else:
        print(f"uavnav export: onnxruntime vs numpy on 1000 probe observations: max |logit "
              f"difference| {res.max_abs_logit_diff:.2g}, same actions: {res.same_actions}")
    return 0 if res.same_actions in (None, True) else 1


def _add_export(sub: argparse._SubParsersAction) -> None:
    x = sub.add_parser("export", help="export a policy bundle for a companion computer "
                       "(ONNX model, spec, SHA256SUMS)")
    x.add_argument("bundle",
                   help="bundle directory, or `default` / `building` / `holonomic` (bundled)")
    x.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="new (or empty) directory for the exported bundle")
    x.add_argument("--force", action="store_true",
                   help="replace the bundle files in a non-empty --out directory")
    x.set_defaults(handler=_export)


def _add_report(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("report", help="reproduction table (markdown) of training runs")
    r.add_argument("runs", nargs="+", help="run directories written by `uavnav train`")

    def handler(args: argparse.Namespace) -> int:
        from training.report import reproduction_table

        try:
            print(reproduction_table(args.runs))
        except (OSError, KeyError, ValueError) as exc:
            print(f"error: {exc} (is each path a finished `uavnav train` run?)", file=sys.stderr)
            return 2
        return 0

    r.set_defaults(handler=handler)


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
    _add_replay(sub)
    _add_export(sub)
    _add_report(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    return int(handler(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
