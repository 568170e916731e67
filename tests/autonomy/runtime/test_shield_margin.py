"""The shield for any velocity direction, and its margin from speed and the estimate.

A multicopter's action flies sideways and backwards: the braking prediction runs along the
asked direction; the centre distance it keeps grows with the predicted speed
(``clearance_per_speed_s``) and with the estimator's position sigma (``sigma_gain``), so a
slow, centred vehicle passes a door of 2 r + 0.3 m and a fast one near a wall does not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.braking import BrakingConfig, ResponseState, ScanArcs, admissible_speeds
from autonomy.safety import RangeScan, SafetyConfig, SafetyInput, SafetyShield

FREE_CM = 1001


def wall_scan(bearing_deg: float, range_cm: int, half_deg: float = 40.0) -> RangeScan:
    """A wall across ``bearing_deg`` (clockwise from forward) at ``range_cm``."""
    d = np.full(72, FREE_CM, dtype=np.uint16)
    b = 5.0 * np.arange(72)
    off = np.abs(np.mod(b - bearing_deg + 180.0, 360.0) - 180.0)
    near = off <= half_deg
    d[near] = np.round(range_cm / np.cos(np.radians(off[near]))).astype(np.uint16)
    return RangeScan(d, 5.0, 0.0, 1000.0, 10.0)


def situation(scan: RangeScan, **kw) -> SafetyInput:
    base = dict(t_s=10.0, telemetry_age_s=0.05, estimator_healthy=True, pos_ne_m=(5.0, 5.0),
                yaw_rad=0.0, scan=scan, vel_ne_m_s=(0.0, 0.0))
    base.update(kw)
    return SafetyInput(**base)


@pytest.mark.parametrize("bearing_deg", [90.0, 180.0, 270.0])
def test_a_wall_limits_motion_towards_it_in_any_direction_only(bearing_deg):
    rad = math.radians(bearing_deg)
    f, r = math.cos(rad), math.sin(rad)
    scan = wall_scan(bearing_deg, 80)
    towards = SafetyShield(SafetyConfig(guide_angle_deg=0.0)).filter(
        f, 0.0, situation(scan), right_m_s=r)
    assert math.hypot(towards.forward_m_s, towards.right_m_s) < 1.0
    assert {"obstacle_slow", "obstacle_stop"} & set(towards.interventions)
    # the cut keeps the asked direction
    if towards.forward_m_s or towards.right_m_s:
        assert math.atan2(towards.right_m_s, towards.forward_m_s) == pytest.approx(
            math.atan2(r, f), abs=1e-9)
    away = SafetyShield().filter(-f, 0.0, situation(scan), right_m_s=-r)
    assert (away.forward_m_s, away.right_m_s) == pytest.approx((-f, -r)) and not away.interventions


def test_backwards_flight_is_let_through_when_clear():
    d = SafetyShield().filter(-1.0, 0.0, situation(wall_scan(0.0, 60)))
    assert d.forward_m_s == -1.0 and d.interventions == ()


def test_the_margin_grows_with_speed():
    """A wall 0.9 m to the right, the asked velocity along it: the faster the vehicle flies
    along it, the farther the centre must stay; sliding towards it is allowed slowly only."""
    cfg = BrakingConfig(guide_angle_rad=0.0)
    got = {}
    for gap_cm in (42, 48):
        d = wall_scan(90.0, gap_cm, half_deg=80.0).distances_cm[None]  # a long wall, right
        arcs = ScanArcs.from_scans(d, 5.0, 0.0, 1000.0, cfg)
        for speed in (0.5, 2.0):
            state = ResponseState.steady(np.array([[speed, 0.0]]), np.array([[speed, 0.0]]), cfg)
            v = admissible_speeds(np.array([speed]), np.zeros(1), arcs, state, cfg)
            got[(gap_cm, speed)] = float(v.forward_m_s[0])
    # 0.48 m beside a wall: 0.5 m/s passes (0.35 + 0.05 < 0.48); 2 m/s does not (0.35 + 0.2)
    assert got[(48, 0.5)] == 0.5
    assert got[(48, 2.0)] < 2.0
    assert got[(42, 0.5)] <= got[(48, 0.5)]
    off = BrakingConfig(guide_angle_rad=0.0, clearance_per_speed_s=0.0)
    d = wall_scan(90.0, 48, half_deg=80.0).distances_cm[None]
    arcs = ScanArcs.from_scans(d, 5.0, 0.0, 1000.0, off)
    state = ResponseState.steady(np.array([[2.0, 0.0]]), np.array([[2.0, 0.0]]), off)
    assert admissible_speeds(np.array([2.0]), np.zeros(1), arcs, state, off).forward_m_s[0] == 2.0


def test_the_estimate_sigma_widens_the_margin():
    scan = wall_scan(0.0, 120)
    calm = SafetyShield().filter(1.0, 0.0, situation(scan, sigma_position_m=0.0))
    unsure = SafetyShield().filter(1.0, 0.0, situation(scan, sigma_position_m=0.4))
    assert unsure.forward_m_s < calm.forward_m_s
    nan = SafetyShield().filter(1.0, 0.0, situation(scan, sigma_position_m=float("nan")))
    assert nan.forward_m_s == calm.forward_m_s  # an unknown sigma adds nothing


@pytest.mark.parametrize("width_m, passes", [(0.9, True), (0.8, True), (0.65, False)])
def test_slow_centred_flight_through_a_door(width_m, passes):
    """The vehicle centred in a door's plane (jambs at +-width/2 to the sides, the wall
    beyond them): 0.25 m/s forward through it is allowed for 2 r + 0.2 m and wider, not for
    a door narrower than 2 x min_distance_m."""
    d = np.full(72, FREE_CM, dtype=np.uint16)
    b = np.radians(5.0 * np.arange(72))
    half = width_m / 2.0
    # the wall's two halves lie along the lateral axis: at bearing ~90 and ~270 deg, only
    # the jamb ends (0.1 m thick wall: |forward| <= 0.1)
    for k, ang in enumerate(b):
        s = math.sin(ang)
        c = math.cos(ang)
        if abs(s) < 1e-9:
            continue
        r = half / abs(s)
        if abs(r * c) <= 0.1:
            d[k] = int(round(r * 100))
    scan = RangeScan(d, 5.0, 0.0, 1000.0, 10.0)
    out = SafetyShield(SafetyConfig(guide_angle_deg=0.0)).filter(
        0.25, 0.0, situation(scan, vel_ne_m_s=(0.25, 0.0), sigma_position_m=0.0))
    assert (out.forward_m_s > 0.0) == passes, out
