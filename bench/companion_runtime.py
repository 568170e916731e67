"""Memory (RSS) and CPU of `uavnav fly` while it flies the simulated vehicle; prints JSON.

The simulated vehicle runs in this interpreter's environment (``python -m
simvehicle.sim_cli``, paper-room); the runtime runs from ``--uavnav`` (e.g. the companion
install's ``/opt/uavnav/venv/bin/uavnav``) in its own process, which is sampled every
0.2 s from /proc (Linux): resident set size and user+system CPU time. CPU percent is one
core = 100 %, over the offboard phase only (from "offboard started" to the end).

With ``--speed-factor 1`` the runtime does what it does on a real vehicle: setpoints at
25 Hz (wall clock), one policy decision per 0.5 s. ``--speed-factor 10`` runs the vehicle
clock ten times faster, so the runtime takes 20 decisions per wall second and digests ten
times the telemetry: an upper bound.

    python bench/companion_runtime.py --uavnav /opt/uavnav/venv/bin/uavnav \\
        --bundle exported/ --speed-factor 1 --laps 1
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOUR_NE_M = ((9.0, 9.0), (3.0, 15.0), (9.0, 21.0), (15.0, 27.0), (27.0, 27.0), (27.0, 3.0),
             (3.0, 3.0))
PAGE_KB = os.sysconf("SC_PAGE_SIZE") // 1024
TICKS = os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sample(pid: int) -> tuple[float, float] | None:
    """(rss MiB, cpu seconds user+system) of ``pid``, None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        statm = Path(f"/proc/{pid}/statm").read_text().split()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / TICKS  # utime, stime
    return int(statm[1]) * PAGE_KB / 1024.0, cpu_s


def measure(uavnav: str, bundle: str, speed_factor: float, laps: int,
            inference: str | None, legs: int | None = None) -> dict:
    api, local = _free_port(), _free_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "simvehicle.sim_cli", "--spawn", "first", "--scenario", "paper-room",
         "--speed-factor", str(speed_factor), "--no-gcs", "--port-api-remote", str(api),
         "--port-api-local", str(local)], cwd=REPO, stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT)
    goals = [g for _ in range(laps) for g in TOUR_NE_M][:legs]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [uavnav, "fly", bundle, "--connect", f"udpin://127.0.0.1:{api}", "--takeoff",
               "--land-at-end", "--geofence", "0,30,0,30", "--connect-timeout", "20",
               "--max-flight", "900", "--log", tmp]
        if inference:
            cmd += ["--inference", inference]
        for n, e in goals:
            cmd += ["--goal", f"{n:g},{e:g}"]
        t0 = time.monotonic()
        fly = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
        lines: list[tuple[float, str]] = []

        def reader() -> None:
            for line in fly.stdout:  # type: ignore[union-attr]
                lines.append((time.monotonic(), line.rstrip()))

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        samples: list[tuple[float, float, float]] = []
        while fly.poll() is None:
            s = _sample(fly.pid)
            if s is not None:
                samples.append((time.monotonic(), *s))
            time.sleep(0.2)
        th.join(5)
        sim.terminate()
        sim.wait(10)
        records = [json.loads(x) for x in (Path(tmp) / "flight.jsonl").read_text().splitlines()]
    start = next((t for t, text in lines if "offboard started" in text), None)
    flying = [s for s in samples if start is not None and s[0] >= start]
    if len(flying) < 2:
        raise SystemExit(f"no offboard phase measured; runtime said: {lines[-5:]}")
    (ta, _, ca), (tb, _, cb) = flying[0], flying[-1]
    decisions = [r for r in records if "event" not in r]
    walls = [r["wall_s"] for r in decisions]
    backend = next((text for _, text in lines if "inference" in text), "")
    return {
        "uavnav": uavnav, "bundle": bundle, "speed_factor": speed_factor,
        "inference": backend.split("inference ", 1)[-1].rstrip(")"),
        "exit_code": fly.returncode, "result": lines[-1][1] if lines else "",
        "offboard_wall_s": round(tb - ta, 1),
        "startup_to_offboard_s": round(start - t0, 2),
        "cpu_percent_offboard": round(100.0 * (cb - ca) / (tb - ta), 1),
        "rss_mib_median_offboard": round(sorted(s[1] for s in flying)[len(flying) // 2], 1),
        "rss_mib_peak": round(max(s[1] for s in samples), 1),
        "decisions": len(decisions),
        "decisions_per_wall_s": round((len(walls) - 1) / (walls[-1] - walls[0]), 2)
        if len(walls) > 1 else None,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor()}",
        "python": platform.python_version(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavnav", default=str(Path(sys.executable).parent / "uavnav"),
                    help="uavnav console script to measure (default: this environment's)")
    ap.add_argument("--bundle", default="default", help="bundle for `uavnav fly`")
    ap.add_argument("--speed-factor", type=float, default=1.0)
    ap.add_argument("--laps", type=int, default=1, help="times round the 7-goal tour")
    ap.add_argument("--legs", type=int, help="fly only the first LEGS goals")
    ap.add_argument("--inference", help="pass --inference to uavnav fly")
    ap.add_argument("--json", action="store_true", help="(always JSON; kept for bench/ habit)")
    a = ap.parse_args(argv)
    print(json.dumps(measure(a.uavnav, a.bundle, a.speed_factor, a.laps, a.inference,
                                     a.legs),
                     indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
