"""Range sources merged as PX4's CollisionPrevention merges them; frame headers; duplicates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autonomy.link.base import _obstacle_distance_message
from autonomy.link.frames import split_frames
from autonomy.link.ranges import UINT16_UNKNOWN, RangeMergeConfig, RangeMerger
from autonomy.link.topology import (
    DUPLICATE_WINDOW_S,
    ROLE_AUTOPILOT,
    ROLE_COMPONENT,
    ROLE_FOREIGN,
    ROLE_RANGE,
    ROLE_UNKNOWN,
    LinkTopology,
)


def _od(distances, increment=10.0, offset=0.0, max_cm=1000, min_cm=10, frame=12):
    d = list(distances) + [UINT16_UNKNOWN] * (72 - len(distances))
    return mavlink2.MAVLink_obstacle_distance_message(
        0, 0, d, int(increment), min_cm, max_cm, float(increment), float(offset), frame)


def _ds(cm, orientation, sensor_id=0, fov_deg=45.0, max_cm=1000):
    return mavlink2.MAVLink_distance_sensor_message(
        0, 10, max_cm, cm, 0, sensor_id, orientation, 255, math.radians(fov_deg), 0.0,
        [0.0] * 4, 0)


def _merger(**kw):
    return RangeMerger(_obstacle_distance_message, RangeMergeConfig(**kw))


def test_one_source_passes_through_unchanged():
    m = _merger()
    msg = _od([300 + i for i in range(36)])
    assert m.add(msg, 1, 1, 10.0) is msg
    nxt = _od([200] * 36)
    assert m.add(nxt, 1, 1, 10.1) is nxt


def test_two_sources_merge_newest_per_sector_and_unknown_never_enters():
    m = _merger()
    lidar = _od([500] * 36)  # 360 deg, 10 deg sectors, 10 m
    m.add(lidar, 1, 1, 10.0)
    # a forward camera (5 deg sectors, +-20 deg known, the rest unknown), same range
    cam = [UINT16_UNKNOWN] * 72
    for k in (0, 1, 2, 3, 4):
        cam[k] = 150
    for k in (68, 69, 70, 71):
        cam[k] = 160
    merged = m.add(_od(cam, increment=5.0), 1, 196, 10.05)
    d = np.asarray(merged.distances)
    # merged sector i (centre 10 i deg) takes camera element ceil(10 i / 5) = 2 i (PX4)
    assert d[0] == 150 and d[1] == 150 and d[2] == 150  # 0, 10, 20 deg: camera 0, 2, 4
    assert d[34] == d[35] == 160  # 340, 350 deg: camera elements 68, 70
    assert (d[3:34] == 500).all()  # where the camera says unknown, the lidar stays
    assert (d[36:] == UINT16_UNKNOWN).all()
    assert merged.increment_f == 10.0 and merged.max_distance == 1000
    # the lidar's next scan is newer: it wins again everywhere it knows
    newer = m.add(_od([400] * 36), 1, 1, 10.1)
    assert (np.asarray(newer.distances)[:36] == 400).all()


def test_px4_enter_data_rule_a_shorter_sensor_free_reading_does_not_clear_a_long_range_hit():
    m = _merger()
    m.add(_od([700] * 36, max_cm=1000), 1, 1, 5.0)  # long lidar: obstacle at 7 m
    # a 4 m sensor reports "free" (its max + 1) everywhere: PX4 keeps the 7 m hits
    short_free = _od([401] * 36, max_cm=400)
    merged = m.add(short_free, 1, 196, 5.05)
    assert (np.asarray(merged.distances)[:36] == 700).all()
    # but an in-range reading of the shorter sensor replaces them (closer, same or less range)
    merged = m.add(_od([250] * 36, max_cm=400), 1, 196, 5.1)
    assert (np.asarray(merged.distances)[:36] == 250).all()


def test_stale_sources_stop_counting():
    m = _merger()
    m.add(_od([500] * 36), 1, 1, 1.0)
    m.add(_od([100] * 36), 1, 196, 1.0)
    merged = m.add(_od([600] * 36), 1, 1, 2.0)  # the camera is 1 s old: stale
    assert (np.asarray(merged.distances)[:36] == 600).all()


def test_distance_sensors_fill_in_only_without_a_scan_unless_merge():
    fallback = _merger()
    assert fallback.add(_ds(300, 0), 1, 1, 1.0) is not None  # no scan: 5 deg bins from it
    only_ds = fallback.merge(1.0)
    d = np.asarray(only_ds.distances)
    assert only_ds.increment_f == 5.0
    assert d[0] == 300 and d[4] == 300 and d[71] == 300 and d[10] == UINT16_UNKNOWN
    scan = _od([800] * 36)
    assert fallback.add(scan, 1, 1, 1.05) is not None
    assert fallback.add(_ds(300, 0), 1, 1, 1.1) is scan  # the scan stands alone
    merge = _merger(distance_sensors="merge")
    merge.add(scan, 1, 1, 1.0)
    merged = merge.add(_ds(300, 2), 1, 1, 1.05)  # right-facing cone, 45 deg: 70..110 deg
    d = np.asarray(merged.distances)
    assert (d[7:12] == 300).all() and d[6] == 800 and d[12] == 800


def test_an_earth_frame_scan_is_turned_by_the_vehicle_yaw_and_bad_frames_are_refused():
    events = []
    m = RangeMerger(_obstacle_distance_message, on_event=events.append)
    m.add(_od([900] * 36), 1, 1, 1.0)
    north = [UINT16_UNKNOWN] * 36
    north[9] = 120  # 90 deg from north = east
    merged = m.add(_od(north, frame=mavlink2.MAV_FRAME_LOCAL_NED), 1, 196, 1.05,
                   yaw_rad=math.pi / 2)  # the vehicle faces east
    assert np.asarray(merged.distances)[0] == 120  # dead ahead in the body frame
    assert m.add(_od([50] * 36, frame=mavlink2.MAV_FRAME_BODY_NED), 1, 197, 1.1) is None
    assert any("unsupported frame" in e for e in events)


def _frame(mav, msg) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def test_split_frames_reads_v1_and_v2_headers_and_skips_junk():
    v2 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=100)
    hb = _frame(v2, v2.heartbeat_encode(mavlink2.MAV_TYPE_CAMERA, mavlink2.MAV_AUTOPILOT_INVALID,
                                        0, 0, 4))
    att = _frame(v2, v2.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0))
    # MAVLink 1: 0xFE, len, seq, sysid, compid, msgid, payload, checksum
    v1 = bytes([0xFE, 9, 42, 7, 1, 0]) + bytes([0, 0, 0, 0, 2, 12, 0, 3, 3]) + b"\x34\x12"
    frames, junk = split_frames(b"\x01\x02" + hb + att + v1)
    assert junk == 2
    assert [(f.system_id, f.component_id, f.msg_id, f.seq) for f in frames] == \
        [(1, 100, 0, 0), (1, 100, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 1), (7, 1, 0, 42)]
    assert frames[2].checksum == 0x1234 and frames[2].heartbeat_autopilot() == (2, 12)
    assert frames[0].heartbeat_autopilot() == (mavlink2.MAV_TYPE_CAMERA,
                                               mavlink2.MAV_AUTOPILOT_INVALID)
    assert frames[1].heartbeat_autopilot() is None
    parsed = mavlink2.MAVLink(None).parse_buffer(hb)
    assert frames[0].checksum == parsed[0].get_crc()
    # a truncated frame at the end is not a frame
    frames, junk = split_frames(att[:-3])
    assert frames == [] and junk == len(att) - 3


def test_topology_owner_of_each_message_and_duplicates():
    events = []
    topo = LinkTopology(on_event=events.append)
    assert topo.classify("ATTITUDE", 1, 1, now_s=0.0) == ROLE_UNKNOWN
    # the bridge's heartbeat before the autopilot's: announced once the system is known
    assert topo.classify("HEARTBEAT", 1, 196, mav_type=18, autopilot=8, now_s=0.0) == \
        ROLE_UNKNOWN
    assert events == []
    assert topo.classify("HEARTBEAT", 1, 196, mav_type=18, autopilot=8, now_s=0.0) == \
        ROLE_UNKNOWN  # an onboard controller is not the autopilot
    assert topo.classify("HEARTBEAT", 1, 1, mav_type=2, autopilot=12, address=("a", 1),
                         now_s=0.1) == ROLE_AUTOPILOT
    assert topo.autopilot_address == ("a", 1)
    assert events == ["obstacle avoidance (196) of system 1 on the link (MAV_TYPE 18): only "
                      "its range data are read"]
    assert topo.classify("HEARTBEAT", 1, 196, mav_type=18, autopilot=8, now_s=0.2) == \
        ROLE_COMPONENT
    assert topo.classify("OBSTACLE_DISTANCE", 1, 196, now_s=0.2) == ROLE_RANGE
    assert topo.classify("HEARTBEAT", 255, 190, mav_type=6, autopilot=8, now_s=0.3) == \
        ROLE_FOREIGN
    assert topo.classify("ATTITUDE", 2, 1, now_s=0.3) == ROLE_FOREIGN
    assert any(e.startswith("ground station on the link: system 255") for e in events)
    # the same (sequence, checksum) of the same component within the window: a copy
    assert not topo.is_duplicate(1, 1, (7, 0xBEEF), 1.0)
    assert topo.is_duplicate(1, 1, (7, 0xBEEF), 1.001)
    assert not topo.is_duplicate(1, 196, (7, 0xBEEF), 1.001)  # another component
    assert not topo.is_duplicate(1, 1, (7, 0xBEEF), 1.0 + DUPLICATE_WINDOW_S + 0.1)
    assert topo.dropped["duplicate"] == 1


@pytest.mark.parametrize("target", [0, 1])
def test_a_second_autopilot_of_another_system_is_not_taken(target):
    topo = LinkTopology(target_system=target)
    assert topo.classify("HEARTBEAT", 1, 1, mav_type=2, autopilot=12, now_s=0.0) == \
        ROLE_AUTOPILOT
    assert topo.classify("HEARTBEAT", 2, 1, mav_type=2, autopilot=12, now_s=0.0) == \
        ROLE_FOREIGN
    assert topo.target_system == 1
