"""ego_progress_along_expert_route and ego_is_making_progress on the straight road.

Expert: 101 frames (10 s) at 10 m/s -> 100 m along its own path. Progress is measured at the
footprint centre (2.6 m ahead of the rear axle for both), relative to frame 0.
"""

from __future__ import annotations

import numpy as np
import pytest
from metric_scenes import DT, constant_speed, ego_states, make_input, two_lane_road

from dtccl.metrics import build_context
from dtccl.metrics.ego_is_making_progress import ego_is_making_progress
from dtccl.metrics.ego_progress_along_expert_route import (
    ego_progress_along_expert_route,
    progress_ratio,
)

T = 101


@pytest.fixture(scope="module")
def road():
    return two_lane_road()


def _both(road, ego, expert):
    inp = make_input(ego, road, expert=expert)
    ctx = build_context(inp)
    return ego_progress_along_expert_route(inp, ctx), ego_is_making_progress(inp, ctx)


@pytest.mark.parametrize(("v", "ratio", "making"), [(1.9, 0.19, 0.0), (2.1, 0.21, 1.0)])
def test_progress_ratio_around_the_making_progress_threshold(road, v, ratio, making):
    # Ego at v for 10 s: 10 v m = 19 / 21 m; ratio = min(1, max(19, 2) / max(100, 2)) = 0.19
    # (< 0.2 -> not making progress) / 0.21 (>= 0.2 -> making progress).
    prog, mk = _both(road, constant_speed(T, v), constant_speed(T, 10.0))
    assert prog.details["expert_progress"] == pytest.approx(100.0)
    assert prog.details["ego_progress"] == pytest.approx(10 * v)
    assert prog.value == pytest.approx(ratio)
    assert mk.value == making


def test_progress_saturates_at_one(road):
    prog, mk = _both(road, constant_speed(T, 12.0), constant_speed(T, 10.0))
    assert prog.value == 1.0 and mk.value == 1.0  # 120 / 100 -> min(1, 1.2)


def test_standing_expert_never_fails_the_ego(road):
    # Expert 0 m: ratio = min(1, max(E, 2) / 2) = 1 for any E >= -2 (here E = 0 and E = 5).
    still = ego_states(np.zeros(T))
    for ego in (still, constant_speed(T, 0.5)):
        prog, mk = _both(road, ego, still)
        assert prog.value == 1.0 and mk.value == 1.0


def test_reversing_ego(road):
    # Reverse 3 m (0.3 m/s for 10 s): E = -3 < -2 -> 0. Reverse 1.5 m: E = -1.5 >= -2 ->
    # max(-1.5, 2) / 100 = 0.02 -> not making progress. The expert path is extended behind
    # its start, so reversing gives negative progress instead of 0.
    expert = constant_speed(T, 10.0)
    prog, mk = _both(road, constant_speed(T, -0.3), expert)
    assert prog.details["ego_progress"] == pytest.approx(-3.0)
    assert prog.value == 0.0 and mk.value == 0.0
    prog, mk = _both(road, constant_speed(T, -0.15), expert)
    assert prog.value == pytest.approx(0.02) and mk.value == 0.0


def test_progress_on_a_curved_expert_path(road):
    # Expert on a quarter circle of radius 50 m (rear axle; yaw = s / 50): the centre path is
    # a circle of radius sqrt(50^2 + 2.6^2). The ego follows the same path at half the speed:
    # ratio 0.5 up to the discretisation of the 101-point polyline.
    r, v = 50.0, 50.0 * (np.pi / 2) / 10.0  # quarter circle in 10 s
    t = np.arange(T) * DT

    def arc(speed):
        th = speed * t / r
        return ego_states(r * np.sin(th), r * (1 - np.cos(th)), th, speed)

    prog, _ = _both(road, arc(v / 2), arc(v))
    assert prog.value == pytest.approx(0.5, abs=2e-3)


def test_progress_ratio_formula():
    assert progress_ratio(-2.5, 100.0, 2.0) == 0.0
    assert progress_ratio(-2.0, 100.0, 2.0) == 0.02
    assert progress_ratio(1.0, 1.0, 2.0) == 1.0
    assert progress_ratio(50.0, 100.0, 2.0) == 0.5


def test_both_progress_results_name_themselves_and_carry_the_ratio(road):
    prog, mk = _both(road, constant_speed(T, 5.0), constant_speed(T, 10.0))
    assert (prog.name, prog.valid) == ("ego_progress_along_expert_route", True)
    assert (mk.name, mk.value, mk.valid) == ("ego_is_making_progress", 1.0, True)
    assert mk.details == {"progress_ratio": prog.value, **prog.details}
    assert prog.value == pytest.approx(0.5)


def test_making_progress_reads_the_thresholds_it_is_given(road):
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    # Ratio 0.5 (5 m/s behind a 10 m/s expert): enough by default (0.2), not with 0.6; and
    # the ratio itself is the same under either.
    inp = make_input(constant_speed(T, 5.0), road, expert=constant_speed(T, 10.0))
    ctx = build_context(inp)
    strict = replace(DEFAULT_THRESHOLDS, min_progress_ratio=0.6)
    assert ego_is_making_progress(inp, ctx, strict).value == 0.0
    assert ego_is_making_progress(inp, ctx).value == 1.0
    # Exactly at the threshold still counts as making progress ("at least").
    at = replace(
        DEFAULT_THRESHOLDS, min_progress_ratio=ego_progress_along_expert_route(inp, ctx).value
    )
    assert ego_is_making_progress(inp, ctx, at).value == 1.0


def test_making_progress_measures_the_ratio_with_its_own_floor(road):
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    # Ego 1 m, expert 4 m in 10 s: the ratio is max(1, 2) / max(4, 2) = 0.5 under the default
    # 2 m floor, max(1, 10) / max(4, 10) = 1 under a 10 m one. With 0.6 needed, only the
    # latter is progress: the floor must reach the ratio.
    inp = make_input(constant_speed(T, 0.1), road, expert=constant_speed(T, 0.4))
    ctx = build_context(inp)
    th = replace(DEFAULT_THRESHOLDS, progress_floor=10.0, min_progress_ratio=0.6)
    res = ego_is_making_progress(inp, ctx, th)
    assert res.value == 1.0 and res.details["progress_ratio"] == 1.0
    assert ego_is_making_progress(inp, ctx, replace(th, progress_floor=2.0)).value == 0.0
