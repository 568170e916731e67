"""bench/closed_loop_px4.py on the first 31 s of offboard flight of the shared PX4 SITL
recording (three 10 s windows, about a second of CPU).

Figures on this stretch (horizontal position RMSE per window, m): recorded setpoints
0.58 / 0.58 / 1.15; the same minus the recording's velocity-estimate error 0.61 / 0.40 /
0.35; the sequence 2 s later 1.71 / 0.91 / 2.08; hover 4.10 / 2.44 / 2.29. Vertical RMSE
0.10 / 0.11 / 0.33 without, 0.045 / 0.012 / 0.064 with the estimate error.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
FLIGHT = REPO / ".." / "shared" / "data" / "px4-sitl-flight-1"


def _load_bench():
    path = REPO / "bench" / "closed_loop_px4.py"
    spec = importlib.util.spec_from_file_location("uavnav_bench_closed_loop_px4", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look the module up
    spec.loader.exec_module(mod)
    return mod


bench = _load_bench()


@pytest.fixture(scope="module")
def stretch():
    if not (FLIGHT / "telemetry.tlog").is_file():
        pytest.skip("shared PX4 SITL flight recording not present; nothing to compare")
    flight = bench.load_flight(FLIGHT, t_max_s=57.0)
    out, _ = bench.run(flight, window_s=10.0)
    return flight, out


def _pos(out, name, key="pos_rmse_m"):
    return np.array(out["variants"][name]["windows"][key])


def test_stretch_is_three_windows_from_offboard_start(stretch):
    flight, out = stretch
    assert out["windows"] == 3
    assert flight.offboard_start_s == pytest.approx(26.04)
    # Every decision of the stretch is logged with the setpoint that was sent.
    assert flight.decision_setpoint.shape == (flight.decision_t_s.shape[0], 2)
    assert np.all(np.diff(flight.decision_t_s) > 0)


def test_reconstructed_setpoints_match_px4s_echoed_target(stretch):
    """The decision log's setpoints, held from decision to decision, are what PX4 says it
    tracks (POSITION_TARGET_LOCAL_NED) at every echoed sample, within 50 ms of delay."""
    _, out = stretch
    timing = out["setpoint_timing"]
    assert timing["targets_compared"] > 250
    assert timing["mismatches_at_best"] == 0
    assert timing["delay_min_s"] == 0.0
    assert timing["delay_max_s"] <= 0.05


def test_replay_follows_px4_and_controls_do_not(stretch):
    """The recorded sequence keeps the simulated vehicle within 1.5 m RMS of PX4 in every
    window (measured at most 1.15 m); hovering or the sequence 2 s later is at least
    3x / 1.6x worse on average (measured 3.8x / 2.0x)."""
    _, out = stretch
    model = _pos(out, "model")
    assert np.all(model < 1.5)
    assert model.mean() < 1.0
    assert _pos(out, "zero_setpoint").mean() > 3.0 * model.mean()
    assert _pos(out, "shifted").mean() > 1.6 * model.mean()


def test_velocity_estimate_error_explains_most_of_the_drift(stretch):
    """Commanding setpoint - b (b: PX4's velocity estimate minus its position's
    derivative) brings the replay closer to PX4's reported positions: mean position RMSE
    0.45 vs 0.77 m, vertical below 0.1 m in every window (the model holds altitude; PX4's
    reported altitude moves by its vertical estimate error)."""
    _, out = stretch
    model, corrected = _pos(out, "model"), _pos(out, "estimate_error")
    assert corrected.mean() < 0.7 * model.mean()
    assert corrected.mean() < 0.6
    alt = _pos(out, "estimate_error", "alt_rmse_m")
    assert np.all(alt < 0.1)
    assert alt.mean() < 0.5 * _pos(out, "model", "alt_rmse_m").mean()
    stats = out["velocity_estimate_error"]
    assert 0.05 < stats["std_north_m_s"] < 0.5
