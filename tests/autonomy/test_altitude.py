"""Altitude hold (autonomy/altitude.py): signs, limits, bad input, and the closed loop
against the simulated autopilot with PX4's vertical velocity-estimate error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from autonomy.altitude import AltitudeHold, AltitudeHoldConfig
from autonomy.link.tlog import read_tlog
from simvehicle.autopilot.estimate import EstimateErrorConfig
from tests.simvehicle.autopilot.conftest import make_pair
from tests.simvehicle.autopilot.harness import armed_hovering


def test_below_the_reference_climbs_above_descends_and_is_clipped():
    hold = AltitudeHold(AltitudeHoldConfig(gain_per_s=1.0, max_speed_m_s=0.5))
    hold.set_reference(-1.5)  # 1.5 m up (NED z)
    assert hold.down_m_s(-1.2) == pytest.approx(-0.3)  # 0.3 m low: climb at 0.3 m/s
    assert hold.down_m_s(-1.8) == pytest.approx(0.3)
    assert hold.down_m_s(0.0) == -0.5 and hold.down_m_s(-9.0) == 0.5
    assert hold.down_m_s(-1.5) == 0.0


def test_no_reference_no_position_stale_or_off_sends_zero():
    hold = AltitudeHold()
    assert hold.down_m_s(-1.0) == 0.0  # no reference yet
    hold.set_reference(-1.5)
    assert hold.down_m_s(None) == 0.0 and hold.down_m_s(math.nan) == 0.0
    assert hold.down_m_s(-1.0, age_s=0.6) == 0.0 and hold.down_m_s(-1.0, age_s=0.4) < 0
    hold.set_reference(math.nan)
    assert hold.reference_z_m is None and hold.down_m_s(-1.0) == 0.0
    off = AltitudeHold(AltitudeHoldConfig(gain_per_s=0.0))
    off.set_reference(-1.5)
    assert off.down_m_s(0.0) == 0.0


@pytest.mark.parametrize("field,value", [("gain_per_s", -1.0), ("max_speed_m_s", math.nan),
                                         ("max_age_s", math.inf), ("gain_per_s", True)])
def test_bad_parameters_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AltitudeHoldConfig(**{field: value})
    with pytest.raises(ValueError, match="max_speed_m_s"):
        AltitudeHoldConfig(gain_per_s=1.0, max_speed_m_s=0.0)


def _fly_in_place(gain_per_s: float, seed: int) -> np.ndarray:
    """Altitude above the floor (m, the truth) every decision over 120 s of OFFBOARD with
    zero horizontal setpoints, the down velocity from the hold at 2 Hz."""
    pair = make_pair(seed=seed, estimate_error=EstimateErrorConfig())  # PX4-like error
    armed_hovering(pair, until=8.0)
    pair.stream_body(0, 0, 0, 0, until_s=8.2)
    pair.set_mode(6)
    hold = AltitudeHold(AltitudeHoldConfig(gain_per_s=gain_per_s))
    hold.set_reference(pair.of_type("LOCAL_POSITION_NED")[-1].z)
    alts = []
    for _ in range(240):
        lp = pair.of_type("LOCAL_POSITION_NED")[-1]
        down = hold.down_m_s(lp.z, pair.ap.time_s - lp.time_boot_ms / 1000.0)
        pair.stream_body(0, 0, down, 0, until_s=pair.t + 0.5)
        alts.append(-pair.ap.position[2])
    return np.array(alts)


def test_hold_keeps_the_altitude_that_px4s_velocity_error_walks_away_from():
    free = [_fly_in_place(0.0, seed) for seed in (1, 2)]
    held = [_fly_in_place(1.0, seed) for seed in (1, 2)]
    ref = [a[0] for a in held]
    # without the hold the altitude random-walks (variance 2 std^2 tau T: ~0.7 m per 30 s;
    # measured 1.3-2.4 m peak to peak over these 120 s)
    assert min(float(np.ptp(a)) for a in free) > 1.0
    # with it the altitude stays within the settled drift (b / gain: 8 cm at 1 sigma of
    # 0.08 m/s; measured at most 0.29 m over three flights, seeds 1-3)
    for a, r, f in zip(held, ref, free, strict=True):
        dev = float(np.max(np.abs(a - r)))
        assert dev < 0.35 and dev < float(np.ptp(f)) / 3


FLIGHT = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "px4-sitl-flight-1"


@pytest.mark.skipif(not FLIGHT.is_dir(), reason="the shared PX4 SITL recording is not beside "
                                                  "the repository")
def test_px4_sitl_flight_drifts_vertically_at_zero_down():
    # the runtime that flew it sent down = 0 throughout OFFBOARD (before the hold existed)
    events = [json.loads(line) for line in (FLIGHT / "flight.jsonl").read_text().splitlines()]
    start = next(e["t_s"] for e in events if e.get("event") == "offboard started")
    end = next(e["t_s"] for e in events if e.get("event") == "hold")
    log = read_tlog(FLIGHT / "telemetry.tlog", message_ids=frozenset({32}))  # LOCAL_POSITION_NED
    alt = np.array([-m.msg.z for m in log.messages
                    if start <= m.msg.time_boot_ms / 1000.0 <= end])
    assert end - start == pytest.approx(179.5, abs=0.1) and alt.size > 5000
    assert float(alt.min()) == pytest.approx(1.20, abs=0.01)
    assert float(alt.max()) == pytest.approx(2.77, abs=0.01)
