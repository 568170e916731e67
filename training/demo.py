"""``uavnav demo``: the bundled policy flies a tour of goals through paper-room, then through
the door of a building layout with the planner.

By default the simulated vehicle runs as `uavnav sim` in the background and the policy
runtime flies it over real UDP, exactly as it would fly PX4 SITL; ``--fast`` flies the same
tour in the batched training simulation instead.

Each flight is also recorded in Foxglove's schemas (``flight.mcap``, with the room drawn:
docs/recording.md). Goals are flown in order from where the previous leg ended, several of them behind
obstacles. Over MAVLink the runtime flies with its navigation layer (online map + global
planner, as ``uavnav fly`` does by default); a second flight in ``cross-wall`` (a wall across
the room, one 2 m door 17 m off the straight line) goes from (5, 5) to (25, 5) behind the
wall and draws the map, the planned path and the trajectory (``door.png``). Prints a table per goal (reached, time, path length, interventions) and the goal
rate, writes a top-view trajectory PNG and a JSONL flight log, and exits 0 when every goal
was reached.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

# Start at point 0 (south-west corner); the tour crosses the room, passing the central
# block, both wall segments and the crate.
DEMO_START_NE_M = (3.0, 3.0)
DEMO_GOALS_NE_M = ((27.0, 27.0), (3.0, 27.0), (27.0, 3.0), (15.0, 27.0), (3.0, 15.0),
                   (27.0, 15.0), (3.0, 3.0))


def run_fast_demo(bundle: str, out_dir: str, scenario: str = "paper-room",
                  max_leg_steps: int = 300) -> int:
    from autonomy.policy import Policy
    from training.envs.config import NavEnvConfig
    from training.envs.core import BatchedNavSim
    from training.report import plot_trajectories

    policy = Policy.load(bundle)
    spec = policy.spec
    cfg = NavEnvConfig(scenario=scenario, lidar_beams=spec.observation.num_beams,
                       lidar_range_m=spec.observation.max_range_m,
                       decision_period_s=spec.decision_period_s, max_episode_steps=10**9,
                       actions=spec.actions, lidar_rays_per_beam=spec.lidar_rays_per_beam,
                       observation_version=spec.observation.version)
    sim = BatchedNavSim(cfg, 1)
    sim.seed(0)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "flight.jsonl").open("w")
    sim.place(0, DEMO_START_NE_M, math.radians(45.0), DEMO_GOALS_NE_M[0])
    traj = [np.array(DEMO_START_NE_M)]
    rows = []
    t0 = time.perf_counter()
    for leg, goal in enumerate(DEMO_GOALS_NE_M):
        sim.set_goal(0, goal)
        obs = sim.observe()
        outcome = "timeout"
        for _ in range(max_leg_steps):
            a = np.asarray(policy.act(obs))
            res = sim.step(a)
            pos, yaw = sim.true_pose()
            traj.append(pos[0].copy())
            sp = spec.actions.to_frd(int(a[0]))
            log.write(json.dumps({
                "leg": leg, "t_s": float(sim.steps[0] * cfg.decision_period_s),
                "pos_ne_m": pos[0].round(3).tolist(), "yaw_rad": round(float(yaw[0]), 4),
                "goal_ne_m": list(goal), "action": int(a[0]),
                "setpoint": {"forward_m_s": sp[0], "right_m_s": sp[1],
                             "yaw_rate_rad_s": sp[2]},
                "observation": [round(float(x), 4) for x in res.obs[0]], "interventions": [],
            }) + "\n")
            obs = res.obs
            if res.collision[0]:
                outcome = "collision"
                break
            if res.goal[0]:
                outcome = "reached"
                break
        rows.append({"goal": goal, "outcome": outcome,
                     "time_s": float(sim.steps[0] * cfg.decision_period_s),
                     "path_m": float(sim.path_length_m[0])})
        if outcome == "collision":
            break
    log.close()
    from training.envs.scenarios import resolve_scenarios

    reached = sum(r["outcome"] == "reached" for r in rows)
    png = plot_trajectories(resolve_scenarios(scenario)[0], [np.array(traj)],
                            [g for g in DEMO_GOALS_NE_M], out / "demo.png",
                            title=f"demo: {reached}/{len(DEMO_GOALS_NE_M)} goals reached")
    print(f"{'leg':>3}  {'goal (N, E) m':>14}  {'result':>9}  {'time s':>7}  {'path m':>7}  "
          f"{'interventions':>13}")
    for i, r in enumerate(rows):
        g = f"({r['goal'][0]:g}, {r['goal'][1]:g})"
        print(f"{i:>3}  {g:>14}  {r['outcome']:>9}  {r['time_s']:>7.1f}  {r['path_m']:>7.1f}  "
              f"{0:>13}")
    print(f"goal rate {reached}/{len(DEMO_GOALS_NE_M)} = {reached / len(DEMO_GOALS_NE_M):.0%} "
          f"(wall {time.perf_counter() - t0:.1f} s)")
    print(f"wrote {png} and {out / 'flight.jsonl'}")
    return 0 if reached == len(DEMO_GOALS_NE_M) else 1


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_mavlink_demo(bundle: str, out_dir: str, speed_factor: float = 10.0,
                     scenario: str = "paper-room") -> int:
    """Start `uavnav sim` in the background and fly the tour with the runtime over UDP."""
    from training.envs.scenarios import resolve_scenarios
    from training.report import plot_trajectories

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rc = _fly_in_sim(bundle, out, scenario, "first", DEMO_GOALS_NE_M, speed_factor, [])
    records = [json.loads(line) for line in (out / "flight.jsonl").read_text().splitlines()]
    decisions = [r for r in records if "event" not in r and r.get("estimate")]
    reached_events = {r.get("goal_index") for r in records
                      if "event" in r and "reached" in str(r["event"])}
    traj = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]] for r in decisions])
    print(f"{'leg':>3}  {'goal (N, E) m':>14}  {'result':>9}  {'time s':>7}  {'path m':>7}  "
          f"{'interventions':>13}")
    reached = 0
    for leg, goal in enumerate(DEMO_GOALS_NE_M):
        recs = [r for r in decisions if r["goal_index"] == leg]
        ok = leg in reached_events or any(
            f"goal {leg} reached" in str(r.get("event")) for r in records)
        reached += ok
        if recs:
            p = np.array([[r["estimate"]["north_m"], r["estimate"]["east_m"]] for r in recs])
            length = float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0
            dt = recs[-1]["t_s"] - recs[0]["t_s"]
            inter = sum(bool(r.get("interventions")) for r in recs)
        else:
            length, dt, inter = 0.0, 0.0, 0
        g = f"({goal[0]:g}, {goal[1]:g})"
        print(f"{leg:>3}  {g:>14}  {'reached' if ok else 'missed':>9}  {dt:>7.1f}  "
              f"{length:>7.1f}  {inter:>13}")
    png = plot_trajectories(resolve_scenarios(scenario)[0], [traj] if len(traj) else [],
                            list(DEMO_GOALS_NE_M), out / "demo.png",
                            title=f"demo over MAVLink: {reached}/{len(DEMO_GOALS_NE_M)} goals")
    print(f"goal rate {reached}/{len(DEMO_GOALS_NE_M)} = {reached / len(DEMO_GOALS_NE_M):.0%} "
          f"(wall {time.perf_counter() - t0:.1f} s at {speed_factor:g}x)")
    print(f"wrote {png}, {out / 'flight.jsonl'}, {out / 'telemetry.tlog'} and "
          f"{out / 'flight.mcap'} (open it in Foxglove or Lichtblick with the layout "
          "docs/recording-layout.json)")
    door = out / "door"
    print(f"\nthrough a door: {DOOR_SCENARIO}, from {DOOR_START_NE_M} to {DOOR_GOAL_NE_M} "
          "behind the wall, with the planner")
    t1 = time.perf_counter()
    # at most 5x: the planner adds to the runtime's work per decision, and 5x is what the
    # end-to-end test flies (tests/autonomy/runtime/test_fly_planner.py)
    door_rc = _fly_in_sim(bundle, door, DOOR_SCENARIO,
                          f"{DOOR_START_NE_M[0]:g},{DOOR_START_NE_M[1]:g},0", [DOOR_GOAL_NE_M],
                          min(speed_factor, 5.0),
                          ["--png", str(door / "door.png"), "--max-flight", "200"])
    print(f"door flight: {'goal reached' if door_rc == 0 else 'goal NOT reached'} "
          f"(wall {time.perf_counter() - t1:.1f} s); wrote {door / 'door.png'}")
    return 0 if rc == 0 and door_rc == 0 and reached == len(DEMO_GOALS_NE_M) else 1


DOOR_SCENARIO = "cross-wall"
DOOR_START_NE_M = (5.0, 5.0)
DOOR_GOAL_NE_M = (25.0, 5.0)


def _fly_in_sim(bundle: str, out: Path, scenario: str, spawn: str, goals, speed_factor: float,
                extra: list[str]) -> int:
    """Start `uavnav sim` in the background and fly ``goals`` with `uavnav fly` over UDP."""
    import argparse
    import subprocess

    from autonomy import fly_cli

    out.mkdir(parents=True, exist_ok=True)
    from training.envs.scenarios import layout_drawing, resolve_scenarios

    layout = out / "layout.json"  # the room, drawn in the recording (flight.mcap)
    layout.write_text(json.dumps(layout_drawing(resolve_scenarios(scenario)[0])))
    api = _free_udp_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", spawn, "--scenario", scenario,
         "--speed-factor", str(speed_factor), "--port-api-remote", str(api),
         "--port-api-local", str(_free_udp_port()), "--no-gcs"],
        stdout=(out / "sim.log").open("w"), stderr=subprocess.STDOUT)
    try:
        parser = argparse.ArgumentParser()
        fly_cli.add_arguments(parser)
        argv = [bundle, "--connect", f"udpin://127.0.0.1:{api}", "--takeoff",
                "--log", str(out), "--connect-timeout", "20", "--layout", str(layout), *extra]
        for n, e in goals:
            argv += ["--goal", f"{n:g},{e:g}"]
        return fly_cli.run(parser.parse_args(argv))
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()


def main_demo(args) -> int:
    from training.bundled import default_bundle_path

    bundle = args.bundle or str(default_bundle_path())
    if not (Path(bundle) / "spec.json").exists():
        print(f"error: no policy bundle at {bundle}; train one with `uavnav train`",
              file=sys.stderr)
        return 2
    if args.fast:
        return run_fast_demo(bundle, args.out)
    return run_mavlink_demo(bundle, args.out, speed_factor=args.speed_factor)
