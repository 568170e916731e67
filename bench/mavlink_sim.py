"""Benchmark of the MAVLink simulated vehicle: how fast can it run, what does it cost.

    python bench/mavlink_sim.py --json

Runs ``python -m simvehicle.sim_cli`` as a subprocess on free loopback ports and listens on
the API link with a raw UDP socket (frame headers are read directly, so the client is much
cheaper than the vehicle). For each speed factor, after a warm-up, it counts every message
over a window and reads ATTITUDE.time_boot_ms to know how much *simulated* time passed.

* ``max_speed_factor``: the highest tried speed factor at which the vehicle still ran at
  >= 95 % of the asked speed and every default stream arrived at >= 90 % of its default rate
  per simulated second.
* ``cpu_per_vehicle_1x``: the vehicle process's CPU time over wall time at real time
  (1.0 = one core), measured over the window from ``/proc/PID/stat``.

Prints one JSON object with ``--json`` (details per speed factor under ``runs``).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MSG_ATTITUDE = 30
MSG_HEARTBEAT = 0


def _default_rates() -> tuple[dict[int, tuple[str, float]], dict[int, int]]:
    """The vehicle's default API-link rates {msgid: (name, Hz)} and messages per period."""
    from pymavlink.dialects.v20 import common as mavlink2

    from simvehicle.autopilot import AutopilotConfig
    from simvehicle.autopilot.streams import ONBOARD_RATES_HZ

    rates = {}
    for name, hz in ONBOARD_RATES_HZ.items():
        if hz > 0:
            rates[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")] = (name, float(hz))
    per_period = {
        mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR: len(AutopilotConfig().distance_sensor_orientations)
    }
    return rates, per_period


def _free_port() -> int:
    rng = random.Random()
    for _ in range(200):
        p = rng.randrange(20000, 60000)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                continue
        return p
    raise RuntimeError("no free UDP port")


def _cpu_s(pid: int) -> float:
    """utime + stime of a process in seconds (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def _frames(data: bytes):
    """(msgid, payload) of each MAVLink 2 frame in a datagram."""
    i = 0
    n = len(data)
    while i + 12 <= n and data[i] == 0xFD:
        plen = data[i + 1]
        flen = 12 + plen + (13 if data[i + 2] & 1 else 0)
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        yield msgid, data[i + 10 : i + 10 + plen]
        i += flen


def _place_hovering(sock: socket.socket, vehicle_port: int) -> None:
    """Sim control USER_1: put the vehicle hovering (armed, Hold) mid-room, so the
    physics runs as in flight."""
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    nan = float("nan")
    msg = mav.command_long_encode(1, 1, mavlink2.MAV_CMD_USER_1, 0, 15.0, 15.0, 0.0, 1.0,
                                  nan, nan, nan)
    sock.sendto(msg.pack(mav), ("127.0.0.1", vehicle_port))


def measure(speed: float, *, warmup_s: float, window_s: float, instances: int = 1,
            scenario: str = "empty-room", flying: bool = True) -> dict:
    api_local, api_remote = _free_port(), _free_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 * 1024 * 1024)
    sock.bind(("127.0.0.1", api_remote))
    sock.settimeout(0.2)
    cmd = [
        sys.executable, "-m", "simvehicle.sim_cli", "--spawn", "first", "--scenario", scenario,
        "--speed-factor", str(speed), "--instances", str(instances), "--no-gcs",
        "--port-api-local", str(api_local), "--port-api-remote", str(api_remote),
        "--bind-host", "127.0.0.1", "--duration", str(warmup_s + window_s + 30.0),
    ] + (["--sim-control"] if flying else [])
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        # Wait for the first datagram (process start-up, imports).
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            try:
                sock.recv(65536)
                break
            except TimeoutError:
                if proc.poll() is not None:
                    raise RuntimeError(f"simulator exited: {proc.stderr.read()}") from None
        if flying:
            _place_hovering(sock, api_local)
        time.sleep(warmup_s)
        while True:  # drain what queued during the warm-up
            try:
                sock.setblocking(False)
                sock.recv(65536)
            except BlockingIOError:
                break
        sock.setblocking(True)
        sock.settimeout(0.2)
        counts: dict[int, int] = {}
        t_first = t_last = None
        armed = None
        wall0 = time.monotonic()
        cpu0 = _cpu_s(proc.pid)
        datagrams = 0
        while True:
            now = time.monotonic()
            if now - wall0 >= window_s:
                break
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            datagrams += 1
            for msgid, payload in _frames(data):
                counts[msgid] = counts.get(msgid, 0) + 1
                if msgid == MSG_HEARTBEAT and len(payload) > 6:
                    armed = bool(payload[6] & 0x80)  # base_mode & MAV_MODE_FLAG_SAFETY_ARMED
                if msgid == MSG_ATTITUDE:
                    t_ms = struct.unpack("<I", (payload[:4] + b"\0\0\0\0")[:4])[0]
                    if t_first is None:
                        t_first = t_ms
                    t_last = t_ms
        wall = time.monotonic() - wall0
        cpu = _cpu_s(proc.pid) - cpu0
    finally:
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        sock.close()
    sim_dt = ((t_last or 0) - (t_first or 0)) / 1000.0
    rates = {}
    ok = sim_dt > 0
    table, per_period = _default_rates()
    for msgid, (name, hz) in table.items():
        got = counts.get(msgid, 0) / per_period.get(msgid, 1) / sim_dt if sim_dt > 0 else 0.0
        rates[name] = round(got, 2)
        # A 0.5 Hz stream shows 1-2 messages in a short window: judge it only when long enough.
        if hz * sim_dt >= 10:
            ok = ok and got >= 0.9 * hz
    achieved = sim_dt / wall if wall > 0 else 0.0
    ok = ok and achieved >= 0.95 * speed and (armed or not flying)
    slips = re.findall(r"(\d+) clock slips", err or "")
    return {
        "speed_factor": speed,
        "instances": instances,
        "flying": bool(flying and armed),
        "achieved_speed_factor": round(achieved, 2),
        "sim_time_s": round(sim_dt, 2),
        "wall_s": round(wall, 2),
        "cpu_share": round(cpu / wall, 4) if wall > 0 else None,
        "datagrams_received": datagrams,
        "rates_hz": rates,
        "clock_slips": int(slips[0]) if slips else None,
        "keeps_rates": bool(ok),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--speeds", default="1,10,25,50,75,100,150,200",
                    help="speed factors to try, ascending (stops at the first failure)")
    ap.add_argument("--warmup", type=float, default=1.0, help="wall seconds before measuring")
    ap.add_argument("--window", type=float, default=3.0, help="wall seconds measured")
    ap.add_argument("--instances-1x", type=int, default=4,
                    help="also measure this many vehicles in one process at 1x (0: skip)")
    args = ap.parse_args(argv)
    speeds = [float(s) for s in args.speeds.split(",")]
    runs = []
    best = 0.0
    cpu_1x = None
    for f in speeds:
        r = measure(f, warmup_s=args.warmup, window_s=args.window)
        runs.append(r)
        if f == 1.0:
            cpu_1x = r["cpu_share"]
        if not args.json:
            print(json.dumps(r), file=sys.stderr)
        if not r["keeps_rates"]:
            break
        best = f
    if cpu_1x is None:
        r = measure(1.0, warmup_s=args.warmup, window_s=args.window)
        runs.insert(0, r)
        cpu_1x = r["cpu_share"]
    result = {
        "max_speed_factor": best,
        "cpu_per_vehicle_1x": cpu_1x,
        "targets": {"max_speed_factor": ">= 50", "cpu_per_vehicle_1x": "<= 0.05"},
        "cores": os.cpu_count(),
        "runs": runs,
    }
    if args.instances_1x and args.instances_1x > 1:
        r = measure(1.0, warmup_s=args.warmup, window_s=args.window,
                    instances=args.instances_1x)
        result["cpu_per_vehicle_1x_multi"] = (
            round(r["cpu_share"] / args.instances_1x, 4) if r["cpu_share"] is not None else None
        )
        result["multi_instance_run"] = r
    print(json.dumps(result, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
