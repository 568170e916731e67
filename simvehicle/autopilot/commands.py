"""COMMAND_LONG / COMMAND_INT: one normalised form, retry detection, and the COMMAND_ACK.

Normalisation follows PX4's receiver: COMMAND_INT's x and y become param5 = x / 1e7 and
param6 = y / 1e7, z becomes param7; COMMAND_INT has no confirmation field.

Exactly one final ack per received copy. MAVSDK resends an unanswered command after 0.5 s
(up to 3 times) as an identical copy (confirmation stays 0); pymavlink clients may resend
with confirmation + 1. A copy is a *retry* when it comes from the same sender on the same
link, carries the same command id and bit-identical params (confirmation and COMMAND_INT's
current/autocontinue are not compared), arrives within ``window_s`` of the first copy, and
the vehicle's state has not changed since that copy was executed (``state_epoch``), and the
first copy was accepted. A retry is not executed again: it gets the first copy's final ack
again. A refused command is evaluated again on a retry (it changed nothing). Every copy therefore gets
exactly one final COMMAND_ACK, and a command executes once even when its ack was lost.
Read-only requests (REQUEST_MESSAGE and friends) are executed again on a retry so that a
lost reply is resent. MAVSDK ignores the repeated ack of a command it no longer waits for.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink2.MAV_RESULT_DENIED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
FAILED = mavlink2.MAV_RESULT_FAILED

# Requests that only read: re-executed on a retry (their reply may have been lost).
READ_ONLY_COMMANDS = frozenset(
    {
        mavlink2.MAV_CMD_REQUEST_MESSAGE,
        mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        mavlink2.MAV_CMD_GET_HOME_POSITION,
        mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL,
        mavlink2.MAV_CMD_USER_3,
    }
)


@dataclass(frozen=True)
class Command:
    """A received command in one form. params: param1..param7 (param5/6 of COMMAND_INT
    are x / 1e7, y / 1e7). source: (link, sysid, compid) of the sender."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int
    is_int: bool
    frame: int
    source: tuple[str, int, int]

    def p(self, i: int) -> float:
        """param i (1-based) as a float (NaN stays NaN)."""
        return self.params[i - 1]

    def p_int(self, i: int, default: int = 0) -> int:
        """param i rounded to an int; ``default`` for NaN/inf."""
        v = self.params[i - 1]
        return int(round(v)) if math.isfinite(v) else default

    def key(self) -> tuple:
        """Identity of a copy for retry detection (bit-exact params, NaN included)."""
        return (self.source, self.command, self.is_int, self.frame,
                struct.pack("<7d", *self.params))


def command_from_message(msg, link: str) -> Command:
    """Build a :class:`Command` from a decoded COMMAND_LONG or COMMAND_INT."""
    src = (link, int(msg.get_srcSystem()), int(msg.get_srcComponent()))
    if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_INT:
        params = (
            float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
            float(msg.x) / 1e7, float(msg.y) / 1e7, float(msg.z),
        )
        return Command(int(msg.command), params, 0, True, int(msg.frame), src)
    params = (
        float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
        float(msg.param5), float(msg.param6), float(msg.param7),
    )
    return Command(int(msg.command), params, int(msg.confirmation), False, 0, src)


@dataclass(frozen=True)
class Outcome:
    """A command's final result. ``result_param2``: the ack's int32 extra value (sim
    control puts answers there). ``replies``: messages for the sender's link, sent before
    the ack (e.g. the message a REQUEST_MESSAGE asked for)."""

    result: int
    result_param2: int = 0
    replies: tuple = ()


@dataclass
class _Executed:
    at_s: float
    epoch: int
    outcome: Outcome


@dataclass
class RetryFilter:
    """Remembers executed commands to recognise retried copies (see module doc)."""

    window_s: float = 3.0
    _seen: dict = field(default_factory=dict)

    def lookup(self, cmd: Command, now_s: float, epoch: int) -> Outcome | None:
        """The cached outcome if ``cmd`` is a retry of an executed copy, else None."""
        if cmd.command in READ_ONLY_COMMANDS:
            return None
        rec = self._seen.get(cmd.key())
        if rec is None or now_s - rec.at_s > self.window_s or rec.epoch != epoch:
            return None
        return rec.outcome

    def remember(self, cmd: Command, now_s: float, epoch: int, outcome: Outcome) -> None:
        """Record an executed copy; ``epoch`` is the state epoch *after* executing it.
        Only accepted commands are remembered: a refused one changed nothing, so a retry is
        evaluated afresh (its reason may be gone, e.g. setpoints now stream)."""
        if cmd.command in READ_ONLY_COMMANDS or outcome.result != ACCEPTED:
            return
        self._seen[cmd.key()] = _Executed(now_s, epoch, outcome)
        if len(self._seen) > 64:
            horizon = now_s - self.window_s
            self._seen = {k: v for k, v in self._seen.items() if v.at_s >= horizon}


def ack_message(codec, cmd: Command, outcome: Outcome):
    """COMMAND_ACK for ``cmd`` addressed to its sender (MAVSDK checks the target)."""
    _, sysid, compid = cmd.source
    return codec.command_ack_encode(
        cmd.command, outcome.result, 0, int(outcome.result_param2), sysid, compid
    )
