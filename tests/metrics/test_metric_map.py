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
