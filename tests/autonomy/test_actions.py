"""The 15-action table: index layout, signs, vectorisation, JSON round trip, bad input."""

import json

import numpy as np
import pytest

from autonomy.actions import PAPER_ACTIONS, ActionTable


def test_paper_table_has_fifteen_actions_in_speed_major_order():
    assert PAPER_ACTIONS.num_actions == 15
    speeds = (1.0, 0.5, 0.0)
    rates = (-2 / 12, -1 / 12, 0.0, 1 / 12, 2 / 12)
    for si, v in enumerate(speeds):
        for ri, r in enumerate(rates):
            a = 5 * si + ri
            assert PAPER_ACTIONS.index(si, ri) == a
            assert PAPER_ACTIONS.to_setpoint(a) == pytest.approx((v, r), abs=1e-15)


def test_landmark_actions_and_yaw_sign():
    assert PAPER_ACTIONS.to_setpoint(0) == pytest.approx((1.0, -2 / 12))  # fast, counter-clockwise
    assert PAPER_ACTIONS.to_setpoint(4) == pytest.approx((1.0, 2 / 12))  # fast, clockwise (+)
    assert PAPER_ACTIONS.to_setpoint(12) == (0.0, 0.0)  # hover
    assert PAPER_ACTIONS.to_setpoint(14) == pytest.approx((0.0, 2 / 12))  # turn right in place


def test_vectorised_matches_scalar_and_accepts_sb3_shapes():
    actions = np.array([0, 3, 7, 12, 14, 9], dtype=np.int64)
    sp = PAPER_ACTIONS.to_setpoints(actions)
    assert sp.shape == (6, 2) and sp.dtype == np.float64
    for row, a in zip(sp, actions, strict=True):
        assert tuple(row) == PAPER_ACTIONS.to_setpoint(int(a))
    np.testing.assert_array_equal(PAPER_ACTIONS.to_setpoints(actions[:, None]), sp)
    np.testing.assert_array_equal(PAPER_ACTIONS.to_setpoints(np.int32(12)), [[0.0, 0.0]])
    sp[0, 0] = 99.0  # the result is a copy, the table is not touched
    assert PAPER_ACTIONS.to_setpoint(0)[0] == 1.0
    with pytest.raises(ValueError):
        PAPER_ACTIONS.table[0, 0] = 5.0


@pytest.mark.parametrize("bad", [-1, 15, 100])
def test_out_of_range_index_is_refused(bad):
    with pytest.raises(ValueError, match="out of range"):
        PAPER_ACTIONS.to_setpoint(bad)
    with pytest.raises(ValueError, match="out of range"):
        PAPER_ACTIONS.to_setpoints(np.array([0, bad]))


@pytest.mark.parametrize("bad", [1.0, True, "3", None])
def test_non_integer_index_is_refused(bad):
    with pytest.raises(ValueError, match="integer"):
        PAPER_ACTIONS.to_setpoint(bad)


def test_float_array_is_refused_with_a_hint():
    with pytest.raises(ValueError, match="astype"):
        PAPER_ACTIONS.to_setpoints(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="shape"):
        PAPER_ACTIONS.to_setpoints(np.zeros((2, 3), dtype=np.int64))


def test_json_round_trip_and_equality():
    data = json.loads(json.dumps(PAPER_ACTIONS.to_json()))
    back = ActionTable.from_json(data)
    assert back == PAPER_ACTIONS
    assert back.matches(PAPER_ACTIONS)
    assert hash(back) == hash(PAPER_ACTIONS)
    other = ActionTable(speeds_m_s=(1.0, 0.5, 0.0), yaw_rates_rad_s=(-0.2, 0.0, 0.2))
    assert other != PAPER_ACTIONS
    msg = PAPER_ACTIONS.describe_mismatch(other)
    assert msg is not None and "yaw_rates_rad_s" in msg
    assert other.num_actions == 9 and other.index(1, 2) == 5


def test_from_json_refuses_other_kinds_and_versions():
    data = PAPER_ACTIONS.to_json()
    with pytest.raises(ValueError, match="kind"):
        ActionTable.from_json({**data, "kind": "something.else"})
    with pytest.raises(ValueError, match="version"):
        ActionTable.from_json({**data, "version": 2})
    with pytest.raises(ValueError, match="index layout"):
        ActionTable.from_json({**data, "index": "rate-major"})
    with pytest.raises(ValueError, match="vertical"):
        ActionTable.from_json({**data, "vertical_velocity_m_s": 0.5})
    missing = dict(data)
    del missing["speeds_m_s"]
    with pytest.raises(ValueError, match="speeds_m_s"):
        ActionTable.from_json(missing)


def test_bad_tables_are_refused():
    with pytest.raises(ValueError, match="empty"):
        ActionTable(speeds_m_s=())
    with pytest.raises(ValueError, match="duplicate"):
        ActionTable(speeds_m_s=(1.0, 1.0))
    with pytest.raises(ValueError, match="finite"):
        ActionTable(yaw_rates_rad_s=(0.0, float("nan")))


# ---------------------------------------------------------------- the holonomic table

def test_holonomic_table_layout_and_setpoints():
    from autonomy.actions import HOLONOMIC_ACTIONS as H

    assert H.num_actions == 3 * (1 + 16 * 3) == 147
    assert H.to_frd(0) == (0.0, 0.0, -1.0) and H.to_frd(1) == (0.0, 0.0, 0.0)  # hover
    # direction 4 = 90 deg: to the right; speed 2 = 2 m/s; rate 1 = no yaw
    assert H.to_frd(H.index(4, 2, 1)) == pytest.approx((0.0, 2.0, 0.0), abs=1e-12)
    assert H.to_frd(H.index(8, 0, 2)) == pytest.approx((-0.5, 0.0, 1.0), abs=1e-12)  # backward
    speeds = np.hypot(H.frd_table[:, 0], H.frd_table[:, 1])
    assert set(np.round(speeds, 9)) == {0.0, 0.5, 1.0, 2.0} and H.max_speed_m_s == 2.0
    np.testing.assert_array_equal(H.to_frd_setpoints(np.array([0, 146])), H.frd_table[[0, 146]])
    with pytest.raises(ValueError, match="out of range"):
        H.to_frd(147)
    with pytest.raises(ValueError, match="integer"):
        H.to_frd_setpoints(np.array([0.5]))
    with pytest.raises(ValueError, match=r"\[0, 360\)"):
        type(H)(directions_deg=(0.0, 360.0))
    with pytest.raises(ValueError, match="> 0"):
        type(H)(speeds_m_s=(0.0, 1.0))


def test_paper_table_answers_the_shared_frd_interface():
    assert PAPER_ACTIONS.to_frd(0) == pytest.approx((1.0, 0.0, -2 / 12))
    assert PAPER_ACTIONS.frd_table.shape == (15, 3) and not PAPER_ACTIONS.frd_table[:, 1].any()
    assert PAPER_ACTIONS.max_speed_m_s == 1.0


def test_bundle_json_picks_the_action_space_and_refuses_a_mismatch():
    from autonomy.actions import HOLONOMIC_ACTIONS, HolonomicActions, action_space_from_json

    back = action_space_from_json(json.loads(json.dumps(HOLONOMIC_ACTIONS.to_json())))
    assert isinstance(back, HolonomicActions) and back == HOLONOMIC_ACTIONS
    assert action_space_from_json(PAPER_ACTIONS.to_json()) == PAPER_ACTIONS
    assert "action spaces differ" in PAPER_ACTIONS.describe_mismatch(HOLONOMIC_ACTIONS)
    assert "action spaces differ" in HOLONOMIC_ACTIONS.describe_mismatch(PAPER_ACTIONS)
    fewer = HolonomicActions(speeds_m_s=(0.5, 1.0))
    assert "differ" in HOLONOMIC_ACTIONS.describe_mismatch(fewer)
    with pytest.raises(ValueError, match="index layout"):
        action_space_from_json({**HOLONOMIC_ACTIONS.to_json(), "index": "other"})
    with pytest.raises(ValueError, match="directions_deg"):
        data = HOLONOMIC_ACTIONS.to_json()
        del data["directions_deg"]
        action_space_from_json(data)
