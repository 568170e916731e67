"""Benchmark of the recorder (autonomy/recording): what it costs the decision loop.

    python bench/recording.py --json [--decisions 600] [--rate-hz 10]

A loop hands the recorder ``--decisions`` decision records at ``--rate-hz`` (the runtime
decides at 2 Hz; the default runs 5 times faster, so the worker is busy 5 times as often as
in flight), each like a real one (a 72-sector scan,
a 40-point path, the estimate), and the online map (a 400 x 400 log-odds grid) every second
decision, in five cases:

* ``mcap``: an MCAP file only (what ``uavnav fly --log DIR`` does by default);
* ``live_absent``: the live view served, no viewer connected;
* ``live_fast``: a viewer subscribed to every channel, reading all;
* ``live_slow``: a viewer subscribed to every channel that reads one message per 20 ms and
  stalls for 2 s twice (a viewer on a bad link), so that its backlog overflows;
* ``mcap_and_live_slow``: both sinks, the slow viewer.

Measured per case: ``call_us_p50`` / ``_p99`` / ``_max``, the wall time of the loop's calls
(``record`` + ``map_state``), in the loop's thread: what the decision loop pays;
``worker_cpu_ms_per_decision``: CPU time of the recorder's worker process per decision
(on another core when there is one; the loop's process does not pay it); ``dropped``: items the recorder's queue
dropped; ``viewer_received`` / ``viewer_missed``: messages the viewer got and the number the
server dropped for it (its backlog drops the oldest). Prints one JSON object with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autonomy.recording import Recorder, RecorderConfig  # noqa: E402


def _record(k: int, rng: np.random.Generator) -> dict:
    t = 10.0 + 0.5 * k
    n, e = 5.0 + 0.1 * k, 5.0 + 0.05 * k
    path = [[n + 0.2 * j, e + 0.1 * j] for j in range(40)]
    return {
        "t_s": t, "goal_index": 0, "goal_distance_m": 12.0,
        "estimate": {"north_m": n, "east_m": e, "v_north_m_s": 0.8, "v_east_m_s": 0.4,
                     "yaw_rad": 0.3, "yaw_rate_rad_s": 0.1, "sigma_position_m": 0.04,
                     "sigma_velocity_m_s": 0.1},
        "scan": {"t_s": t - 0.05, "increment_deg": 5.0, "angle_offset_deg": 0.0,
                 "max_distance_cm": 1000.0,
                 "distances_cm": rng.integers(50, 1001, 72).tolist()},
        "planner": {"status": "path", "subgoal_ne_m": path[5], "route_m": 14.0,
                    "replanned": k % 4 == 0, **({"path_ne_m": path} if k % 4 == 0 else {})},
        "policy_setpoint": [1.0, 0.0, 0.5], "setpoint": [0.8, 0.0], "sent_m_s": [0.8, 0.4],
        "right_m_s": 0.4, "safety_action": "slow" if k % 10 == 0 else "fly",
        "interventions": ["braking"] if k % 10 == 0 else [], "reasons": [],
        "action": 7, "observation": [0.0] * 38,
    }


class _Viewer(threading.Thread):
    """A Foxglove WebSocket client subscribed to every channel."""

    def __init__(self, port: int, read_every_s: float, stalls: int) -> None:
        super().__init__(daemon=True)
        self.port, self.read_every_s, self.stalls = port, read_every_s, stalls
        self.received = 0
        self.ready = threading.Event()
        self.stop = threading.Event()

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"],
                     max_size=None) as ws:
            subscribed = False
            stalls_left, next_stall = self.stalls, time.monotonic() + 3.0
            try:
                while not self.stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        op = json.loads(frame)
                        if op.get("op") == "advertise":
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": c["id"], "channelId": c["id"]}
                                for c in op["channels"]]}))
                            subscribed = True
                            self.ready.set()
                        continue
                    if frame[0] == 0x01:
                        struct.unpack_from("<IQ", frame, 1)
                        self.received += 1
                    if self.read_every_s:
                        time.sleep(self.read_every_s)
                        if stalls_left and time.monotonic() > next_stall:
                            time.sleep(2.0)
                            stalls_left -= 1
                            next_stall = time.monotonic() + 3.0
            except ConnectionClosed:
                pass
            if not subscribed:
                self.ready.set()


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_case(name: str, decisions: int, rate_hz: float, tmp: Path) -> dict:
    mcap = tmp / f"{name}.mcap" if name.startswith("mcap") else None
    live = "live" in name
    port = _free_port() if live else None
    rec = Recorder(RecorderConfig(mcap_path=mcap, view_port=port, backlog_size=256),
                   goals_ne_m=[[25.0, 5.0]], layout={"size_ne_m": [30, 30],
                                                     "boxes": [[15, 15, 4, 4, 0]]})
    viewer = None
    if name.endswith("live_fast") or name.endswith("live_slow"):
        viewer = _Viewer(port, 0.02 if name.endswith("slow") else 0.0,
                         2 if name.endswith("slow") else 0)
        viewer.start()
        viewer.ready.wait(10)
        time.sleep(0.3)
    rng = np.random.default_rng(0)
    records = [_record(k, rng) for k in range(decisions)]
    log_odds = rng.normal(0.0, 2.0, (400, 400)).astype(np.float32)
    calls = np.empty(decisions)
    period = 1.0 / rate_hz
    next_t = time.perf_counter()
    for k, r in enumerate(records):
        t0 = time.perf_counter()
        rec.record(r)
        if k % 2 == 0:
            rec.map_state(r["t_s"], log_odds, (0.0, 0.0), 0.1, -0.4, 0.85)
        calls[k] = time.perf_counter() - t0
        next_t += period
        time.sleep(max(0.0, next_t - time.perf_counter()))
    time.sleep(1.0)  # let the worker drain its queue
    worker_cpu = _cpu_s(rec._proc.pid)
    rec.close()
    sent = sum(rec.counts.values())
    out = {
        "call_us_p50": float(np.percentile(calls, 50) * 1e6),
        "call_us_p99": float(np.percentile(calls, 99) * 1e6),
        "call_us_max": float(calls.max() * 1e6),
        "worker_cpu_ms_per_decision": worker_cpu / decisions * 1e3,
        "messages": sent, "dropped": rec.dropped,
    }
    if viewer is not None:
        viewer.stop.set()
        viewer.join(5)
        out["viewer_received"] = viewer.received
        out["viewer_missed"] = sent - viewer.received
    if mcap is not None:
        out["mcap_bytes"] = mcap.stat().st_size
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=600)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cases = ("mcap", "live_absent", "live_fast", "live_slow", "mcap_and_live_slow")
    with tempfile.TemporaryDirectory() as d:
        res = {c: run_case(c, args.decisions, args.rate_hz, Path(d)) for c in cases}
    out = {"decisions": args.decisions, "rate_hz": args.rate_hz,
           "map_cells": 400 * 400, "cases": res,
           "worst_call_us_p99": max(r["call_us_p99"] for r in res.values())}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for c, r in res.items():
            print(f"{c:>20}: call p50 {r['call_us_p50']:.1f} us, p99 {r['call_us_p99']:.1f} us,"
                  f" worker {r['worker_cpu_ms_per_decision']:.2f} ms CPU/decision, dropped "
                  f"{r['dropped']}" + (f", viewer missed {r['viewer_missed']}"
                                       if "viewer_missed" in r else ""))
    return 0 if math.isfinite(out["worst_call_us_p99"]) else 1


if __name__ == "__main__":
    sys.exit(main())
