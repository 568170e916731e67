"""Every refused command (DENIED, TEMPORARILY_REJECTED, FAILED) comes with a STATUSTEXT
giving the reason, sent before its COMMAND_ACK, in PX4's wording where PX4 has one."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering

M = mavlink2
REFUSED = {M.MAV_RESULT_DENIED, M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_FAILED}
NAN = math.nan


CASES = [
    ("arm in Land", "ground", lambda p: (p.set_mode(4, 6), p.command(400, 1)), 400,
     "Arming denied: Resolve system health failures first"),
    ("disarm in the air", "air", lambda p: p.command(400, 0), 400,
     "Disarming denied: not landed"),
    ("offboard without setpoints", "air", lambda p: p.set_mode(6), 176,
     "Switching to Offboard is currently not available"),
    ("mission without a plan", "air", lambda p: p.set_mode(4, 4), 176,
     "Switching to Mission is currently not available"),
    ("interval of HEARTBEAT", "ground", lambda p: p.command(511, 0, 100000), 511,
     "SET_MESSAGE_INTERVAL: message 0 cannot be streamed at that interval"),
    ("unknown message requested", "ground", lambda p: p.command(512, 4321), 512,
     "REQUEST_MESSAGE: message 4321 is not available"),
    ("reposition outside the room", "air", lambda p: p.command(
        M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 40.0, 8.0, 490.0), M.MAV_CMD_DO_REPOSITION,
     "Reposition command rejected: "),
    ("mission start without a plan", "ground", lambda p: p.command(M.MAV_CMD_MISSION_START),
     M.MAV_CMD_MISSION_START, "Mission: no valid mission"),
    ("set current without a plan", "ground", lambda p: p.command(
        M.MAV_CMD_DO_SET_MISSION_CURRENT, 3), M.MAV_CMD_DO_SET_MISSION_CURRENT,
     "WPM: WP CURR CMD: Not in list"),
]


@pytest.mark.parametrize("what,where,act,command,text", CASES, ids=[c[0] for c in CASES])
def test_a_refused_command_says_why_before_its_ack(what, where, act, command, text):
    pair = make_pair()
    if where == "air":
        armed_hovering(pair, until=8.0)
    act(pair)
    ack = pair.last_ack(command)
    assert ack.result in REFUSED, what
    texts = pair.texts()
    assert any(t.startswith(text) for t in texts), (what, texts)
    # and the reason went out before the ack
    idx_text = max(i for i, r in enumerate(pair.received) if r.msg.get_type() == "STATUSTEXT")
    idx_ack = max(i for i, r in enumerate(pair.received) if r.msg.get_type() == "COMMAND_ACK"
                  and r.msg.command == command)
    assert idx_text < idx_ack


def test_a_refusal_without_its_own_reason_gets_a_generic_text(monkeypatch):
    pair = make_pair()
    from simvehicle.autopilot.commands import Outcome
    monkeypatch.setattr(type(pair.ap), "_execute", lambda self, cmd: Outcome(M.MAV_RESULT_DENIED))
    pair.command(M.MAV_CMD_DO_SET_HOME, 1)
    assert pair.last_ack(M.MAV_CMD_DO_SET_HOME).result == M.MAV_RESULT_DENIED
    assert "Command DO_SET_HOME (179) denied" in pair.texts()
