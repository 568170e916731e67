"""The reported estimate's PX4-like error: statistics, seeding, the closed loop, 'off'.

The model (simvehicle.autopilot.estimate): reported velocity = true velocity + b + white
jitter, b a Gauss-Markov process per axis; reported position = true position + jitter;
the velocity control flies setpoint - b. Statistics are checked on the telemetry itself
(LOCAL_POSITION_NED against the true state, and d = d(pos)/dt - v measured from the
telemetry alone, as on the PX4 recording), with tolerances of about three standard errors
for the simulated span (all runs are seeded, so the figures are fixed).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from simvehicle.autopilot import AutopilotConfig, EstimateErrorConfig
from simvehicle.autopilot.estimate import velocity_error_stats
from simvehicle.autopilot.streams import ONBOARD_RATES_HZ
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import Pair, Received, armed_hovering

LPOS_ONLY = {**{name: 0.0 for name in ONBOARD_RATES_HZ}, "HEARTBEAT": 1.0,
             "LOCAL_POSITION_NED": 30.0, "GLOBAL_POSITION_INT": 0.0}
HOLD_S = 600.0
PX4 = EstimateErrorConfig()
OFF = EstimateErrorConfig.preset("off")


def _hold(error: EstimateErrorConfig, seconds: float, seed: int = 0,
          rates: dict | None = None) -> tuple[Pair, np.ndarray]:
    """Hover in Hold for ``seconds`` after takeoff; rows of LOCAL_POSITION_NED with the
    true velocity and the bias at the moment each was sent: t, pos(3), vel(3),
    true vel(3), b(3)."""
    pair = make_pair(seed=seed, quiet=False, roundtrip=False, estimate_error=error,
                     stream_rates_hz=rates or LPOS_ONLY)
    armed_hovering(pair, until=12.0)
    rows = []
    ap = pair.ap
    t_end = 12.0 + seconds
    while True:
        t = ap.next_timer_s()
        if t > t_end:
            break
        pair.t = t
        for _, m in ap.poll(t):
            if m.get_type() == "LOCAL_POSITION_NED":
                rows.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z, m.vx, m.vy, m.vz,
                             *ap.velocity, *ap.flight.bias.value))
            pair.received.append(Received(t, "api", m))
    return pair, np.array(rows)


@pytest.fixture(scope="module")
def px4_hold() -> np.ndarray:
    return _hold(PX4, HOLD_S)[1]


def test_default_is_px4_like_and_off_is_exact():
    assert AutopilotConfig().estimate_error == PX4 == EstimateErrorConfig.preset("px4")
    assert (PX4.vel_std_m_s, PX4.vel_tau_s) == (0.18, 2.5)
    assert not OFF.has_bias and not OFF.has_jitter
    with pytest.raises(ValueError, match="must be finite and >= 0"):
        EstimateErrorConfig(vel_std_m_s=-0.1)
    with pytest.raises(ValueError, match="order must be 1 or 2"):
        EstimateErrorConfig(order=3)
    with pytest.raises(ValueError, match="vel_tau_s must be > 0"):
        EstimateErrorConfig(vel_tau_s=0.0)
    with pytest.raises(ValueError, match="unknown estimate error preset"):
        EstimateErrorConfig.preset("ardupilot")
    with pytest.raises(TypeError, match="estimate_error must be an EstimateErrorConfig"):
        AutopilotConfig(estimate_error="px4")


def test_reported_velocity_error_has_the_configured_std_and_autocorrelation(px4_hold):
    rows = px4_hold
    err = rows[:, 4:7] - rows[:, 7:10]  # reported - true velocity = b + jitter
    expected_h = math.hypot(PX4.vel_std_m_s, PX4.vel_jitter_std_m_s)
    assert float(np.sqrt((err[:, :2] ** 2).mean())) == pytest.approx(expected_h, rel=0.12)
    assert float(err[:, 2].std()) == pytest.approx(
        math.hypot(PX4.vert_vel_std_m_s, PX4.vel_jitter_std_m_s), rel=0.15)
    # What is left after the bias is the white jitter.
    assert (err - rows[:, 10:13]).std(axis=0) == pytest.approx(
        [PX4.vel_jitter_std_m_s] * 3, rel=0.05)
    t = rows[:, 0]
    k = int(round(1.0 / np.median(np.diff(t))))  # samples per second (30)
    b = rows[:, 10:13] - rows[:, 10:13].mean(axis=0)
    ac = (b[:-k] * b[k:]).mean(axis=0) / b.var(axis=0)
    assert ac[:2].mean() == pytest.approx(PX4.autocorrelation(1.0), abs=0.1)
    assert ac[2] == pytest.approx(PX4.autocorrelation(1.0, vertical=True), abs=0.1)


def test_telemetry_alone_shows_the_error_as_px4s_does(px4_hold):
    """d = d(pos)/dt - v from LOCAL_POSITION_NED only, measured as on the recording."""
    rows = px4_hold
    stats = velocity_error_stats(rows[:, 0], rows[:, 1:4], rows[:, 4:7])
    assert float(np.sqrt((stats["d_std"][:2] ** 2).mean())) == pytest.approx(0.18, rel=0.12)
    assert stats["d_std"][2] == pytest.approx(0.08, rel=0.15)
    assert np.mean(stats["autocorr"][1.0][:2]) == pytest.approx(PX4.autocorrelation(1.0),
                                                                abs=0.1)
    assert np.mean(stats["autocorr"][5.0][:2]) == pytest.approx(PX4.autocorrelation(5.0),
                                                                abs=0.15)
    assert stats["pos_jitter_std"] == pytest.approx([PX4.pos_jitter_std_m] * 3, rel=0.25)


def test_a_first_order_model_with_other_figures():
    cfg = EstimateErrorConfig(vel_std_m_s=0.3, vel_tau_s=1.0, vert_vel_std_m_s=0.0,
                              pos_jitter_std_m=0.0, vel_jitter_std_m_s=0.0, order=1)
    _, rows = _hold(cfg, 300.0, seed=5)
    err = rows[:, 4:7] - rows[:, 7:10]
    assert np.abs(err[:, 2]).max() == 0.0  # no vertical error configured
    assert float(np.sqrt((err[:, :2] ** 2).mean())) == pytest.approx(0.3, rel=0.1)
    e = err[:, :2] - err[:, :2].mean(axis=0)
    ac = float(((e[:-30] * e[30:]).mean(axis=0) / e.var(axis=0)).mean())
    assert ac == pytest.approx(math.exp(-1.0), abs=0.1)


def test_the_error_is_seeded():
    def series(seed):
        return _hold(PX4, 20.0, seed=seed)[1][:, 1:7].tolist()

    assert series(3) == series(3)
    assert series(3) != series(4)


def test_off_reports_the_true_state_exactly():
    pair, rows = _hold(OFF, 30.0, rates={**LPOS_ONLY, "GLOBAL_POSITION_INT": 50.0})
    assert np.array_equal(rows[:, 4:7], rows[:, 7:10])  # velocity: exactly the truth
    assert not rows[:, 10:13].any()
    # Position: the true position of the last step moved on with the true velocity.
    stats = velocity_error_stats(rows[:, 0], rows[:, 1:4], rows[:, 4:7])
    assert np.all(stats["d_std"] < 0.005) and np.all(stats["vel_jitter_std"] < 0.005)


def test_every_stream_carries_the_same_estimate():
    pair = make_pair(quiet=False, roundtrip=False, estimate_error=PX4, seed=2)
    armed_hovering(pair, until=20.0)
    by_time: dict = {}
    for r in pair.received:
        if r.t_s < 12.0:
            continue
        m = r.msg
        if m.get_type() in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD"):
            by_time.setdefault(r.t_s, {})[m.get_type()] = m
    pairs = [g for g in by_time.values() if "LOCAL_POSITION_NED" in g and len(g) > 1]
    assert len(pairs) > 20
    for g in pairs:
        lp = g["LOCAL_POSITION_NED"]
        if "GLOBAL_POSITION_INT" in g:
            gp = g["GLOBAL_POSITION_INT"]
            assert gp.time_boot_ms == lp.time_boot_ms
            assert (gp.vx, gp.vy, gp.vz) == (round(lp.vx * 100), round(lp.vy * 100),
                                             round(lp.vz * 100))
        if "VFR_HUD" in g:
            assert g["VFR_HUD"].groundspeed == pytest.approx(math.hypot(lp.vx, lp.vy))
            assert g["VFR_HUD"].climb == pytest.approx(-lp.vz)
    assert any(abs(g["LOCAL_POSITION_NED"].vx) > 0.05 for g in pairs)


def _offboard_forward(error: EstimateErrorConfig, yaw: float = 1.0, seed: int = 1):
    """30 s of offboard body velocity 0.5 m/s forward at heading ``yaw``: the true
    displacement and the integral of b over it."""
    pair = make_pair(estimate_error=error, seed=seed, yaw=yaw, roundtrip=False)
    armed_hovering(pair, until=10.0)
    pair.stream_body(0.5, 0.0, 0.0, 0.0, until_s=10.5)
    pair.set_mode(6)
    start = np.array(pair.ap.position)
    integral = np.zeros(3)

    def tick(_t):
        nonlocal integral
        pair.velocity_body(0.5, 0.0, 0.0, 0.0)
        integral = integral + 0.05 * np.array(pair.ap.flight.bias.value)

    pair.advance(40.0, tick, 0.05)
    return np.array(pair.ap.position) - start, integral


def test_offboard_velocity_control_flies_setpoint_minus_the_error():
    """PX4 tracks its estimated velocity: the vehicle moves at setpoint - b, so against
    the same flight without the error it drifts by -integral(b) (horizontally: the
    altitude is held on the position). What is left is the vehicle's response lag to
    the changes of b (seed 1: 4 cm of 1.5 m)."""
    moved, integral = _offboard_forward(PX4)
    moved_exact, integral_exact = _offboard_forward(OFF)
    assert not integral_exact.any()
    assert np.linalg.norm(moved_exact[:2]) == pytest.approx(15.0, rel=0.12)  # 0.5 m/s, 30 s
    drift = (moved - moved_exact)[:2]
    assert np.linalg.norm(integral[:2]) > 1.0
    assert np.linalg.norm(drift + integral[:2]) < 0.1 * np.linalg.norm(integral[:2])


def test_command_line_options():
    import argparse

    from simvehicle.sim_cli import add_arguments, settings_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert settings_from_args(parser.parse_args([])).estimate_error == PX4
    assert settings_from_args(parser.parse_args(["--estimate-error", "off"])).estimate_error \
        == OFF
    cfg = settings_from_args(parser.parse_args(
        ["--estimate-vel-std", "0.1", "--estimate-vel-tau", "4"])).estimate_error
    assert (cfg.vel_std_m_s, cfg.vel_tau_s, cfg.order) == (0.1, 4.0, 2)
    with pytest.raises(SystemExit):
        parser.parse_args(["--estimate-error", "ekf3"])
