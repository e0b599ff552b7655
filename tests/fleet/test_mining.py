"""The paper's disengagement rule on status sequences: >= 30 cruise then >= 20 off."""

from __future__ import annotations

import numpy as np
import pytest

from dtccl.fleet.mining import (
    DisengagementEvent,
    MiningRule,
    count_takeovers,
    find_disengagements,
    status_runs,
)


def seq(*runs: tuple[str, int]) -> np.ndarray:
    """``seq(("c", 30), ("o", 20))`` -> a status array (c = cruise, o = off)."""
    return np.concatenate([np.full(n, 1 if s == "o" else 0, dtype=np.uint8) for s, n in runs])


def test_exactly_30_cruise_then_20_off_is_one_event() -> None:
    events = find_disengagements(seq(("c", 30), ("o", 20)))
    assert events == [DisengagementEvent(takeover=30, cruise_frames=30, off_frames=20)]
    assert events[0].segment() == (0, 50)


def test_29_cruise_is_not_enough() -> None:
    assert find_disengagements(seq(("c", 29), ("o", 20))) == []


def test_19_off_is_a_blip() -> None:
    assert find_disengagements(seq(("c", 30), ("o", 19))) == []
    assert find_disengagements(seq(("c", 30), ("o", 19), ("c", 40))) == []


def test_flapping_is_never_an_event() -> None:
    flapping = seq(*[(s, 5) for _ in range(20) for s in ("c", "o")])
    assert find_disengagements(flapping) == []
    assert count_takeovers(flapping) == 20


def test_two_events_back_to_back() -> None:
    status = seq(("c", 30), ("o", 20), ("c", 30), ("o", 20))
    events = find_disengagements(status)
    assert [e.takeover for e in events] == [30, 80]
    assert count_takeovers(status) == 2


def test_a_short_cruise_after_a_takeover_does_not_make_a_second_event() -> None:
    status = seq(("c", 40), ("o", 25), ("c", 10), ("o", 30))
    events = find_disengagements(status)
    assert [e.takeover for e in events] == [40]
    assert events[0].cruise_frames == 40 and events[0].off_frames == 25


def test_long_runs_keep_the_takeover_at_the_first_off_frame() -> None:
    events = find_disengagements(seq(("o", 5), ("c", 45), ("o", 60)))
    assert events == [DisengagementEvent(takeover=50, cruise_frames=45, off_frames=60)]


def test_an_off_run_cut_by_the_end_counts_with_what_it_has() -> None:
    assert len(find_disengagements(seq(("c", 30), ("o", 20)))) == 1
    assert find_disengagements(seq(("c", 100), ("o", 12))) == []


def test_other_rules_and_empty_input() -> None:
    assert find_disengagements(np.zeros(0, dtype=np.uint8)) == []
    rule = MiningRule(min_cruise=5, min_off=3)
    assert [e.takeover for e in find_disengagements(seq(("c", 5), ("o", 3)), rule)] == [5]
    with pytest.raises(ValueError, match="min_cruise"):
        MiningRule(min_cruise=0)


def test_runs_and_bad_values() -> None:
    runs = status_runs(seq(("c", 3), ("o", 2), ("c", 1)))
    assert [(r.status, r.start, r.length) for r in runs] == [(0, 0, 3), (1, 3, 2), (0, 5, 1)]
    with pytest.raises(ValueError, match=r"status\[2\] = 7"):
        status_runs(np.array([0, 1, 7]))
    with pytest.raises(ValueError, match="one-dimensional"):
        status_runs(np.zeros((2, 2)))


def test_the_smallest_rule_is_one_frame_each() -> None:
    # 1 cruise frame then 1 off frame is a valid (if silly) rule; 0 of either is refused
    # (found by mutation testing: the bound itself was never built).
    rule = MiningRule(min_cruise=1, min_off=1)
    assert [e.takeover for e in find_disengagements(seq(("c", 1), ("o", 1)), rule)] == [1]
    for bad in ({"min_cruise": 0, "min_off": 1}, {"min_cruise": 1, "min_off": 0}):
        with pytest.raises(ValueError, match="min_cruise and min_off must be >= 1"):
            MiningRule(**bad)
