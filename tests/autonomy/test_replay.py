"""`uavnav replay` on the real PX4 SITL recording, and on damaged tlogs.

The recording (../shared/data/px4-sitl-flight-1) is the runtime flying a real PX4 SITL: with
the estimator of that flight (six states, velocity taken as an independent measurement) the
replay must reproduce the flight's own decisions, rejections and interventions; with the
velocity-error model it must fuse PX4's data without a single rejection.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from autonomy.estimator import EstimatorConfig
from autonomy.link.tlog import Tlog, TlogError, read_tlog
from autonomy.policy import Policy
from autonomy.replay import goals_from_flight_log, read_flight_log, replay
from training.cli import main as uavnav

REPO = Path(__file__).resolve().parents[2]
FLIGHT = REPO / ".." / "shared" / "data" / "px4-sitl-flight-1"
BUNDLE = REPO / "training" / "bundled" / "default"

pytestmark = pytest.mark.skipif(not (FLIGHT / "telemetry.tlog").is_file(),
                                reason="the shared PX4 SITL recording is not beside the repo")


@pytest.fixture(scope="module")
def tlog() -> Tlog:
    return read_tlog(FLIGHT / "telemetry.tlog")


@pytest.fixture(scope="module")
def flight() -> list[dict]:
    return read_flight_log(FLIGHT / "flight.jsonl")


@pytest.fixture(scope="module")
def policy() -> Policy:
    return Policy.load(BUNDLE)


@pytest.fixture(scope="module")
def report(tlog, flight, policy):
    return replay(tlog, policy, flight_log=flight)


def test_px4_recording_is_fused_without_rejections(report):
    s = report.estimator
    assert s["gated"] == 0 and s["resets"] == 0 and s["clock_resets"] == 0, s
    assert report.gated_times_s == [] and report.reset_times_s == []
    assert report.unhealthy_spans == []
    e = report.errors
    assert e["scored_positions"] > 5000
    assert e["position_rmse_m"] <= 0.05, e
    assert e["position_max_m"] < 0.2, e
    assert e["yaw_rmse_rad"] < 0.02, e
    # the modelled reported velocity (v + b) follows PX4's; nothing is gated
    assert e["reported_velocity_rmse_m_s"] < 0.06, e
    for kind in ("local_position", "attitude"):
        assert report.nis[kind]["gated"] == 0
        assert report.nis[kind]["max"] < report.nis[kind]["gate"]


def test_replay_decides_at_every_logged_decision_and_no_estimator_hold(report, flight):
    logged = [r for r in flight if "action" in r and "event" not in r]
    d = report.decisions
    assert d["count"] == d["compared"] == len(logged)
    assert "estimator_unhealthy" in d["logged_interventions"]  # the flight had them ...
    assert "estimator_unhealthy" not in d["interventions"]  # ... the replay has none
    assert d["same_action"] >= 0.85 * d["compared"]


def test_six_state_replay_reproduces_the_logged_flight(tlog, flight, policy):
    """The runtime's estimator of the flight (six states, 0.1 m position noise), replayed:
    the flight's own verdicts come back."""
    rep = replay(tlog, policy, flight_log=flight,
                 estimator_config=EstimatorConfig(reported_velocity_error_std_m_s=0.0,
                                                  position_std_m=0.1))
    d = rep.decisions
    assert d["same_safety_action"] >= d["compared"] - 2, d["differing"][:3]
    assert d["same_action"] >= d["compared"] - 5  # the policy's choice, before the shield
    mine = dict(d["interventions"])
    # the flight's estimator holds were beside walls: today's hold backs away there; the
    # estimator verdicts are the flight's (the obstacle interventions are today's braking
    # shield's, not the flight's forward stop)
    assert mine.pop("hold_backoff", 0) >= 1
    assert mine["estimator_unhealthy"] == d["logged_interventions"]["estimator_unhealthy"]
    assert rep.estimator["resets"] >= 2 and rep.estimator["gated"] >= 20
    spans = [(s["start_s"], s["end_s"]) for s in rep.unhealthy_spans]
    assert any(125.0 < a < 127.5 for a, _ in spans) and any(147.0 < a < 150.5 for a, _ in spans)
    assert rep.errors["position_rmse_m"] > 0.15


def test_replay_is_deterministic_and_goals_come_from_the_log(tlog, flight, policy):
    part = Tlog(tlog.path, tlog.messages[:12000])
    a = replay(part, policy, flight_log=flight)
    b = replay(part, policy, flight_log=flight)
    assert a.decisions["actions"] == b.decisions["actions"] and a.decisions["count"] > 20
    assert a.errors == b.errors
    assert goals_from_flight_log(flight) == [(24.0, 24.0), (0.0, 24.0), (24.0, 0.0), (0.0, 0.0)]


def _cut(tmp_path: Path, tlog: Tlog, records: int, name: str = "telemetry.tlog") -> Path:
    """The first ``records`` records of the recording as a tlog file."""
    data = (FLIGHT / "telemetry.tlog").read_bytes()
    out = tmp_path / name
    out.write_bytes(data[: tlog.messages[records].offset])
    return out


def test_cli_writes_json_and_png_for_a_good_log(tmp_path, tlog, capsys):
    path = _cut(tmp_path, tlog, 6000)
    png = tmp_path / "replay.png"
    assert uavnav(["replay", str(path), "--bundle", "none", "--json", "--png", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimator"]["gated"] == 0 and out["messages"]["LOCAL_POSITION_NED"] > 300
    assert out["decisions"]["count"] == 0  # estimator only
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("damage", ["truncated", "crc", "magic", "stamp"])
def test_damaged_tlog_names_the_byte_offset_and_writes_nothing(tmp_path, tlog, damage, capsys):
    path = _cut(tmp_path, tlog, 3000)
    data = bytearray(path.read_bytes())
    last = tlog.messages[2999].offset  # the final record
    bad = tlog.messages[1500].offset
    if damage == "truncated":
        data = data[: last + 8 + 5]  # its packet cut short
        expect, where = "cut short", last
    elif damage == "crc":
        data[bad + 8 + 12] ^= 0xFF  # a payload byte: the CRC no longer matches
        expect, where = "CRC", bad
    elif damage == "magic":
        data[bad + 8] = 0x55
        expect, where = "0x55", bad
    else:
        data = data + struct.pack(">I", 7)  # half a timestamp at the end
        expect, where = "too few", len(data) - 4
    path.write_bytes(bytes(data))
    with pytest.raises(TlogError) as err:
        read_tlog(path)
    assert err.value.offset == where and f"byte offset {where}" in str(err.value)
    assert expect in str(err.value)
    png = tmp_path / "out.png"
    assert uavnav(["replay", str(path), "--bundle", "none", "--png", str(png)]) == 2
    assert f"byte offset {where}" in capsys.readouterr().err
    assert not png.exists() and not list(tmp_path.glob("*.part"))
    if damage in ("truncated", "stamp"):
        part = read_tlog(path, allow_truncated=True)
        assert part.truncated_at == where and len(part.messages) == 2999 + (damage == "stamp")


def test_reading_only_some_message_ids_keeps_those_messages(tmp_path, tlog):
    path = _cut(tmp_path, tlog, 3000)
    lpos = 32  # LOCAL_POSITION_NED
    some = read_tlog(path, message_ids=frozenset({lpos}))
    assert {m.msg.get_type() for m in some.messages} == {"LOCAL_POSITION_NED"}
    full = [m for m in tlog.messages[:3000] if m.msg.get_msgId() == lpos]
    assert [m.offset for m in some.messages] == [m.offset for m in full]


def test_bad_inputs_are_reported(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(TlogError, match="no MAVLink message"):
        read_tlog(empty)
    assert uavnav(["replay", str(tmp_path / "missing.tlog")]) == 2
    assert "cannot read the tlog" in capsys.readouterr().err
    log = tmp_path / "flight.jsonl"
    log.write_text('{"t_s": 1.0, "event": "armed"}\nnot json\n')
    with pytest.raises(ValueError, match=r"flight.jsonl:2: not a JSON record"):
        read_flight_log(log)
