"""Benchmark of the policy runtime flying the simulated vehicle over MAVLink/UDP.

    python bench/runtime.py --json [--backend pymavlink|mavsdk] [--duration 20] [--bundle B]
                            [--record]

Starts ``python -m simvehicle.sim_cli`` (empty-room, speed factor 1 = real time) as a
subprocess on free loopback ports, then in this process connects a link, arms, takes off
and flies a bundled policy (``--bundle``: ``default``, ``building`` or ``holonomic``, each
with its own action table, through the same runtime loop and shield) around a 4-goal tour for
``--duration`` vehicle seconds (the flight then ends with status "timeout").

Measured during the offboard phase only:

* ``decision_latency_ms_p50`` / ``_p99``: from the arrival of the telemetry message that
  triggers a decision (the first message carrying the vehicle time the decision is taken
  at; arrival = the link's datagram callback for pymavlink, MAVSDK's subscription callback
  for mavsdk) to the runtime handing the new setpoint to the link (``set_velocity_body``).
  The MAVSDK backend puts it on the wire inside that call; the pymavlink backend's stream
  sends it on its next tick, which ``setpoint_stream_wait_ms_p50/_p99`` reports.
* ``setpoint_rate_hz``: setpoint messages per wall second; ``setpoint_jitter_ms_p99``: p99
  of |inter-send interval - nominal period|. Measured at each send by the pymavlink
  stream; MAVSDK sends from its own thread and does not report it (null for mavsdk).
* ``recording`` (with ``--record``: the recorder of ``uavnav fly --log DIR --view``, an MCAP
  file and the live server without a viewer): ``record_call_us_p50`` / ``_p99``, the time
  the loop spends handing each record over (the worker process converts and writes), and
  the messages written. Run once without and once with it to see what recording costs the
  latency, the jitter and this process's CPU.
* ``cpu_percent``: CPU time of this process (all threads: asyncio loop, MAVSDK, torch)
  over wall time, in % of one core. The simulator runs in its own process and is excluded.

The instrumentation wraps methods of the link and runtime objects from the outside; the
library code has no benchmark hooks on its hot paths.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from autonomy.link import BACKENDS, open_link  # noqa: E402
from autonomy.policy import RUNTIME_OBSERVATIONS, Policy  # noqa: E402
from autonomy.runtime import PolicyRuntime, RuntimeConfig  # noqa: E402
from autonomy.safety import SafetyConfig, SafetyShield  # noqa: E402

BUNDLED = ROOT / "training" / "bundled"
TOUR_NE_M = [(8.0, 3.0), (8.0, 8.0), (3.0, 8.0), (3.0, 3.0)] * 10
TARGETS = {"decision_latency_ms_p99": 5.0, "setpoint_jitter_ms_p99": 5.0, "cpu_percent": 10.0}


def _free_ports() -> tuple[int, int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return socks[0].getsockname()[1], socks[1].getsockname()[1]
    finally:
        for s in socks:
            s.close()


class Probe:
    """Timestamps taken around the link and runtime (``time.perf_counter`` seconds)."""

    def __init__(self, link: Any, runtime: PolicyRuntime) -> None:
        self.link, self.runtime = link, runtime
        self.active = False
        self.arrival_by_t: dict[float, float] = {}
        self.latencies_s: list[float] = []
        self.stream_waits_s: list[float] = []
        self.sends: list[float] = []
        self._pending_update: float | None = None
        self._last_t: float | None = None
        self._handed: float | None = None
        link.add_listener(self._on_message)
        self._wrap_decide()
        self._wrap_set_velocity()
        if hasattr(link, "_send_setpoint"):
            self._wrap_stream()

    def _on_message(self, msg: Any) -> None:
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is None:
            return
        t = t_ms / 1000.0
        if t != self._last_t:
            self._last_t = t
            arrival = getattr(self.link, "last_arrival_s", None)
            self.arrival_by_t.setdefault(t, arrival if arrival is not None else time.perf_counter())
            if len(self.arrival_by_t) > 4096:
                for k in list(self.arrival_by_t)[:2048]:
                    del self.arrival_by_t[k]

    def _wrap_decide(self) -> None:
        decide = self.runtime.decide

        def timed(t: float) -> bool:
            self._handed = None
            out = decide(t)
            arrival = self.arrival_by_t.get(t)
            if self.active and arrival is not None and self._handed is not None:
                self.latencies_s.append(self._handed - arrival)
                self._pending_update = self._handed
            return out

        self.runtime.decide = timed  # type: ignore[method-assign]

    def _wrap_set_velocity(self) -> None:
        setv = self.link.set_velocity_body

        def timed(*args: float) -> None:
            setv(*args)
            self._handed = time.perf_counter()

        self.link.set_velocity_body = timed

    def _wrap_stream(self) -> None:
        send = self.link._send_setpoint

        def timed() -> None:
            send()
            now = time.perf_counter()
            if self.active:
                self.sends.append(now)
                if self._pending_update is not None:
                    self.stream_waits_s.append(now - self._pending_update)
                    self._pending_update = None

        self.link._send_setpoint = timed


def _ms(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(np.asarray(values) * 1e3, q)), 3) if values else None


async def fly(url: str, backend: str, duration_s: float, bundle: str = "default",
              record: Path | None = None) -> dict[str, Any]:
    policy = Policy.load(BUNDLED / bundle, expect_observation=RUNTIME_OBSERVATIONS)
    recorder = None
    record_calls: list[float] = []
    if record is not None:  # the recorder as `uavnav fly --log DIR --view` has it
        from autonomy.recording import Recorder, RecorderConfig

        recorder = Recorder(RecorderConfig(mcap_path=record, view_port=0),
                            goals_ne_m=TOUR_NE_M)
        inner = recorder.record

        def timed_record(rec: dict) -> None:
            t0 = time.perf_counter()
            inner(rec)
            record_calls.append(time.perf_counter() - t0)

        recorder.record = timed_record  # type: ignore[method-assign]
    link = open_link(url, backend)
    await link.connect(15.0)
    try:
        runtime = PolicyRuntime(link, policy, TOUR_NE_M,
                                shield=SafetyShield(SafetyConfig.for_room(30.0, 30.0)),
                                config=RuntimeConfig(max_flight_s=duration_s),
                                recorder=recorder)
        probe = Probe(link, runtime)
        marks: dict[str, float] = {}
        event = runtime.event

        def on_event(text: str, **fields: Any) -> None:
            event(text, **fields)
            if text == "offboard started":
                probe.active = True
                marks["wall"], marks["cpu"] = time.perf_counter(), time.process_time()

        runtime.event = on_event  # type: ignore[method-assign]
        task = asyncio.create_task(runtime.run(takeoff=True))
        result = await task
        wall = time.perf_counter() - marks["wall"]
        cpu = time.process_time() - marks["cpu"]
    finally:
        await link.close()
        if recorder is not None:
            recorder.close()
    intervals = np.diff(probe.sends) if len(probe.sends) > 1 else np.array([])
    period_s = getattr(link, "setpoint_period_s", None)
    return {
        "decision_latency_ms_p50": _ms(probe.latencies_s, 50),
        "decision_latency_ms_p99": _ms(probe.latencies_s, 99),
        "setpoint_rate_hz": round(len(probe.sends) / wall, 2) if probe.sends else None,
        "setpoint_jitter_ms_p99": (_ms(list(np.abs(intervals - period_s)), 99)
                                   if intervals.size and period_s else None),
        "cpu_percent": round(100.0 * cpu / wall, 2),
        "setpoint_stream_wait_ms_p50": _ms(probe.stream_waits_s, 50),
        "setpoint_stream_wait_ms_p99": _ms(probe.stream_waits_s, 99),
        "backend": backend, "bundle": bundle, "decisions": len(probe.latencies_s),
        "offboard_wall_s": round(wall, 2), "flight_status": result.status,
        "goals_reached": result.goals_reached, "interventions": result.interventions,
        "nominal_setpoint_rate_hz": round(1.0 / period_s, 2) if period_s else 20.0,
        "recording": None if recorder is None else {
            "record_call_us_p50": round(float(np.percentile(record_calls, 50)) * 1e6, 1),
            "record_call_us_p99": round(float(np.percentile(record_calls, 99)) * 1e6, 1),
            "messages": sum(recorder.counts.values()), "dropped": recorder.dropped},
        "targets": TARGETS,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--backend", choices=BACKENDS, default="pymavlink")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S",
                        help="vehicle seconds of offboard flight (default 60: 121 decisions)")
    parser.add_argument("--bundle", choices=("default", "building", "holonomic"),
                        default="default", help="the bundled policy to fly")
    parser.add_argument("--record", action="store_true",
                        help="fly with the recorder (an MCAP file and the live view, no "
                             "viewer), as `uavnav fly --log DIR --view` does")
    args = parser.parse_args(argv)
    remote, local = _free_ports()
    sim = subprocess.Popen(
        [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", "first", "--scenario", "empty-room",
         "--speed-factor", "1", "--seed", "0", "--no-gcs", "--port-api-remote", str(remote),
         "--port-api-local", str(local)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = asyncio.run(fly(f"udpin://127.0.0.1:{remote}", args.backend, args.duration,
                                  args.bundle, Path(tmp) / "f.mcap" if args.record else None))
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
