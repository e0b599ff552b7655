"""Map-based metrics and the EgoMapContext on the straight two-lane road (metric_scenes).

Lanes: L0 y in [-1.75, 1.75], L1 y in [1.75, 5.25], both eastbound, limit 10 m/s; the bus is
2.55 m wide (half 1.275) and its footprint centre is 2.6 m ahead of the rear axle.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest
from metric_scenes import (
    DT,
    constant_speed,
    ego_states,
    make_input,
    straight_lane,
    two_lane_road,
)

from dtccl.metrics import build_context, map_index
from dtccl.metrics.drivable_area_compliance import drivable_area_compliance
from dtccl.metrics.driving_direction_compliance import driving_direction_compliance
from dtccl.metrics.map_context import INDEX_CACHE
from dtccl.metrics.speed_limit_compliance import speed_limit_compliance
from dtccl.world.map.types import Junction, RoadMap


@pytest.fixture(scope="module")
def road():
    return two_lane_road()


# --- context ---------------------------------------------------------------------------


def test_context_lanes_and_flags(road):
    # Frame 0: bus centred in L0. Frame 1: centred on the L0/L1 boundary (y = 1.75): left
    # corners in L1, right corners in L0 -> several lanes. Frame 2: y = -1.0: right corners at
    # y = -2.275, off every lane.
    ego = ego_states([0.0, 0.0, 0.0], [0.0, 1.75, -1.0])
    ctx = build_context(make_input(ego, road))
    assert ctx.current_lane_ids == ("L0", "L0", "L0")  # centre y = 1.75 touches both; tie -> L0
    assert ctx.within_lanes.tolist() == [True, False, False]
    assert ctx.multiple_lanes.tolist() == [False, True, False]
    assert ctx.off_lane.tolist() == [False, False, True]
    assert not ctx.in_intersection.any()
    np.testing.assert_allclose(ctx.speed_limit, 10.0)
    np.testing.assert_allclose(ctx.lane_heading, 0.0, atol=1e-12)
    np.testing.assert_allclose(ctx.corner_outside[2], [0.0, 0.0, 0.525, 0.525], atol=1e-9)


def test_context_lane_plus_connector_counts_as_within():
    # Road lane R (x 0..20) -> connector C (x 20..40, in junction J). Rear axle at x = 15:
    # footprint x in [11.6, 23.6]: rear corners in R, front corners in C, C a successor of R ->
    # "connected": within lanes. Rear axle in R, not in the junction (x >= 20) -> no
    # intersection; at x = 25 the rear axle is on C and in J.
    r = straight_lane("R", 0.0, 0.0, 20.0, successors=("C",))
    c = straight_lane("C", 0.0, 20.0, 40.0, predecessors=("R",), is_connector=True)
    j = Junction("J", np.array([[20.0, -2.0], [40.0, -2.0], [40.0, 2.0], [20.0, 2.0]]))
    m = RoadMap(name="rc", lanes={"R": r, "C": c}, junctions=(j,))
    ctx = build_context(make_input(ego_states([15.0, 25.0]), m))
    assert ctx.within_lanes.tolist() == [True, True]
    assert ctx.in_intersection.tolist() == [False, True]
    assert ctx.current_lane_ids == ("R", "C")  # centre x = 17.6 (in R) and 27.6 (in C)


def test_map_index_is_cached_per_map_and_released():
    m = two_lane_road()
    assert map_index(m) is map_index(m)
    key = id(m)
    assert key in INDEX_CACHE
    del m
    gc.collect()
    assert key not in INDEX_CACHE


# --- drivable_area_compliance -----------------------------------------------------------


@pytest.mark.parametrize(("outside", "want"), [(0.29, 1.0), (0.31, 0.0)])
def test_drivable_area_corner_just_inside_and_outside_tolerance(road, outside, want):
    # Right edge of the drivable area: y = -1.75. Rear axle at y = -(1.75 - 1.275) - outside
    # puts the right corners at y = -1.75 - outside.
    y = -(1.75 - 1.275) - outside
    inp = make_input(ego_states(np.full(5, 50.0), y), road)
    res = drivable_area_compliance(inp, build_context(inp))
    assert res.value == want
    assert res.details["max_corner_outside"] == pytest.approx(outside, abs=1e-9)


# --- driving_direction_compliance -------------------------------------------------------


def _reverse_run(distance: float) -> np.ndarray:
    # Stand at x = 50 for frames 0..10, reverse `distance` m over frames 11..20 (-distance/10
    # per frame, i.e. `distance` m in exactly one 1 s window of 10 steps), then stand.
    t = 40
    x = np.full(t, 50.0)
    x[11:21] = 50.0 - distance * np.arange(1, 11) / 10.0
    x[21:] = 50.0 - distance
    v = np.zeros(t)
    v[11:21] = -distance  # m/s over that second
    return ego_states(x, 0.0, 0.0, v)


@pytest.mark.parametrize(("distance", "want"), [(1.9, 1.0), (4.0, 0.5), (6.1, 0.0)])
def test_driving_direction_reverse(road, distance, want):
    # Worst 1 s window: 10 steps of -distance/10 -> m = distance; < 2 -> 1, < 6 -> 0.5, else 0.
    inp = make_input(_reverse_run(distance), road)
    res = driving_direction_compliance(inp, build_context(inp))
    assert res.details["max_backward_progress"] == pytest.approx(distance, abs=1e-9)
    assert res.value == want


def test_driving_direction_wrong_way_forward(road):
    # Facing west (yaw pi) and driving forwards at 5 m/s in the eastbound L0: every step is
    # -0.5 m along the lane; 1 s window = -5 m -> m = 5 -> 0.5. At 10 m/s: m = 10 -> 0.
    for v, want in ((5.0, 0.5), (10.0, 0.0)):
        t = 30
        ego = ego_states(200.0 - v * np.arange(t) * DT, 0.0, np.pi, v)
        inp = make_input(ego, road)
        res = driving_direction_compliance(inp, build_context(inp))
        assert res.details["max_backward_progress"] == pytest.approx(v * 1.0, abs=1e-9)
        assert res.value == want


def test_driving_direction_forward_is_compliant(road):
    inp = make_input(constant_speed(50, 10.0), road)
    assert driving_direction_compliance(inp, build_context(inp)).value == 1.0


# --- speed_limit_compliance -------------------------------------------------------------


def test_speed_limit_overspeed_integral(road):
    # 101 frames (duration 10 s) at 11 m/s on a 10 m/s lane: overspeed 1 m/s at every frame.
    # sum = 101 * 1 * 0.1 = 10.1 m; score = 1 - 10.1 / (2.23 * 10) = 0.5470852...
    inp = make_input(constant_speed(101, 11.0), road)
    res = speed_limit_compliance(inp, build_context(inp))
    assert res.details["overspeed_integral"] == pytest.approx(10.1)
    assert res.value == pytest.approx(1.0 - 10.1 / 22.3)
    assert res.value == pytest.approx(0.547085202, abs=1e-9)


def test_speed_limit_partial_and_clamped(road):
    # 12 m/s for frames 0..49 then 10 m/s: sum = 50 * 2 * 0.1 = 10 -> 1 - 10 / 22.3.
    v = np.where(np.arange(101) < 50, 12.0, 10.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    inp = make_input(ego_states(x, 0.0, 0.0, v), road)
    assert speed_limit_compliance(inp, build_context(inp)).value == pytest.approx(1 - 10 / 22.3)
    # 20 m/s: sum = 101 * 10 * 0.1 = 101 > 22.3 -> clamped to 0.
    inp = make_input(constant_speed(101, 20.0), road)
    assert speed_limit_compliance(inp, build_context(inp)).value == 0.0


def test_speed_limit_off_lane_frames_have_no_limit(road):
    # 11 m/s with the centre off every lane (y = -10): no limit applies -> 1.
    inp = make_input(constant_speed(50, 11.0, y=-10.0), road)
    res = speed_limit_compliance(inp, build_context(inp))
    assert res.value == 1.0 and res.details["frames_without_limit"] == 50


def test_speed_limit_single_frame_is_invalid(road):
    inp = make_input(constant_speed(1, 11.0), road)
    assert not speed_limit_compliance(inp, build_context(inp)).valid


# --- each result names itself and reports every detail (mutation testing: docs/TESTING.md)


def test_drivable_area_result_names_itself_and_reports_every_detail(road):
    # Right corners at y = -1.75 - outside: inside (-0.2, -0.2), then 0.1 (outside, within the
    # 0.3 m tolerance), 0.31 and 0.5 (violations from frame 3 on), then inside again.
    outside = np.array([-0.2, -0.2, 0.1, 0.31, 0.5, -0.2])
    inp = make_input(ego_states(np.full(6, 50.0), -(1.75 - 1.275) - outside), road)
    res = drivable_area_compliance(inp, build_context(inp))
    assert (res.name, res.value, res.valid) == ("drivable_area_compliance", 0.0, True)
    assert res.details == {
        "max_corner_outside": pytest.approx(0.5, abs=1e-9),
        "first_violation_frame": 3,
        "frames_outside": 3,
    }
    inside = make_input(ego_states(np.full(3, 50.0)), road)
    res = drivable_area_compliance(inside, build_context(inside))
    assert (res.value, res.valid, res.details["first_violation_frame"]) == (1.0, True, None)
    assert res.details["frames_outside"] == 0


def test_driving_direction_result_names_itself_and_reports_every_detail(road):
    # _reverse_run(4.0): 4 m backwards over the steps into frames 11..20, so the worst 1 s
    # window (10 steps) ends at frame 20; the bus stays on L0 (lane index 0) throughout.
    inp = make_input(_reverse_run(4.0), road)
    res = driving_direction_compliance(inp, build_context(inp))
    assert (res.name, res.value, res.valid) == ("driving_direction_compliance", 0.5, True)
    assert res.details == {
        "max_backward_progress": pytest.approx(4.0, abs=1e-9),
        "window_steps": 10,
        "worst_frame": 20,
        "frames_off_lane": 0,
    }
    # Centre 10 m south of every lane for the last 5 of 20 frames: those count, and add no
    # progress either way.
    ego = constant_speed(20, 5.0)
    ego[15:, 1] = -10.0
    inp = make_input(ego, road)
    res = driving_direction_compliance(inp, build_context(inp))
    assert res.value == 1.0 and res.details["frames_off_lane"] == 5


def test_speed_limit_result_names_itself_and_reports_every_detail(road):
    # 12 m/s for frames 0..49 then 10 m/s on a 10 m/s lane: 50 frames 2 m/s over.
    v = np.where(np.arange(101) < 50, 12.0, 10.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    inp = make_input(ego_states(x, 0.0, 0.0, v), road)
    res = speed_limit_compliance(inp, build_context(inp))
    assert (res.name, res.valid) == ("speed_limit_compliance", True)
    assert res.details == {
        "overspeed_integral": pytest.approx(10.0),
        "max_overspeed": pytest.approx(2.0),
        "frames_over_limit": 50,
        "frames_without_limit": 0,
    }
    # 0.5 m/s over at every frame: frames_over_limit counts overspeed above 0, not above 1.
    inp = make_input(constant_speed(11, 10.5), road)
    assert speed_limit_compliance(inp, build_context(inp)).details["frames_over_limit"] == 11


def test_speed_limit_of_one_frame_names_why_it_is_not_scored(road):
    inp = make_input(constant_speed(1, 11.0), road)
    res = speed_limit_compliance(inp, build_context(inp))
    assert (res.name, res.value, res.valid) == ("speed_limit_compliance", 1.0, False)
    assert res.details["reason"] == "T < 2" and res.details["frames_over_limit"] == 1
    two = make_input(constant_speed(2, 11.0), road)  # duration 0.1 s: scored
    res = speed_limit_compliance(two, build_context(two))
    assert res.valid and "reason" not in res.details and res.value < 1.0


def test_driving_direction_reads_the_configured_window_and_counts_no_forward_credit(road):
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    # _reverse_run(4.0) reverses 0.4 m per step: a one-step window (0.1 s) sees 0.4 m.
    inp = make_input(_reverse_run(4.0), road)
    one_step = replace(DEFAULT_THRESHOLDS, direction_window_s=0.1)
    res = driving_direction_compliance(inp, build_context(inp), one_step)
    assert res.details["window_steps"] == 1
    assert res.details["max_backward_progress"] == pytest.approx(0.4, abs=1e-9)
    # Driving forwards only: no backward progress at all (forward steps are not a debt).
    fwd = make_input(constant_speed(30, 10.0), road)
    assert (
        driving_direction_compliance(fwd, build_context(fwd)).details["max_backward_progress"]
        == 0.0
    )


def test_off_lane_frames_add_no_progress_inside_a_backward_window(road):
    # Reversing 0.76 m per step into frames 11..20, the centre off every lane (y = -10) at
    # frames 15 and 16: those two steps count 0, so the worst 1 s window holds 8 x 0.76 =
    # 6.08 m backwards (>= 6 m: 0).
    t = 30
    x = np.full(t, 50.0)
    x[11:21] = 50.0 - 0.76 * np.arange(1, 11)
    x[21:] = x[20]
    y = np.zeros(t)
    y[15:17] = -10.0
    inp = make_input(ego_states(x, y, 0.0, 0.0), road)
    res = driving_direction_compliance(inp, build_context(inp))
    assert res.details["frames_off_lane"] == 2
    assert res.details["max_backward_progress"] == pytest.approx(8 * 0.76, abs=1e-9)
    assert res.value == 0.0
