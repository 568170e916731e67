"""Helpers for mission tests: items built from local NED points, and a client-side upload
that answers each MISSION_REQUEST_INT as a ground station does."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from tests.simvehicle.autopilot.harness import Pair

NAN = math.nan
REL = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def item(pair: Pair, seq: int, n: float, e: float, alt_m: float, *,
         command: int = mavlink2.MAV_CMD_NAV_WAYPOINT, frame: int = REL, hold_s: float = 0.0,
         radius_m: float = 0.0, yaw_deg: float = NAN, current: int = 0, autocontinue: int = 1,
         mission_type: int = 0):
    """MISSION_ITEM_INT at local (n, e) m, ``alt_m`` above home (relative frame)."""
    lat, lon, _ = pair.ap.geo.to_global(n, e, 0.0)
    return pair.client.mission_item_int_encode(
        1, 1, seq, frame, command, current, autocontinue, hold_s, radius_m, 0.0, yaw_deg,
        lat, lon, alt_m, mission_type)


def do_item(pair: Pair, seq: int, command: int, p1: float = 0.0, p2: float = 0.0,
            p3: float = 0.0, p4: float = 0.0):
    """A MISSION_ITEM_INT without a position (frame MISSION)."""
    return pair.client.mission_item_int_encode(
        1, 1, seq, mavlink2.MAV_FRAME_MISSION, command, 0, 1, p1, p2, p3, p4, 0, 0, 0.0, 0)


def upload(pair: Pair, items: list, mission_type: int = 0, count: int | None = None):
    """Upload ``items`` (answering requests in order); returns the final MISSION_ACK or
    None when the vehicle stopped asking without one."""
    start = len(pair.received)
    pair.send(pair.client.mission_count_encode(
        1, 1, len(items) if count is None else count, mission_type))
    for _ in range(len(items) + 2):
        new = [r.msg for r in pair.received[start:]]
        start = len(pair.received)
        acks = [m for m in new if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks[-1]
        reqs = [m for m in new if m.get_type() == "MISSION_REQUEST_INT"]
        if not reqs or reqs[-1].seq >= len(items):
            return None
        pair.send(items[reqs[-1].seq])
    return None


def download(pair: Pair, mission_type: int = 0) -> list:
    """MISSION_REQUEST_LIST then every item with MISSION_REQUEST_INT, then the ack."""
    start = len(pair.received)
    pair.send(pair.client.mission_request_list_encode(1, 1, mission_type))
    (count,) = [r.msg for r in pair.received[start:] if r.msg.get_type() == "MISSION_COUNT"]
    out = []
    for seq in range(count.count):
        start = len(pair.received)
        pair.send(pair.client.mission_request_int_encode(1, 1, seq, mission_type))
        (got,) = [r.msg for r in pair.received[start:] if r.msg.get_type() == "MISSION_ITEM_INT"]
        out.append(got)
    pair.send(pair.client.mission_ack_encode(1, 1, 0, mission_type))
    return out
