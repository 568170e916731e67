"""Curriculum stages: fixed schedules, promotion by moving-average goal rate, resume."""

from __future__ import annotations

import pytest

from training.curriculum import PAPER, Curriculum, CurriculumState, Stage


def test_paper_schedule_is_200_then_100():
    st = CurriculumState(PAPER)
    assert PAPER.fixed_iterations == 300
    switches = [i for i in range(300) if st.record(0.0)]
    assert switches == [199, 299]
    assert st.finished
    with pytest.raises(RuntimeError):
        st.record(1.0)


def test_promotion_waits_for_a_full_window_above_threshold():
    cur = Curriculum((Stage("a", "empty-room", promote_goal_rate=0.9),
                      Stage("b", "paper-room", iterations=3)), window=5)
    st = CurriculumState(cur)
    # Four high iterations: the window is not full yet, so no promotion.
    assert not any(st.record(0.95) for _ in range(4))
    # A low fifth one: MA = (4 * 0.95 + 0.5) / 5 = 0.86 < 0.9.
    assert st.record(0.5) is False
    # The low one stays in the window for four more iterations.
    assert [st.record(0.95) for _ in range(5)] == [False, False, False, False, True]
    assert st.stage.name == "b"


def test_promotion_exact_threshold_and_reset_of_window():
    cur = Curriculum((Stage("a", "empty-room", promote_goal_rate=0.8),
                      Stage("b", "paper-room", iterations=2)), window=3)
    st = CurriculumState(cur)
    assert [st.record(r) for r in (0.5, 0.9, 0.9)] == [False, False, False]  # MA 0.767
    assert st.record(0.9) is True  # MA 0.9 >= 0.8
    assert st.stage.name == "b" and st.moving_average() is None


def test_max_iterations_forces_promotion_and_min_iterations_delays_it():
    cur = Curriculum((Stage("a", "empty-room", promote_goal_rate=0.99, max_iterations=4),
                      Stage("b", "paper-room", promote_goal_rate=0.5, min_iterations=5)),
                     window=2)
    st = CurriculumState(cur)
    assert [st.record(0.1) for _ in range(4)] == [False, False, False, True]
    assert [st.record(1.0) for _ in range(5)] == [False, False, False, False, True]
    assert st.finished


def test_state_round_trip_for_resume():
    st = CurriculumState(PAPER)
    for _ in range(203):
        st.record(0.5)
    again = CurriculumState.from_json(PAPER, st.to_json())
    assert (again.stage_index, again.iteration_in_stage) == (1, 3)
    assert again.moving_average() == pytest.approx(0.5)
    assert Curriculum.from_json(PAPER.to_json()) == PAPER


def test_stage_needs_a_length():
    with pytest.raises(ValueError, match="iterations"):
        Stage("x", "empty-room")


def test_a_finished_run_resumes_when_its_last_stage_is_made_longer():
    short = Curriculum((Stage("a", "empty-room", iterations=2), Stage("b", "paper-room",
                                                                     iterations=2)))
    st = CurriculumState(short)
    for _ in range(4):
        st.record(0.5)
    assert st.finished
    longer = Curriculum((short.stages[0], Stage("b", "paper-room", iterations=5)))
    again = CurriculumState.from_json(longer, st.to_json())
    assert not again.finished and again.stage_index == 1 and again.iteration_in_stage == 2
    for _ in range(3):
        again.record(0.5)
    assert again.finished
    # the same length: still finished
    assert CurriculumState.from_json(short, st.to_json()).finished


def test_a_finished_run_goes_on_with_a_stage_added_after_its_last():
    short = Curriculum((Stage("a", "empty-room", iterations=2),))
    st = CurriculumState(short)
    st.record(0.5)
    st.record(0.5)
    assert st.finished
    extended = Curriculum((short.stages[0],
                           Stage("b", "paper-room", iterations=3, shield=True)))
    again = CurriculumState.from_json(extended, st.to_json())
    assert not again.finished and again.stage.name == "b" and again.iteration_in_stage == 0
    assert again.moving_average() is None
    for _ in range(3):
        again.record(0.5)
    assert again.finished


def test_shield_stages_round_trip_and_are_refused_where_not_simulated():
    stage = Stage("s", "paper-room", iterations=3, shield=True)
    assert Stage.from_json(stage.to_json()) == stage
    assert Stage.from_json({k: v for k, v in stage.to_json().items() if k != "shield"}).shield \
        is False  # a bundle's spec written before the field
    with pytest.raises(ValueError, match="shield in the loop.*--mode fast --backend sb3"):
        Curriculum((stage,)).require_goal_subgoals("the RLlib backend")
