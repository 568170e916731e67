"""What the API link carries: a real PX4 SITL recording next to the simulated vehicle.

    .venv/bin/python bench/px4_streams.py [--tlog FILE] [--sim SECONDS] [--json]

From the recording (``px4-sitl-flight-1/telemetry.tlog``, shared reference data; only PX4's
own messages, system 1 component 1) and/or from an in-memory flight of the simulated
autopilot (``--sim``: arm, take off, then offboard body velocity + yaw rate, as the runtime
flies), it reports the same figures:

* ``rates_hz``: messages per second of each type: intervals between its first and last
  message over that span, on the messages' own clock (the tlog's receive times for the
  recording, simulated time for the vehicle);
* ``odometry``: frame ids, estimator type, reset counter, quality, the medians of the
  covariance diagonals, and ODOMETRY.time_usec minus LOCAL_POSITION_NED.time_boot_ms of
  the n-th message of each (ms percentiles);
* ``velocity_error``: :func:`simvehicle.autopilot.estimate.velocity_error_stats` of
  LOCAL_POSITION_NED in the air (z < -1 m): the disagreement d = d(pos)/dt - v, its std,
  mean and autocorrelation, and the position / velocity jitter.

The test tests/simvehicle/autopilot/test_px4_recording.py uses :func:`summarise` and
:func:`fly_simulator`; docs/mavlink.md quotes the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

DEFAULT_TLOG = REPO_ROOT / ".." / "shared" / "data" / "px4-sitl-flight-1" / "telemetry.tlog"
AIR_Z_M = -1.0
"""LOCAL_POSITION_NED samples below this z (more than 1 m up) count as in the air."""


def read_recording(path: Path, system: int = 1, component: int = 1) -> list[tuple[float, object]]:
    """(receive time s, message) of every message from ``system``/``component``."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() == system and msg.get_srcComponent() == component:
                out.append((float(msg._timestamp), msg))
    finally:
        conn.close()
    return out


def summarise(messages: list[tuple[float, object]]) -> dict:
    """The figures of the module doc from (time s, decoded message) pairs."""
    by_type: dict[str, list] = defaultdict(list)
    for t, m in messages:
        by_type[m.get_type()].append((t, m))
    span = max(t for t, _ in messages) - min(t for t, _ in messages)
    rates = {}
    for k, v in sorted(by_type.items()):
        first, last = v[0][0], v[-1][0]
        # Intervals over their span (a type sent k at a time counts k per interval).
        per = sum(1 for t, _ in v if t == first)
        rates[k] = (len(v) - per) / (last - first) if last > first else 0.0
    out: dict = {"span_s": span, "rates_hz": rates}
    od = [m for _, m in by_type.get("ODOMETRY", [])]
    lp = [m for _, m in by_type.get("LOCAL_POSITION_NED", [])]
    if od:
        pose = np.array([m.pose_covariance for m in od], dtype=float)
        vel = np.array([m.velocity_covariance for m in od], dtype=float)
        n = min(len(od), len(lp))
        dt_ms = [od[i].time_usec / 1000.0 - lp[i].time_boot_ms for i in range(n)]
        out["odometry"] = {
            "frame_id": sorted({int(m.frame_id) for m in od}),
            "child_frame_id": sorted({int(m.child_frame_id) for m in od}),
            "estimator_type": sorted({int(m.estimator_type) for m in od}),
            "reset_counter": sorted({int(m.reset_counter) for m in od}),
            "quality": sorted({int(m.quality) for m in od}),
            "pose_covariance_median": {str(k): float(np.nanmedian(pose[:, k]))
                                       for k in (0, 6, 11, 15, 18, 20)},
            "velocity_covariance_median": {str(k): float(np.nanmedian(vel[:, k]))
                                           for k in (0, 6, 11)},
            "minus_lpos_ms_percentiles_0_5_50_95_100": [
                float(v) for v in np.percentile(dt_ms, [0, 5, 50, 95, 100])] if n else [],
        }
    if lp:
        t = np.array([m.time_boot_ms for m in lp]) / 1000.0
        pos = np.array([[m.x, m.y, m.z] for m in lp])
        vel = np.array([[m.vx, m.vy, m.vz] for m in lp])
        air = np.flatnonzero(pos[:, 2] < AIR_Z_M)
        if len(air) > 300:
            from simvehicle.autopilot.estimate import velocity_error_stats

            sel = slice(air[0], air[-1] + 1)
            stats = velocity_error_stats(t[sel], pos[sel], vel[sel])
            out["velocity_error"] = {
                "in_air_s": float(t[air[-1]] - t[air[0]]),
                "d_std_m_s": stats["d_std"].tolist(),
                "d_mean_m_s": stats["d_mean"].tolist(),
                "autocorr": {str(k): (None if v is None else v.tolist())
                             for k, v in stats["autocorr"].items()},
                "pos_jitter_std_m": stats["pos_jitter_std"].tolist(),
                "vel_jitter_std_m_s": stats["vel_jitter_std"].tolist(),
            }
    return out


def fly_simulator(duration_s: float, *, seed: int = 0, estimate_error=None,
                  stream_rates_hz: dict | None = None, roundtrip: bool = True,
                  hold: bool = False) -> list[tuple[float, object]]:
    """An in-memory flight of the simulated autopilot, API link only: boot, arm and take
    off at 2 s, then (from 10 s) offboard body velocity 0.5 m/s forward with a +0.1 rad/s
    yaw rate at 20 Hz -- a 5 m circle in the middle of the empty room -- or, with
    ``hold``, stay in Hold. Returns (simulated s, message) of everything the vehicle sent,
    each packed and parsed back when ``roundtrip`` (proof of a valid frame)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from simvehicle.autopilot import Autopilot, AutopilotConfig

    kw = {} if estimate_error is None else {"estimate_error": estimate_error}
    cfg = AutopilotConfig(links=("api",), stream_rates_hz=stream_rates_hz, **kw)
    ap = Autopilot("empty-room", cfg, seed=seed, start_pos_ne_m=(15.0, 10.0))
    client = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    to_vehicle = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    received: list[tuple[float, object]] = []

    def send(msg, now: float) -> None:
        for m in to_vehicle.parse_buffer(msg.pack(client)) or []:
            ap.handle(m, now, "api")

    def command(now: float, cmd: int, *params: float) -> None:
        p = list(params) + [math.nan] * (7 - len(params))
        send(client.command_long_encode(1, 1, cmd, 0, *p), now)

    script = [(2.0, lambda now: command(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)),
              (2.0, lambda now: command(now, mavlink2.MAV_CMD_NAV_TAKEOFF))]
    if not hold:
        script.append((10.5, lambda now: command(now, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6, 0)))
    next_setpoint = 10.0
    now = 0.0
    while now <= duration_s:
        while script and script[0][0] <= now:
            script.pop(0)[1](now)
        if not hold and now >= next_setpoint:
            send(client.set_position_target_local_ned_encode(
                int(now * 1000), 1, 1, mavlink2.MAV_FRAME_BODY_NED, 1479, 0, 0, 0,
                0.5, 0.0, 0.0, 0, 0, 0, 0, 0.1), now)
            next_setpoint += 0.05
        for _, m in ap.poll(now):
            if roundtrip:
                parsed = rx.parse_buffer(m.pack(tx))
                assert parsed and len(parsed) == 1, f"{m.get_type()} did not round-trip"
                m = parsed[0]
            received.append((now, m))
        wake = ap.next_timer_s()
        if script:
            wake = min(wake, script[0][0])
        if not hold:
            wake = min(wake, max(next_setpoint, 10.0))
        now = max(wake, now + 1e-6)
    return received


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tlog", type=Path, default=DEFAULT_TLOG, help="PX4 recording (.tlog)")
    ap.add_argument("--sim", type=float, default=0.0, metavar="SECONDS",
                    help="also fly the simulated vehicle this long (simulated s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="one JSON object")
    ap.add_argument("--reference-out", type=Path, default=None, metavar="FILE",
                    help="write the recording's figures there (the test's reference)")
    args = ap.parse_args(argv)
    result = {}
    if args.tlog.is_file():
        result["px4"] = summarise(read_recording(args.tlog))
        if args.reference_out is not None:
            args.reference_out.write_text(json.dumps(result["px4"], indent=1, default=float)
                                          + "\n")
    else:
        print(f"no recording at {args.tlog}", file=sys.stderr)
    if args.sim > 0:
        result["sim"] = summarise(fly_simulator(args.sim, seed=args.seed, roundtrip=False))
    print(json.dumps(result, indent=None if args.json else 1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
