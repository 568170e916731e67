"""Unit tests of the safety layer: shield, geofence, link loss, estimator health."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from autonomy.safety import RangeScan, SafetyConfig, SafetyInput, SafetyShield

FREE_CM = 1001  # max_distance_cm + 1 = nothing in range


def scan(t_s: float = 10.0, ahead_cm: int | None = None, fill: int = FREE_CM) -> RangeScan:
    d = np.full(72, fill, dtype=np.uint16)
    if ahead_cm is not None:
        d[0] = ahead_cm  # sector 0 is centred on body forward
    return RangeScan(d, 5.0, 0.0, 1000.0, t_s)


def situation(**kw) -> SafetyInput:
    base = dict(t_s=10.0, telemetry_age_s=0.05, estimator_healthy=True, pos_ne_m=(5.0, 5.0),
                yaw_rad=0.0, scan=scan(), vel_ne_m_s=(0.0, 0.0))
    base.update(kw)
    return SafetyInput(**base)


def test_clear_path_passes_setpoint_unchanged():
    d = SafetyShield().filter(1.0, 0.1, situation())
    assert (d.action, d.forward_m_s, d.yaw_rate_rad_s, d.interventions) == ("fly", 1.0, 0.1, ())


def test_obstacle_ahead_stops_forward_but_keeps_turning():
    shield = SafetyShield(SafetyConfig(min_distance_m=0.5))
    d = shield.filter(1.0, -0.1, situation(scan=scan(ahead_cm=90), vel_ne_m_s=(0.8, 0.0)))
    assert d.forward_m_s == 0.0 and d.yaw_rate_rad_s == -0.1
    assert d.interventions == ("obstacle_stop",)
    assert shield.counts["obstacle_stop"] == 1


def test_speed_is_cut_to_what_can_still_brake_in_time():
    """Closer or faster: less speed; the flown speed's braking path keeps min_distance_m."""
    got = {}
    for ahead, v in ((400, 0.0), (200, 0.0), (200, 0.8), (90, 0.0)):
        shield = SafetyShield(SafetyConfig(guide_angle_deg=0.0))
        got[(ahead, v)] = shield.filter(1.0, 0.0, situation(
            scan=scan(ahead_cm=ahead), vel_ne_m_s=(v, 0.0))).forward_m_s
    assert got[(400, 0.0)] == 1.0
    assert got[(400, 0.0)] >= got[(200, 0.0)] >= got[(200, 0.8)]
    assert got[(200, 0.0)] > got[(90, 0.0)]
    assert got[(200, 0.8)] < 1.0


def test_obstacle_beside_or_behind_limits_motion_towards_it_only():
    shield = SafetyShield(SafetyConfig(min_distance_m=0.5, guide_angle_deg=0.0))
    d = np.full(72, FREE_CM, dtype=np.uint16)
    d[10:27] = 80  # a wall on the right (50-130 deg), 0.8 m
    side = RangeScan(d, 5.0, 0.0, 1000.0, 10.0)
    assert shield.filter(1.0, 0.0, situation(scan=side)).forward_m_s == 1.0
    behind = np.full(72, FREE_CM, dtype=np.uint16)
    behind[30:42] = 40  # 0.4 m behind: flying forward away from it is fine
    assert shield.filter(1.0, 0.0, situation(scan=RangeScan(behind, 5.0, 0.0, 1000.0, 10.0))
                         ).forward_m_s == 1.0
    # drifting right at 0.4 m/s (the estimate's velocity): even braking now reaches the wall
    drift = shield.filter(1.0, 0.0, situation(scan=side, vel_ne_m_s=(0.0, 0.4)))
    assert drift.forward_m_s == 0.0 and "obstacle_stop" in drift.interventions
    # turning right at 1 m/s sweeps the path into it
    turning = shield.filter(1.0, 2 / 12, situation(scan=side, yaw_rad=0.0))
    assert turning.forward_m_s <= 1.0


def test_blocked_forward_slides_within_the_guidance_angle():
    d = np.full(72, FREE_CM, dtype=np.uint16)
    d[0:3] = 130  # a narrow obstacle ahead, 1.3 m, from -2.5 to 12.5 deg
    ahead = RangeScan(d, 5.0, 0.0, 1000.0, 10.0)
    slide = SafetyShield(SafetyConfig(guide_angle_deg=30.0)).filter(
        1.0, 0.0, situation(scan=ahead, vel_ne_m_s=(0.3, 0.0)))
    assert slide.interventions == ("obstacle_slide",)
    assert slide.right_m_s != 0.0 and slide.yaw_rate_rad_s == 0.0
    assert math.hypot(slide.forward_m_s, slide.right_m_s) <= 1.0 + 1e-9
    assert abs(math.atan2(slide.right_m_s, slide.forward_m_s)) <= math.radians(30.0) + 1e-9
    stop = SafetyShield(SafetyConfig(guide_angle_deg=0.0)).filter(
        1.0, 0.0, situation(scan=ahead, vel_ne_m_s=(0.3, 0.0)))
    assert stop.right_m_s == 0.0 and stop.forward_m_s < slide.forward_m_s


def test_unknown_or_stale_range_data_blocks_motion_into_it_but_not_turning():
    shield = SafetyShield(SafetyConfig(guide_angle_deg=0.0))
    unknown = scan(fill=65535)
    d = shield.filter(1.0, 0.1, situation(scan=unknown))
    assert d.interventions == ("no_range_data",) and d.forward_m_s < 0.5
    assert d.yaw_rate_rad_s == 0.1  # a stop still turns
    stale = shield.filter(1.0, 0.1, situation(scan=scan(t_s=9.0)))
    assert stale.interventions == ("stale_range_data",) and stale.forward_m_s < 0.5
    assert stale.yaw_rate_rad_s == 0.1
    none = shield.filter(1.0, 0.0, situation(scan=None))
    assert none.forward_m_s < 0.5 and none.interventions == ("stale_range_data",)
    # a sector without data only blocks its own direction
    part = np.full(72, FREE_CM, dtype=np.uint16)
    part[30:42] = 65535  # behind
    assert shield.filter(1.0, 0.0, situation(scan=RangeScan(part, 5.0, 0.0, 1000.0, 10.0))
                         ).forward_m_s == 1.0
    go = SafetyShield(SafetyConfig(go_no_data=True)).filter(1.0, 0.0, situation(scan=unknown))
    assert go.forward_m_s == 1.0  # CP_GO_NO_DATA


def test_geofence_stops_outward_motion_but_allows_coming_back():
    shield = SafetyShield(SafetyConfig.for_room(30.0, 30.0, geofence_margin_m=0.5))
    near_north_wall = situation(pos_ne_m=(29.0, 15.0), yaw_rad=0.0)
    d = shield.filter(1.0, 0.0, near_north_wall)
    assert d.forward_m_s == 0.0 and d.interventions == ("geofence",)
    back = situation(pos_ne_m=(29.8, 15.0), yaw_rad=math.pi)  # outside margin, facing in
    assert shield.filter(1.0, 0.0, back).forward_m_s == 1.0


def test_link_loss_holds_or_lands_as_configured():
    lost = situation(telemetry_age_s=0.6)
    d = SafetyShield().filter(1.0, 0.1, lost)
    assert (d.action, d.forward_m_s, d.yaw_rate_rad_s) == ("hold", 0.0, 0.0)
    assert d.interventions == ("link_loss",)
    d = SafetyShield(SafetyConfig(link_loss_action="land")).filter(1.0, 0.1, lost)
    assert d.action == "land"


def test_unhealthy_estimator_holds():
    d = SafetyShield().filter(0.5, 0.1, situation(estimator_healthy=False,
                                                 estimator_reason="stale position"))
    assert (d.action, d.forward_m_s, d.yaw_rate_rad_s) == ("hold", 0.0, 0.0)
    assert d.reasons == ("stale position",)


def _scan_with(readings: dict[int, int], t_s: float = 10.0) -> RangeScan:
    d = np.full(72, FREE_CM, dtype=np.uint16)
    for sector, cm in readings.items():
        d[sector] = cm  # sector k is centred k * 5 deg clockwise from forward
    return RangeScan(d, 5.0, 0.0, 1000.0, t_s)


def test_hold_backs_away_from_a_close_obstacle_on_the_raw_scan():
    shield = SafetyShield(SafetyConfig(hold_clearance_m=0.7, hold_backoff_gain_per_s=2.5,
                                       hold_backoff_m_s=0.5))
    unhealthy = dict(estimator_healthy=False, estimator_reason="re-initialised")
    wall_ahead = shield.filter(1.0, 0.1, situation(scan=_scan_with({71: 40, 0: 35, 1: 40}),
                                                   **unhealthy))
    assert wall_ahead.action == "hold" and wall_ahead.yaw_rate_rad_s == 0.0
    assert wall_ahead.interventions == ("estimator_unhealthy", "hold_backoff")
    # the speed grows with the intrusion: 2.5 /s x (0.7 - 0.35) m, capped at 0.5 m/s
    assert wall_ahead.forward_m_s == pytest.approx(-0.5) and abs(wall_ahead.right_m_s) < 1e-9
    right_side = shield.filter(0.0, 0.0, situation(scan=_scan_with({18: 60}), **unhealthy))
    assert right_side.right_m_s == pytest.approx(-0.25) and abs(right_side.forward_m_s) < 1e-9
    # between two close obstacles the net push centres the vehicle: 0.3 m ahead and 0.4 m
    # behind push back by (0.7 - 0.3) - (0.7 - 0.4) = 0.1 m: 2.5 /s x 0.1 m, towards the
    # side with more room
    between = shield.filter(1.0, 0.0, situation(scan=_scan_with({0: 30, 36: 40}), **unhealthy))
    assert between.forward_m_s == pytest.approx(-0.25) and abs(between.right_m_s) < 1e-9
    # no close reading, a stale scan, boxed in evenly, or a way out with no more room than
    # the nearest reading (0.3 m at 0, 150 and 210 deg push it forward, into the reading
    # ahead): brake only
    for sc in (_scan_with({0: 90}), _scan_with({0: 30}, t_s=9.0),
               _scan_with({0: 30, 36: 30}), _scan_with({0: 30, 30: 30, 42: 30})):
        d = shield.filter(1.0, 0.0, situation(scan=sc, **unhealthy))
        assert (d.forward_m_s, d.right_m_s, d.interventions) == (
            0.0, 0.0, ("estimator_unhealthy",)), sc.distances_cm[[0, 30, 36, 42]]
    assert shield.counts["hold_backoff"] == 3
    # a link-loss hold sends nothing new; a healthy estimate never backs off
    lost = shield.filter(1.0, 0.0, situation(scan=_scan_with({0: 30}), telemetry_age_s=2.0))
    assert (lost.forward_m_s, lost.right_m_s) == (0.0, 0.0)
    brake_only = SafetyShield(SafetyConfig(hold_backoff_m_s=0.0))
    d = brake_only.filter(1.0, 0.0, situation(scan=_scan_with({0: 30}), **unhealthy))
    assert (d.forward_m_s, d.right_m_s) == (0.0, 0.0)


def test_interventions_are_counted_and_logged_once_per_streak(caplog):
    shield = SafetyShield()
    caplog.set_level("WARNING", logger="uavnav.safety")
    for _ in range(3):
        shield.filter(1.0, 0.0, situation(scan=scan(ahead_cm=20)))
    shield.filter(1.0, 0.0, situation())
    shield.filter(1.0, 0.0, situation(scan=scan(ahead_cm=20)))
    assert shield.counts["obstacle_stop"] == 4
    assert sum("obstacle_stop" in r.message for r in caplog.records) == 2


@settings(max_examples=200, deadline=None)
@given(fwd=st.sampled_from([0.0, 0.5, 1.0]), rate=st.floats(-0.2, 0.2),
       ahead=st.integers(0, 1200), n=st.floats(-2, 32), e=st.floats(-2, 32),
       yaw=st.floats(-math.pi, math.pi), age=st.floats(0, 2), healthy=st.booleans())
@example(fwd=0.0, rate=0.0, ahead=0, n=0.0, e=0.0, yaw=0.0, age=0.0, healthy=True)
def test_shield_never_adds_motion(fwd, rate, ahead, n, e, yaw, age, healthy):
    shield = SafetyShield(SafetyConfig.for_room(30.0, 30.0))
    d = shield.filter(fwd, rate, situation(scan=scan(ahead_cm=ahead), pos_ne_m=(n, e),
                                           yaw_rad=yaw, telemetry_age_s=age,
                                           estimator_healthy=healthy))
    if {"hold_backoff", "obstacle_backoff"} & set(d.interventions):
        # the one added motion: slow, no yaw, and away from the close reading ahead
        assert ahead < 70 and (d.action == "hold") == (not healthy)
        speed = math.hypot(d.forward_m_s, d.right_m_s)
        backoff = min(0.5, 2.5 * (0.7 - ahead / 100))
        if "geofence" in d.interventions:  # a backoff out of the fence is cut: the fence wins
            assert d.forward_m_s <= 0.0 and speed <= backoff + 1e-9
        else:
            assert d.forward_m_s < 0.0
            assert speed == pytest.approx(backoff)
        assert d.yaw_rate_rad_s == 0.0
    else:
        # slower, or turned within the guidance angle: never more than asked
        assert math.hypot(d.forward_m_s, d.right_m_s) <= fwd + 1e-9 and d.forward_m_s >= 0.0
        assert d.yaw_rate_rad_s in (rate, 0.0)


@pytest.mark.parametrize("kw, word", [
    (dict(min_distance_m=-1.0), "min_distance_m"),
    (dict(response_margin=0.5), "response_margin"),
    (dict(link_loss_action="explode"), "link_loss_action"),
    (dict(north_min_m=0.0), "all of north/east"),
    (dict(north_min_m=5.0, north_max_m=1.0, east_min_m=0.0, east_max_m=5.0), "empty"),
])
def test_bad_config_is_refused_with_a_clear_message(kw, word):
    with pytest.raises(ValueError, match=word):
        SafetyConfig(**kw)
