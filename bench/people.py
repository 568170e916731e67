"""People on the vehicle: what tracking them costs per scan and per decision; prints JSON.

The scene: paper-room (30 x 30 m, four boxes, three pillars) with four random walkers
(simvehicle's roadmap walkers, 0.5-1.5 m/s, seeded), and a vehicle flying a circle of
3.5 m round the central box at 1.5 m/s, nose along its path (so it turns at 0.43 rad/s
all the time). The simulator casts a scan every 0.1 s of its clock (the 10 Hz
OBSTACLE_DISTANCE a runtime gets), walkers included, converted to OBSTACLE_DISTANCE
semantics (72 elements: 36 known at 10 deg for a 36-beam lidar, as over MAVLink), and
wrapped in the runtime's ``RangeScan``. The estimate is the true pose (no estimator).

Timed (wall clock, ``time.perf_counter``), one call at a time, on this machine:

- ``tracker``: ``MovingObstacleTracker.update`` per scan, for the bundles' lidar
  (``LidarConfig(num_beams=36, rays_per_beam=3)``) and a 72-beam one
  (``num_beams=72, rays_per_beam=3``: 72 elements at 5 deg); ``mover_elements`` on a new
  scan (the next one, before it is fed: what the runtime asks at a decision, whose pose is
  never exactly the scan's) and on the scan just fed (the cached answer);
- ``shield``: ``SafetyShield.filter`` on the 36-beam scans with ``MoverTracks`` of 0, 2
  and 4 tracks (the walkers' true motion, nearest first; keep-off radius 0.35 m, velocity
  sigma 0.2 m/s), setpoints drawn from the holonomic bundle's action table;
- ``decision``: one decision every 0.5 s as the runtime makes it with tracking on (36
  beams): the tracks the shield predicts (``autonomy.perception.shield_tracks``) as
  ``MoverTracks`` (``MoverTracks.from_tracks``, as the runtime does), ``mover_elements``,
  ``Navigator.update`` (map, plan, subgoal), the policy (``build_observation`` +
  ``Policy.act``, the holonomic bundle) and ``SafetyShield.filter``; each part's cost and
  their sum per decision, with and without the policy; the five tracker updates between
  two decisions are reported per scan above.

``--eval`` adds the fast evaluation of the holonomic bundle in paper-room with 4 walkers
per 400 m^2 (shield and planner on, SPL) for the shield's three sources of walkers:
``tracked`` (a tracker per vehicle), ``truth`` (their true motion) and ``off``.

    python bench/people.py --json
    python bench/people.py --json --eval --episodes 200
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autonomy.fly_cli import resolve_bundle  # noqa: E402
from autonomy.navigation import Navigator, NavigatorConfig  # noqa: E402
from autonomy.observation import build_observation  # noqa: E402
from autonomy.perception import MovingObstacleTracker, shield_tracks  # noqa: E402
from autonomy.policy import Policy  # noqa: E402
from autonomy.safety import MoverTracks, RangeScan, SafetyConfig, SafetyInput, SafetyShield  # noqa: E402
from simvehicle.lidar import LidarConfig, cast, to_obstacle_distance  # noqa: E402
from simvehicle.world.people import Crowd, random_walkers, walker_count, walker_roadmap  # noqa: E402
from training.envs.scenarios import resolve_scenarios  # noqa: E402

SCENARIO = "paper-room"
WALKERS = 4
SCAN_PERIOD_S = 0.1
DECISION_PERIOD_S = 0.5
CIRCLE_CENTRE_NE_M = (15.0, 15.0)
CIRCLE_RADIUS_M = 3.5
CIRCLE_SPEED_M_S = 1.5
DECISION_LAG_S = 0.05  # a decision comes this long after the scan it decides on
GOAL_NE_M = (27.0, 27.0)  # the planner's goal (it replans as the vehicle circles)
KEEP_OFF_M = 0.35  # a track's keep-off radius in the shield benchmark (person + sigma)
SIGMA_VEL_M_S = 0.2
EVAL_MODES = ("tracked", "truth", "off")


@dataclass(frozen=True)
class Frame:
    """One scan of the scene: vehicle pose and velocity at ``t_s`` (true, local NED), the
    scan, and the walkers then (P, 2) positions and velocities (present ones only)."""

    t_s: float
    pos_ne_m: np.ndarray
    yaw_rad: float
    vel_ne_m_s: np.ndarray
    yaw_rate_rad_s: float
    scan: RangeScan
    min_distance_cm: float
    walkers_ne_m: np.ndarray
    walkers_vel_ne_m_s: np.ndarray


def _circle(t_s: float) -> tuple[np.ndarray, float, np.ndarray, float]:
    """The vehicle on its circle at ``t_s``: position, yaw (nose along the path,
    clockwise round the centre), velocity, yaw rate."""
    w = CIRCLE_SPEED_M_S / CIRCLE_RADIUS_M
    a = w * t_s  # clockwise seen from above: north -> east
    c = np.asarray(CIRCLE_CENTRE_NE_M)
    pos = c + CIRCLE_RADIUS_M * np.array([math.cos(a), math.sin(a)])
    vel = CIRCLE_SPEED_M_S * np.array([-math.sin(a), math.cos(a)])
    return pos, math.atan2(vel[1], vel[0]), vel, w


def scene(lidar: LidarConfig, scans: int, seed: int) -> list[Frame]:
    """``scans`` frames of the scene (module docstring), 0.1 s apart."""
    sc = resolve_scenarios(SCENARIO)[0]
    geometry = sc.geometry
    free = walker_roadmap(geometry).free_area_m2
    density = WALKERS * 400.0 / free
    assert walker_count(density, free) == WALKERS
    start, _, _, _ = _circle(0.0)
    crowd = Crowd(1, WALKERS)
    crowd.reset_slot(0, random_walkers(geometry, density, np.random.default_rng(seed), start))
    frames = []
    for k in range(1, scans + 1):
        crowd.step(SCAN_PERIOD_S)
        t = k * SCAN_PERIOD_S
        pos, yaw, vel, rate = _circle(t)
        ranges = cast(geometry, pos[None], np.array([yaw]), lidar,
                      movers=(crowd.pos_ne_m, crowd.radius_m))
        od = to_obstacle_distance(ranges, lidar)
        scan = RangeScan(od.distances_cm[0].copy(), od.increment_deg, od.angle_offset_deg,
                         float(od.max_distance_cm), t)
        here = crowd.present[0]
        frames.append(Frame(t, pos, yaw, vel, rate, scan, float(od.min_distance_cm),
                            crowd.pos_ne_m[0, here].copy(),
                            crowd.step_ne_m[0, here] / SCAN_PERIOD_S))
    return frames


def _stats(seconds: list[float]) -> dict:
    ms = np.asarray(seconds) * 1e3
    return {"calls": int(ms.size), "median_ms": round(float(np.median(ms)), 3),
            "p99_ms": round(float(np.percentile(ms, 99)), 3),
            "max_ms": round(float(ms.max()), 3)}


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def bench_tracker(frames: list[Frame]) -> dict:
    """``update`` per scan, ``mover_elements`` on the next scan and on the one just fed,
    and how many tracks the scene gave (walkers within 10 m for scale)."""
    tracker = MovingObstacleTracker()
    update_s, new_s, cached_s = [], [], []
    moving, shielded, in_range = [], [], []
    for k, f in enumerate(frames):
        if k > 0:  # the runtime's case: a scan the tracker has not been fed, another pose
            _, dt = _timed(tracker.mover_elements, f.scan, f.pos_ne_m, f.yaw_rad)
            new_s.append(dt)
        _, dt = _timed(tracker.update, f.scan, f.pos_ne_m, f.yaw_rad, f.t_s)
        update_s.append(dt)
        _, dt = _timed(tracker.mover_elements, f.scan, f.pos_ne_m, f.yaw_rad)
        cached_s.append(dt)
        moving.append(len(tracker.moving_tracks()))
        shielded.append(len(shield_tracks(tracker)))
        gaps = np.hypot(*(f.walkers_ne_m - f.pos_ne_m).T) if f.walkers_ne_m.size else []
        in_range.append(int(np.sum(np.asarray(gaps) < 10.0)))
    elements = int(np.count_nonzero(np.asarray(frames[0].scan.distances_cm) < 65535))
    return {"elements": elements, "increment_deg": frames[0].scan.increment_deg,
            "update": _stats(update_s), "mover_elements_new_scan": _stats(new_s),
            "mover_elements_same_scan": _stats(cached_s),
            "moving_tracks_mean": round(float(np.mean(moving)), 2),
            "shield_tracks_mean": round(float(np.mean(shielded)), 2),
            "walkers_within_10m_mean": round(float(np.mean(in_range)), 2)}


def _nearest_movers(f: Frame, count: int) -> MoverTracks | None:
    """The ``count`` walkers nearest the vehicle as shield tracks (their true motion)."""
    if count == 0:
        return None
    order = np.argsort(np.hypot(*(f.walkers_ne_m - f.pos_ne_m).T))[:count]
    k = order.size
    return MoverTracks(f.walkers_ne_m[order], f.walkers_vel_ne_m_s[order],
                       np.full(k, KEEP_OFF_M), np.full(k, SIGMA_VEL_M_S))


def _situation(f: Frame, t_s: float, pos, yaw: float, movers) -> SafetyInput:
    return SafetyInput(t_s=t_s, telemetry_age_s=0.02, estimator_healthy=True,
                       pos_ne_m=(float(pos[0]), float(pos[1])), yaw_rad=float(yaw),
                       scan=f.scan, vel_ne_m_s=(float(f.vel_ne_m_s[0]), float(f.vel_ne_m_s[1])),
                       velocity_error_ne_m_s=(0.0, 0.0), sigma_position_m=0.05,
                       yaw_rate_rad_s=f.yaw_rate_rad_s, sigma_velocity_m_s=0.05,
                       movers=movers)


def bench_shield(frames: list[Frame], policy: Policy, seed: int) -> dict:
    """``SafetyShield.filter`` with 0, 2 and 4 tracks on every scan, one shield per count
    (each in its own sequence of decisions, as one vehicle makes them)."""
    actions = policy.spec.actions
    rng = np.random.default_rng(seed)
    asked = [actions.to_frd(int(a)) for a in rng.integers(0, actions.num_actions, len(frames))]
    out = {}
    for count in (0, 2, 4):
        shield = SafetyShield(SafetyConfig(decision_period_s=DECISION_PERIOD_S),
                              log_interventions=False)
        cost = []
        for f, (fwd, right, rate) in zip(frames, asked, strict=True):
            s = _situation(f, f.t_s, f.pos_ne_m, f.yaw_rad, _nearest_movers(f, count))
            _, dt = _timed(shield.filter, fwd, rate, s, right_m_s=right)
            cost.append(dt)
        person = sum(v for k, v in shield.counts.items() if k.startswith("person"))
        out[f"tracks_{count}"] = {**_stats(cost), "person_interventions": person}
    return out


def bench_decision(frames: list[Frame], policy: Policy) -> dict:
    """The runtime's decision with tracking on, every 0.5 s, 0.05 s after its scan (the
    vehicle has flown on: the pose is not the scan's), the tracker fed every scan."""
    tracker = MovingObstacleTracker()
    shield = SafetyShield(SafetyConfig(decision_period_s=DECISION_PERIOD_S),
                          log_interventions=False)
    navigator = Navigator(NavigatorConfig())
    sc = resolve_scenarios(SCENARIO)[0]
    navigator.set_fence((0.0, sc.size_n_m, 0.0, sc.size_e_m))
    navigator.set_goal(GOAL_NE_M)
    spec = policy.spec
    per_decision = max(1, int(round(DECISION_PERIOD_S / SCAN_PERIOD_S)))
    parts: dict[str, list[float]] = {"movers": [], "mover_elements": [], "navigator": [],
                                     "policy": [], "shield": []}
    totals, totals_policy, counts = [], [], []
    for k, f in enumerate(frames):
        tracker.update(f.scan, f.pos_ne_m, f.yaw_rad, f.t_s)
        if (k + 1) % per_decision:
            continue
        t = f.t_s + DECISION_LAG_S
        pos, yaw, vel, _ = _circle(t)
        cost = {}
        t0 = time.perf_counter()
        tracks = shield_tracks(tracker)
        movers = MoverTracks.from_tracks(tracks, tracker.predict, t, 1.0) if tracks else None
        cost["movers"] = time.perf_counter() - t0
        mask, cost["mover_elements"] = _timed(tracker.mover_elements, f.scan, pos, yaw)
        sc_ = f.scan
        nav, cost["navigator"] = _timed(
            navigator.update, t, (float(pos[0]), float(pos[1])), yaw, sc_.distances_cm,
            sc_.increment_deg, sc_.angle_offset_deg, sc_.max_distance_cm, f.min_distance_cm,
            movers=mask)
        target = nav.subgoal_ne_m if nav.subgoal_ne_m is not None else GOAL_NE_M
        t0 = time.perf_counter()
        obs = build_observation(spec.observation, pos, yaw, np.asarray(target),
                                sc_.distances_cm, sc_.increment_deg, sc_.angle_offset_deg,
                                f.min_distance_cm, sc_.max_distance_cm, vel_ne_m_s=vel)[0]
        fwd, right, rate = spec.actions.to_frd(int(policy.act(obs, deterministic=True)))
        cost["policy"] = time.perf_counter() - t0
        _, cost["shield"] = _timed(shield.filter, fwd, rate, _situation(f, t, pos, yaw, movers),
                                   right_m_s=right)
        for name, dt in cost.items():
            parts[name].append(dt)
        totals_policy.append(sum(cost.values()))
        totals.append(totals_policy[-1] - cost["policy"])
        counts.append(0 if movers is None else int(movers.radius_m.size))
    return {"decisions": len(totals), "parts": {k: _stats(v) for k, v in parts.items()},
            "decision_without_policy": _stats(totals),
            "decision_with_policy": _stats(totals_policy),
            "included": "movers (MoverTracks.from_tracks of shield_tracks) + "
                        "mover_elements (new scan) + Navigator.update + SafetyShield.filter; "
                        "with_policy adds build_observation + Policy.act",
            "tracker_updates_per_decision": per_decision,
            "shield_tracks_at_decisions_mean": round(float(np.mean(counts)), 2),
            "person_interventions": sum(v for k, v in shield.counts.items()
                                        if k.startswith("person"))}


def bench_eval(policy: Policy, episodes: int, seed: int) -> dict:
    from training.envs.config import NavEnvConfig
    from training.evaluate import evaluate

    cfg = NavEnvConfig(scenario=SCENARIO, people_per_400m2=4, step_budget="path",
                       decision_period_s=DECISION_PERIOD_S)
    out = {}
    for mode in EVAL_MODES:
        t0 = time.perf_counter()
        res = evaluate(policy, cfg, episodes=episodes, seed=seed,
                       shield=SafetyConfig(decision_period_s=DECISION_PERIOD_S),
                       planner=NavigatorConfig(), spl=True, person_tracks=mode)
        out[mode] = {"episodes": res.episodes, "goal_rate": res.goal_rate,
                     "collision_rate": res.collision_rate,
                     "collision_by_person_rate": res.collision_by_person_rate,
                     "spl": res.spl, "people": res.details.get("people"),
                     "wall_s": round(time.perf_counter() - t0, 1)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=2000,
                    help="scans of the scene per lidar (0.1 s apart; default 2000 = 200 s, "
                         "400 decisions)")
    ap.add_argument("--seed", type=int, default=0, help="walkers and drawn setpoints")
    ap.add_argument("--eval", action="store_true",
                    help="also the fast evaluation with tracked / true / no walker tracks")
    ap.add_argument("--episodes", type=int, default=200, help="--eval episodes per mode")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logging.getLogger("uavnav.safety").setLevel(logging.ERROR)
    policy = Policy.load(resolve_bundle("holonomic"))
    t0 = time.perf_counter()
    frames36 = scene(LidarConfig(num_beams=36, rays_per_beam=3), args.scans, args.seed)
    frames72 = scene(LidarConfig(num_beams=72, rays_per_beam=3), args.scans, args.seed)
    out: dict = {
        "scene": {"scenario": SCENARIO, "walkers": WALKERS, "scans": args.scans,
                  "scan_period_s": SCAN_PERIOD_S, "circle_radius_m": CIRCLE_RADIUS_M,
                  "speed_m_s": CIRCLE_SPEED_M_S, "seed": args.seed},
        "tracker": {"beams_36": bench_tracker(frames36), "beams_72": bench_tracker(frames72)},
        "shield": bench_shield(frames36, policy, args.seed),
        "decision": bench_decision(frames36, policy),
    }
    up = out["tracker"]["beams_36"]["update"]["median_ms"]
    dec = out["decision"]["decision_with_policy"]["median_ms"]
    # CPU seconds per vehicle second (median costs): 10 updates and 2 decisions a second
    out["cpu_share_per_vehicle_s"] = round((up / SCAN_PERIOD_S + dec / DECISION_PERIOD_S) / 1e3,
                                           4)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.eval:
        out["eval"] = bench_eval(policy, args.episodes, 0)
    if args.json:
        print(json.dumps(out))
        return 0
    for beams in ("beams_36", "beams_72"):
        tr = out["tracker"][beams]
        print(f"tracker {beams}: update median {tr['update']['median_ms']} ms p99 "
              f"{tr['update']['p99_ms']} ms; mover_elements (new scan) median "
              f"{tr['mover_elements_new_scan']['median_ms']} ms p99 "
              f"{tr['mover_elements_new_scan']['p99_ms']} ms")
    for key, s in out["shield"].items():
        print(f"shield {key}: median {s['median_ms']} ms p99 {s['p99_ms']} ms")
    d = out["decision"]
    print(f"decision ({d['included']}): median {d['decision_without_policy']['median_ms']} ms "
          f"p99 {d['decision_without_policy']['p99_ms']} ms; with policy median "
          f"{d['decision_with_policy']['median_ms']} ms p99 "
          f"{d['decision_with_policy']['p99_ms']} ms")
    for mode, r in out.get("eval", {}).items():
        print(f"eval {mode}: goal {r['goal_rate']:.3f} collisions {r['collision_rate']:.3f} "
              f"by person {r['collision_by_person_rate']:.3f} spl {r['spl']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
