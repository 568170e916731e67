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


@pytest.mark.parametrize("width_m, speed_m_s, passes", [
    (0.9, 0.25, True), (0.8, 0.25, True), (0.65, 0.25, False),
    # the docs' table: centred, at most (W / 2 - 0.35 m) / 0.1 s
    (0.9, 0.8, True), (0.9, 1.3, False), (1.0, 1.3, True), (0.8, 0.4, True), (0.8, 0.8, False),
])
def test_centred_flight_through_a_door(width_m, speed_m_s, passes):
    """The vehicle centred in a door's plane (jambs at +-width/2 to the sides, the wall
    beyond them), flying through at ``speed_m_s``: allowed at the asked speed below
    (W / 2 - min_distance_m) / clearance_per_speed_s, cut above; nothing passes a door
    narrower than 2 x min_distance_m."""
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
        speed_m_s, 0.0, situation(scan, vel_ne_m_s=(speed_m_s, 0.0), sigma_position_m=0.0))
    assert (out.forward_m_s == speed_m_s) == passes, out


@pytest.mark.parametrize("before, asked", [((0.0, 2.0, 0.0), (0.0, 2.0, 1.0)),
                                           ((2.0, 0.0, 0.0), (0.0, 2.0, 1.0)),
                                           ((0.0, 2.0, 1.0), (-1.4, 1.4, -1.0)),
                                           ((1.4, 1.4, 1.0), (0.0, 0.0, 1.0))])
def test_prediction_follows_the_physics_sideways_and_while_yawing(before, asked):
    """From the physics' own state (velocity, controller, yaw rate), a body-frame setpoint
    in any direction with a yaw rate held 0.6 s then braking: every point the physics
    flies lies within 10 cm of the predicted path (the yaw rate's lag and acceleration limit
    are predicted, not taken as reached at once)."""
    from simvehicle.physics.config import DynamicsConfig
    from simvehicle.physics.dynamics import step_dynamics
    from simvehicle.physics.state import VehicleState

    fitted = DynamicsConfig()

    def fly(state, sp, seconds):
        track = []
        for _ in range(int(round(seconds / 0.01))):
            state = step_dynamics(state, np.array([[sp[0], sp[1], 0.0, sp[2]]]), 0.01, fitted)
            track.append(state.pos_ned_m[0, :2].copy())
        return state, np.array(track)

    z = np.zeros((1, 3))
    state, _ = fly(VehicleState(z, z.copy(), z.copy(), np.zeros(1), np.zeros(1)), before, 1.5)
    start, yaw = state.pos_ned_m[0, :2].copy(), float(state.yaw_rad[0])
    to_body = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
    rs = ResponseState((to_body @ state.vel_ned_m_s[0, :2])[None],
                       (to_body @ state.thrust_acc_ne_m_s2[0])[None],
                       (to_body @ state.vel_int_ne_m_s2[0])[None], np.zeros((1, 2)),
                       state.yaw_rate_rad_s.copy())
    cfg = BrakingConfig()
    from autonomy.braking import predict_paths

    path = predict_paths(np.array([[math.hypot(asked[0], asked[1])]]), np.array([asked[2]]), rs,
                         cfg, np.array([[math.atan2(asked[1], asked[0])]]))[0, 0]
    state, hold = fly(state, asked, 0.6)
    _, brake = fly(state, (0.0, 0.0, 0.0), 3.0)
    flown = (np.r_[hold, brake] - start) @ to_body.T
    worst = max(float(np.hypot(*(path - q).T).min()) for q in flown[::5])
    assert worst < 0.1, worst


def test_the_estimate_velocity_sigma_widens_the_margin():
    scan = wall_scan(0.0, 120)
    calm = SafetyShield().filter(1.0, 0.0, situation(scan))
    unsure = SafetyShield().filter(1.0, 0.0, situation(scan, sigma_velocity_m_s=1.0))
    assert unsure.forward_m_s < calm.forward_m_s
