"""``uavnav fly BUNDLE``: fly a policy bundle through the goals over MAVLink.

``add_arguments(parser)`` fills an argparse parser, ``run(args) -> int`` executes it (exit
code 0 = all goals reached, 1 = flight ended otherwise, 2 = bad input / refused bundle,
3 = link problem, 130 = interrupted). ``default`` / ``building`` as BUNDLE mean the bundles
shipped in the repository's ``training/bundled/``.

``--config FILE`` reads a TOML runtime config (:mod:`autonomy.config_file`); flags given on
the command line override it. Options left unset are None here and take their value from
the file, else from :class:`autonomy.config_file.FlyConfig`'s defaults.

Ctrl-C (SIGINT) or SIGTERM: the setpoint goes to zero, the vehicle is switched to Hold, then
commanded to land, then the program exits (130). The handlers are installed explicitly, so
this holds also where the process was started with SIGINT ignored (a background job of a
non-interactive shell). A second signal while hold and land are under way only reports that.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import signal
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

from autonomy.config_file import INFERENCE_CHOICES, ConfigError, FlyConfig, merge_fly_args
from autonomy.link import BACKENDS, LinkError, check_url, open_link
from autonomy.navigation import Navigator
from autonomy.policy import RUNTIME_OBSERVATIONS, Policy, PolicyBundleError, choose_backend
from autonomy.runtime import TLOG, GoalError, PolicyRuntime, RuntimeConfig
from autonomy.safety import SafetyShield

FLIGHT_MCAP = "flight.mcap"
DEFAULT_BUNDLE = Path(__file__).resolve().parents[1] / "training" / "bundled" / "default"


def goal_arg(text: str) -> tuple[float, float]:
    try:
        n, e = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--goal expects N,E in metres (local NED), got {text!r}") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise argparse.ArgumentTypeError(f"--goal {text!r} must be finite")
    return n, e


def _fence(text: str) -> tuple[float, float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(
            f"--geofence expects N_MIN,N_MAX,E_MIN,E_MAX in metres, got {text!r}")
    return vals  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags; every default in the help text is read from :class:`FlyConfig`."""
    d = FlyConfig()
    parser.add_argument("bundle", nargs="?",
                        help="policy bundle directory, 'default', 'building' or 'holonomic' "
                             "(else [policy] bundle of --config)")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="TOML runtime config (see deploy/runtime.example.toml); "
                             "command-line flags override it")
    parser.add_argument("--inference", choices=INFERENCE_CHOICES,
                        help="policy inference library (default auto: torch if installed, "
                             "else onnx for an exported bundle, else numpy)")
    parser.add_argument("--connect",
                        help="udpin://HOST:PORT, udpout://HOST:PORT or serial://DEVICE:BAUD "
                             f"(default {d.connect}, PX4 SITL's offboard port)")
    parser.add_argument("--goal", type=goal_arg, action="append", default=[], metavar="N,E",
                        help="goal in the local NED frame (m); repeat for several, flown in order")
    parser.add_argument("--mission", type=Path, metavar="FILE",
                        help="TOML or JSON file with goals = [[N, E], ...] (after any --goal)")
    parser.add_argument("--takeoff", action=argparse.BooleanOptionalAction,
                        help="arm and take off first")
    parser.add_argument("--land-at-end", action=argparse.BooleanOptionalAction,
                        help="land after the last goal")
    parser.add_argument("--log", type=Path, metavar="DIR",
                        help="write flight.jsonl and telemetry.tlog here")
    parser.add_argument("--backend", choices=BACKENDS, default="pymavlink",
                        help="vehicle link: pymavlink (default) or mavsdk (MAVSDK native binding; "
                             "no signing)")
    parser.add_argument("--goal-radius", type=float, metavar="M",
                        help=f"goal reached within this distance (default {d.goal_radius_m:g})")
    parser.add_argument("--min-distance", type=float, metavar="M",
                        help="braking shield: the vehicle centre keeps this far from every "
                             f"obstacle the scan shows (default {d.safety.min_distance_m:g})")
    parser.add_argument("--geofence", type=_fence, metavar="N_MIN,N_MAX,E_MIN,E_MAX",
                        help="room bounds in metres (local NED)")
    parser.add_argument("--link-loss-action", choices=("hold", "land"),
                        help=f"default {d.safety.link_loss_action}")
    parser.add_argument("--max-flight", type=float, metavar="S",
                        help=f"give up after this many vehicle seconds (default {d.max_flight_s:g})")
    parser.add_argument("--decision-period", type=float, metavar="S",
                        help="refuse the bundle unless it was trained with this period")
    parser.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key (64 hex digits)")
    parser.add_argument("--signing-key-file", type=Path, metavar="FILE",
                        help="file holding the signing key as 64 hex digits")
    parser.add_argument("--connect-timeout", type=float, metavar="S",
                        help=f"wall seconds to wait for a heartbeat (default {d.connect_timeout_s:g})")
    parser.add_argument("--planner", choices=("on", "off"),
                        help="online map + global planner; the policy flies to its subgoals "
                             f"(default {'on' if d.planner else 'off'})")
    parser.add_argument("--track-people", choices=("on", "off"),
                        help="track moving obstacles (people) in the scan: the shield predicts "
                             "them and yields or steps aside, the map leaves them out "
                             f"(default {'on' if d.track_people else 'off'})")
    parser.add_argument("--png", type=Path, metavar="FILE",
                        help="after the flight, draw the map, the planned path and the "
                             "trajectory here (with the planner)")
    parser.add_argument("--mcap", metavar="FILE|off",
                        help="record the flight in Foxglove's schemas to this MCAP file "
                             "(default: flight.mcap in the --log directory; off: none; "
                             "docs/recording.md)")
    parser.add_argument("--view", type=int, nargs="?", const=8765, metavar="PORT",
                        help="serve the live view (Foxglove WebSocket protocol) on this port "
                             "(default 8765 when given without one); open it in Foxglove or "
                             "Lichtblick: ws://HOST:PORT")
    parser.add_argument("--view-host", metavar="ADDR",
                        help=f"address the live view binds to (default {d.view_host}, this "
                             "machine only; 0.0.0.0 lets other machines connect)")
    parser.add_argument("--layout", type=Path, metavar="FILE",
                        help="a drawing of the floor for the recording (JSON: size_ne_m, "
                             "boxes, cylinders; docs/recording.md)")


def load_goals(args: argparse.Namespace) -> list[tuple[float, float]]:
    goals = list(args.goal)
    if args.mission is not None:
        try:
            text = args.mission.read_text()
            data = json.loads(text) if args.mission.suffix == ".json" else tomllib.loads(text)
        except (OSError, ValueError) as exc:
            raise ValueError(f"--mission {args.mission}: cannot read: {exc}") from None
        raw = data.get("goals") if isinstance(data, dict) else None
        if not isinstance(raw, list):
            raise ValueError(f"--mission {args.mission}: needs goals = [[N, E], ...]")
        for g in raw:
            if not (isinstance(g, list | tuple) and len(g) == 2):
                raise ValueError(f"--mission {args.mission}: goal {g!r} is not [N, E]")
            goals.append((float(g[0]), float(g[1])))
    if not goals:
        raise ValueError("no goals: pass --goal N,E (repeatable) or --mission FILE")
    return goals


def check_goals_in_fence(goals: list[tuple[float, float]], safety) -> None:
    """A goal outside the geofence (the room's bounds) is refused before flight."""
    lo_n, hi_n, lo_e, hi_e = (safety.north_min_m, safety.north_max_m, safety.east_min_m,
                              safety.east_max_m)
    if None in (lo_n, hi_n, lo_e, hi_e):
        return
    for k, (n, e) in enumerate(goals):
        if not (lo_n <= n <= hi_n and lo_e <= e <= hi_e):
            raise ValueError(f"goal {k} ({n:g}, {e:g}) m lies outside the geofence (room "
                             f"bounds) north [{lo_n:g}, {hi_n:g}] east [{lo_e:g}, {hi_e:g}] m: "
                             "choose a goal inside the room or widen --geofence")


def resolve_bundle(name: str) -> Path:
    """``default`` (the paper-room policy), ``building`` (the paper's table trained as the
    navigation layer's local controller) or ``holonomic`` (the multicopter's local
    controller: sideways, backwards, fast turns) name the bundles shipped in the
    repository; else a path."""
    if name in ("default", "building", "holonomic"):
        path = DEFAULT_BUNDLE.parent / name
        if not path.is_dir():
            raise PolicyBundleError(
                f"no {name} bundle is installed; train one with `uavnav train` and pass its "
                "bundle directory")
        return path
    return Path(name)


def _cancel_on_signals(task: asyncio.Task) -> None:
    """SIGINT and SIGTERM cancel the flight task once (it then sends hold, then land).

    asyncio's own Ctrl-C handling is not relied on: it is installed only when SIGINT still
    has Python's default handler, which a process started in the background by a
    non-interactive shell does not have (SIGINT is inherited as ignored there).
    """
    loop = asyncio.get_running_loop()
    fired: list[int] = []

    def on_signal(signum: int) -> None:
        if fired:
            print(f"uavnav fly: {signal.Signals(signum).name} again: hold and land are under "
                  "way", file=sys.stderr, flush=True)
            return
        fired.append(signum)
        task.cancel()

    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(signum, on_signal, signum)
        except (NotImplementedError, RuntimeError, ValueError):  # no POSIX signals here
            pass


def mcap_path(args: argparse.Namespace) -> Path | None:
    """The MCAP file to write: ``--mcap FILE``, none for ``--mcap off``, else flight.mcap in
    the ``--log`` directory (none without one)."""
    mcap = getattr(args, "mcap", None)
    if mcap is not None:
        return None if mcap == "off" else Path(mcap)
    return args.log / FLIGHT_MCAP if getattr(args, "log", None) is not None else None


def read_layout(path: Path | None) -> dict | None:
    """A ``--layout`` JSON drawing (see :func:`autonomy.recording.messages.layout_scene`)."""
    if path is None:
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--layout {path}: cannot read: {exc}") from None
    if not isinstance(data, dict) or not set(data) <= {"size_ne_m", "boxes", "cylinders"}:
        raise ValueError(f"--layout {path}: expected an object with size_ne_m [N, E], boxes "
                         "[[n, e, size_n, size_e, yaw_deg], ...] and cylinders [[n, e, r], ...]")
    for key, width in (("boxes", (4, 5)), ("cylinders", (3,))):
        for k, item in enumerate(data.get(key, [])):
            if not (isinstance(item, list) and len(item) in width
                    and all(isinstance(v, int | float) and math.isfinite(v) for v in item)):
                raise ValueError(f"--layout {path}: {key}[{k}] = {item!r} is not a list of "
                                 f"{' or '.join(map(str, width))} finite numbers")
    return data


def make_recorder(args: argparse.Namespace, goals):
    """The flight's recorder (None when neither an MCAP file nor a live view is asked)."""
    path, port = mcap_path(args), getattr(args, "view", None)
    if path is None and port is None:
        return None
    from autonomy.recording import Recorder, RecorderConfig

    return Recorder(RecorderConfig(mcap_path=path, view_port=port,
                                   view_host=getattr(args, "view_host", None) or "127.0.0.1"),
                    goals_ne_m=goals, layout=getattr(args, "layout_drawing", None))


def make_navigator(args: argparse.Namespace) -> Navigator | None:
    """The navigation layer of a merged ``args`` (None with ``--planner off``); the
    geofence, when given, also bounds the planner (no routes round a building's outside)."""
    if args.planner != "on":
        return None
    nav_cfg = args.config.navigation
    navigator = Navigator(replace(nav_cfg, goal_radius_m=args.goal_radius,
                                  planner=replace(nav_cfg.planner)))
    s = args.safety
    if s.north_min_m is not None:
        navigator.set_fence((s.north_min_m, s.north_max_m, s.east_min_m, s.east_max_m))
    return navigator


async def fly(args: argparse.Namespace, policy: Policy, goals: list[tuple[float, float]]) -> int:
    task = asyncio.current_task()
    if task is not None:
        _cancel_on_signals(task)
    try:
        recorder = make_recorder(args, goals)
    except ValueError as exc:
        print(f"uavnav fly: {exc}", file=sys.stderr)
        return 2
    try:
        return await _fly(args, policy, goals, recorder)
    finally:
        if recorder is not None:
            recorder.close()
            if recorder.config.mcap_path is not None:
                print(f"uavnav fly: recorded {sum(recorder.counts.values())} messages to "
                      f"{recorder.config.mcap_path}"
                      + (f" ({recorder.dropped} dropped)" if recorder.dropped else ""))


async def _fly(args: argparse.Namespace, policy: Policy, goals: list[tuple[float, float]],
               recorder) -> int:
    key = bytes.fromhex(args.signing_key) if args.signing_key else None
    tlog = args.log / TLOG if args.log is not None else None
    link = open_link(args.connect, args.backend, signing_key=key, tlog_path=tlog)
    shield = SafetyShield(args.safety)
    config = RuntimeConfig(goal_radius_m=args.goal_radius, max_flight_s=args.max_flight)
    try:
        await link.connect(args.connect_timeout)
    except asyncio.CancelledError:
        await link.close()
        print("uavnav fly: interrupted before the link was up; nothing was sent",
              file=sys.stderr)
        return 130
    navigator = make_navigator(args)
    if recorder is not None and recorder.view_url is not None:
        print(f"uavnav fly: live view on {recorder.view_url} (Foxglove / Lichtblick: open "
              "connection, Foxglove WebSocket)", flush=True)
    tracker = None
    if getattr(args, "track_people", "on") == "on":
        from autonomy.perception import MovingObstacleTracker

        tracker = MovingObstacleTracker()
    runtime = PolicyRuntime(link, policy, goals, shield=shield, config=config, log_dir=args.log,
                            navigator=navigator, recorder=recorder, tracker=tracker)
    try:
        result = await runtime.run(takeoff=args.takeoff, land_at_end=args.land_at_end)
        print(f"uavnav fly: {result.status}: {result.goals_reached}/{len(goals)} goals, "
              f"{result.decisions} decisions, interventions {result.interventions}")
        if args.png is not None and navigator is not None:
            from autonomy.navigation.plot import plot_navigation

            out = plot_navigation(navigator.snapshot(), runtime.trajectory, goals, args.png,
                                  title=f"uavnav fly: {result.status}")
            print(f"uavnav fly: wrote {out}")
        return 0 if result.status == "goals_reached" else 1
    except GoalError as exc:
        print(f"uavnav fly: {exc}", file=sys.stderr)
        return 2
    except asyncio.CancelledError:
        print("uavnav fly: interrupted: hold, then land", file=sys.stderr)
        link.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        for step in (link.hold, link.land):
            try:
                await step()
            except LinkError as exc:
                print(f"uavnav fly: {step.__name__} failed: {exc}", file=sys.stderr)
        return 130
    finally:
        await link.close()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        args = merge_fly_args(args)
        goals = load_goals(args)
        if args.signing_key is not None and len(bytes.fromhex(args.signing_key)) != 32:
            raise ValueError("--signing-key must be 64 hex digits (32 bytes)")
        check_url(args.connect, args.backend)
        check_goals_in_fence(goals, args.safety)
        args.layout_drawing = read_layout(args.layout) if getattr(args, "layout", None) \
            else getattr(args, "layout_drawing", None)
        bundle = resolve_bundle(args.bundle)
        inference, why = choose_backend(args.inference, bundle)
        policy = Policy.load(bundle, expect_observation=RUNTIME_OBSERVATIONS,
                             expect_decision_period_s=args.decision_period, backend=inference)
        print(f"uavnav fly: policy {bundle} ({policy.spec.observation.size()} inputs, "
              f"inference {policy.backend}: {why})", flush=True)
    except (ValueError, PolicyBundleError, ConfigError) as exc:
        print(f"uavnav fly: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(fly(args, policy, goals))
    except (KeyboardInterrupt, asyncio.CancelledError):
        return 130
    except (LinkError, ValueError) as exc:
        print(f"uavnav fly: {exc}", file=sys.stderr)
        return 3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="uavnav fly", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
