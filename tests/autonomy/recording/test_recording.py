"""The recorder: a flight against `uavnav sim` recorded to MCAP and served live.

The MCAP file is read back with the ``mcap`` reader and its protobuf decoder (what
Foxglove, Lichtblick and PlotJuggler read); the live view is subscribed to by a WebSocket
client speaking the Foxglove protocol (subprotocol ``foxglove.sdk.v1``) during the flight.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from autonomy import fly_cli
from autonomy.recording import Recorder, RecorderConfig, record_flight_log
from autonomy.recording import messages as m
from autonomy.runtime import FLIGHT_LOG
from tests.autonomy.recording.reading import read_mcap
from tests.autonomy.runtime.conftest import running_sim

pytestmark = pytest.mark.timeout(150)

REPO = Path(__file__).resolve().parents[3]
SHARED_FLIGHT = REPO / ".." / "shared" / "data" / "px4-sitl-flight-1"
SHARED_PLANNER_FLIGHT = REPO / ".." / "shared" / "data" / "px4-sitl-flight-3"  # with the planner

SCHEMAS = {"/tf": "foxglove.FrameTransforms", "/scan": "foxglove.LaserScan",
           "/vehicle": "foxglove.SceneUpdate", "/plan": "foxglove.SceneUpdate",
           "/map": "foxglove.Grid", "/events": "foxglove.Log",
           "/estimate": "uavnav.Estimate", "/setpoint": "uavnav.Setpoint"}


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveClient(threading.Thread):
    """Connects to the live view (retrying until the flight has started it), subscribes to
    ``topics`` and counts what arrives until the server goes away."""

    def __init__(self, port: int, topics: tuple[str, ...]) -> None:
        super().__init__(daemon=True)
        self.port, self.topics = port, topics
        self.received: Counter[str] = Counter()
        self.advertised: dict[str, str] = {}
        self.error: str | None = None

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        deadline = time.monotonic() + 60
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"],
                             open_timeout=2)
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.error = "the live view never came up"
                    return
                time.sleep(0.2)
        sub_topic: dict[int, str] = {}
        with ws:
            try:
                while True:
                    frame = ws.recv(timeout=30)
                    if isinstance(frame, str):
                        op = json.loads(frame)
                        if op.get("op") == "advertise":
                            subs = []
                            for c in op["channels"]:
                                self.advertised[c["topic"]] = c.get("schemaName", "")
                                if c["topic"] in self.topics:
                                    sub_topic[c["id"]] = c["topic"]
                                    subs.append({"id": c["id"], "channelId": c["id"]})
                            if subs:
                                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    elif frame[0] == 0x01:  # message data: opcode, subscription, time, payload
                        sub, _ = struct.unpack_from("<IQ", frame, 1)
                        self.received[sub_topic[sub]] += 1
            except (ConnectionClosed, TimeoutError):
                return


def test_a_flight_is_recorded_to_mcap_and_watched_live(tmp_path):
    port = _free_tcp_port()
    client = LiveClient(port, ("/scan", "/map", "/plan"))
    client.start()
    log = tmp_path / "log"
    with running_sim("cross-wall", "5,5,0") as sim:
        rc = fly_cli.main(["default", "--connect", sim.url, "--goal", "11,9", "--takeoff",
                           "--max-flight", "60", "--log", str(log), "--view", str(port)])
    client.join(timeout=30)
    assert rc == 0
    assert client.error is None
    # the live view: every channel advertised, scan, map and path received during the flight
    assert set(SCHEMAS) <= set(client.advertised)
    assert client.received["/scan"] >= 5 and client.received["/plan"] >= 5, client.received
    assert client.received["/map"] >= 1, client.received

    records = [json.loads(line) for line in (log / FLIGHT_LOG).read_text().splitlines()]
    decisions = [r for r in records if "event" not in r]
    with_estimate = [r for r in decisions if r.get("estimate")]
    events = [r for r in records if "event" in r and r["event"] != "planner map"]
    schemas, msgs = read_mcap(log / fly_cli.FLIGHT_MCAP)
    for topic, name in SCHEMAS.items():
        assert schemas[topic] == name, topic
    count = Counter(t for t, _, _ in msgs)
    # messages per channel against the flight's decisions and events
    assert count["/setpoint"] == len(decisions) > 10
    assert count["/tf"] == count["/vehicle"] == count["/estimate"] == len(with_estimate)
    assert count["/scan"] == sum("scan" in r for r in decisions) > 10
    assert count["/plan"] == sum("planner" in r for r in decisions) > 10
    assert count["/events"] == len(events)
    assert count["/shield"] == sum(bool(r["interventions"]) for r in decisions)
    t_flight = decisions[-1]["t_s"] - decisions[0]["t_s"]
    assert 1 <= count["/map"] <= t_flight / 1.0 + 2  # one map per vehicle second at most
    # timestamps on the vehicle clock, never going backwards
    times = np.array([lt for _, lt, _ in msgs], dtype=np.int64)
    assert (np.diff(times) >= 0).all()
    first_decision = next(lt for t, lt, _ in msgs if t == "/setpoint")
    assert first_decision == round(decisions[0]["t_s"] * 1e9)
    # one frame's content: the k-th scan's ranges are the k-th decision's scan
    scans = [d for t, _, d in msgs if t == "/scan"]
    logged = [r["scan"] for r in decisions if "scan" in r]
    k = len(scans) // 2
    cm = np.array(logged[k]["distances_cm"], dtype=float)
    ranges = np.array(scans[k].ranges)
    known = cm <= logged[k]["max_distance_cm"]
    assert np.allclose(ranges[known], cm[known] / 100.0)
    assert np.isinf(ranges[~known & (cm != m.UNKNOWN_CM)]).all()
    assert scans[k].frame_id == m.FRAME_BODY
    assert scans[k].start_angle == pytest.approx(math.radians(logged[k]["angle_offset_deg"]))
    # the vehicle's frame sits at the estimate
    tfs = [d for t, _, d in msgs if t == "/tf"]
    body = tfs[k].transforms[1]
    est = with_estimate[k]["estimate"]
    assert (body.parent_frame_id, body.child_frame_id) == (m.FRAME_NED, m.FRAME_BODY)
    assert (body.translation.x, body.translation.y) == pytest.approx(
        (est["north_m"], est["east_m"]))
    assert 2 * math.atan2(body.rotation.z, body.rotation.w) == pytest.approx(
        math.remainder(est["yaw_rad"], 2 * math.tau), abs=1e-9)
    # the last map shows walls and free space; the goals are drawn
    grid = [d for t, _, d in msgs if t == "/map"][-1]
    cells = np.frombuffer(grid.data, dtype=np.int8)
    assert (cells == m.OCCUPANCY_OCCUPIED).sum() > 20 and (cells == m.OCCUPANCY_FREE).sum() > 500
    plan = [d for t, _, d in msgs if t == "/plan"][-1]
    goals = next(e for e in plan.entities if e.id == "goals")
    assert [(s.pose.position.x, s.pose.position.y) for s in goals.spheres] == [(11.0, 9.0)]


def test_a_flight_log_converts_to_mcap(tmp_path):
    """The shared real PX4 SITL flight's log (no scans recorded then): estimate, setpoints,
    plan and events, one message per record."""
    records = [json.loads(line) for line in (SHARED_FLIGHT / FLIGHT_LOG).read_text().splitlines()]
    counts = record_flight_log(records, tmp_path / "f.mcap", layout={"size_ne_m": [30, 30]})
    schemas, msgs = read_mcap(tmp_path / "f.mcap")
    decisions = [r for r in records if "event" not in r]
    assert Counter(t for t, _, _ in msgs) == counts
    assert counts["/setpoint"] == len(decisions)
    assert counts["/tf"] == sum(bool(r.get("estimate")) for r in decisions)
    assert counts["/layout"] >= 1 and schemas["/layout"] == "foxglove.SceneUpdate"
    assert "/scan" not in counts


def test_replay_of_a_px4_flight_writes_the_same_picture(tmp_path, capsys):
    from autonomy.replay_cli import main

    out = tmp_path / "replay.mcap"
    assert main([str(SHARED_PLANNER_FLIGHT / "telemetry.tlog"), "--mcap", str(out)]) == 0
    assert f"recording: {out}" in capsys.readouterr().out
    schemas, msgs = read_mcap(out)
    count = Counter(t for t, _, _ in msgs)
    assert count["/scan"] > 100 and count["/tf"] == count["/setpoint"] > 100
    assert count["/map"] == 20  # the flight log's map snapshots
    assert count["/plan"] == count["/setpoint"]  # its plan at every decision
    assert schemas["/scan"] == "foxglove.LaserScan"


def test_a_recorder_that_cannot_keep_up_drops_and_counts_instead_of_blocking(tmp_path):
    rec = Recorder(RecorderConfig(mcap_path=tmp_path / "s.mcap", queue_size=1))
    decision = {"t_s": 1.0, "goal_index": 0, "setpoint": [0.0, 0.0]}
    t0 = time.perf_counter()
    for _ in range(300):  # far faster than the worker converts them
        rec.record(decision)
    handed_over_s = time.perf_counter() - t0
    rec.close()
    assert rec.dropped > 0
    assert rec.counts["/setpoint"] + rec.dropped == 300  # each one recorded or counted
    assert handed_over_s < 1.0  # returned at once: nothing waited for the worker
    _, msgs = read_mcap(tmp_path / "s.mcap")
    assert sum(t == "/setpoint" for t, _, _ in msgs) == rec.counts["/setpoint"]


def test_bad_recorder_input_is_refused_with_what_to_do(tmp_path, capsys):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        rc = fly_cli.main(["default", "--goal", "1,1", "--connect", "udpin://127.0.0.1:9",
                           "--view", str(busy.getsockname()[1]), "--mcap", "off"])
    finally:
        busy.close()
    err = capsys.readouterr().err
    assert rc == 2 and "cannot serve the live view" in err and "pick another port" in err
    bad = tmp_path / "layout.json"
    bad.write_text(json.dumps({"boxes": [[1, 2, "x", 1]]}))
    rc = fly_cli.main(["default", "--goal", "1,1", "--layout", str(bad)])
    assert rc == 2 and "boxes[0]" in capsys.readouterr().err
    with pytest.raises(ValueError, match="needs an mcap_path, a view_port or both"):
        RecorderConfig()


def test_the_simulator_serves_its_truth_on_the_same_channels():
    port = _free_tcp_port()
    client = LiveClient(port, ("/scan", "/tf", "/layout", "/vehicle"))
    with running_sim("paper-room", "3,3,0", extra_args=("--view", str(port))):
        client.start()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                client.received["/scan"] >= 5 and client.received["/layout"] >= 1):
            time.sleep(0.2)
    client.join(timeout=40)
    assert client.error is None
    assert client.advertised["/scan"] == "foxglove.LaserScan"
    assert client.advertised["/tf"] == "foxglove.FrameTransforms"
    assert client.received["/scan"] >= 5 and client.received["/tf"] >= 5, client.received
    assert client.received["/layout"] >= 1 and client.received["/vehicle"] >= 5


def test_the_shipped_viewer_layout_is_the_generated_one_and_names_recorded_topics(tmp_path):
    from autonomy.recording import layout as lay
    from autonomy.recording.recorder import _Writer

    shipped = (REPO / "docs" / "recording-layout.json").read_text()
    assert shipped == lay.layout_json(), "regenerate: python -m autonomy.recording.layout"
    data = json.loads(shipped)
    ids = set(data["configById"])
    tree = data["layout"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(
            node["second"])

    assert set(leaves(tree)) == ids  # every panel is placed, none is missing
    with Recorder(RecorderConfig(mcap_path=tmp_path / "x.mcap", worker="inline")) as rec:
        assert isinstance(rec._inline, _Writer)
        topics = set(rec._inline._ch)
    (tmp_path / "x.mcap").unlink()
    three_d = data["configById"][lay.THREE_D]
    assert set(three_d["topics"]) <= topics
    plot_topics = {p["value"].split(".")[0] for p in data["configById"][lay.PLOT]["paths"]}
    assert plot_topics <= topics
    assert {data["configById"][k]["topicToRender"] for k in (lay.EVENTS, lay.SHIELD)} <= topics


def test_maps_go_through_shared_memory_and_a_torn_one_is_dropped():
    from autonomy.recording.shared_map import MapReader, MapWriter

    w, r = MapWriter(), MapReader()
    try:
        a = np.arange(12, dtype=np.float32).reshape(3, 4)
        name, shape, seq = w.write(a)
        assert np.array_equal(r.read(name, shape, seq), a)
        # two more maps: the first segment is written again, its old map is gone
        w.write(a + 1)
        name3, _, seq3 = w.write(a + 2)
        assert name3 == name and r.read(name, shape, seq) is None
        assert np.array_equal(r.read(name3, shape, seq3), a + 2)
        big = np.ones((50, 60), dtype=np.float32)  # the map grew: new segments
        name4, shape4, seq4 = w.write(big)
        assert name4 != name and np.array_equal(r.read(name4, shape4, seq4), big)
    finally:
        r.close()
        w.close()
