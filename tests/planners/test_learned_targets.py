"""The learned planner's target builder on hand-checkable futures.

The scene: the tiny map's bus at frame 20 (rear axle at x = 21 heading east, the route along
y = 0), with clearances widened so that all three reference lines (0, +3.25, -3.25) are valid.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.planners.learned.batch_keys import (
    REF_MASK,
    TARGET_KEYS,
    TARGET_LON,
    TARGET_REF,
    TARGET_TRAJECTORY,
)
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.features import FeatureBuilder
from dtccl.planners.learned.targets import build_targets, point_to_polylines
from dtccl.sim.simulator import Simulator

EDGES = ModelConfig().lon_bin_edges  # (1, 8, 20, 40, 65)
TIMES = DT * np.arange(1, TRAJECTORY_STEPS + 1)


def _features(tiny_map, tiny_scenario, clearance: float = 6.0):
    sim = Simulator()
    inputs = sim.planner_input(sim.reset([tiny_scenario], start_frame=20))
    s = inputs.ref_s
    inputs = replace(
        inputs,
        ref_left_clearance=np.full_like(s, clearance),
        ref_right_clearance=np.full_like(s, clearance),
    )
    fb = FeatureBuilder(
        FeatureConfig(), maps={"tiny": tiny_map}, route_lanes={"tiny_route": ("r0_0", "c0")}
    )
    return inputs.ego, fb.build(inputs)


def _future(x0: float, speed: float, lateral_end: float = 0.0, channels: int = 3):
    x = x0 + speed * TIMES
    y = lateral_end * (TIMES / TIMES[-1]) ** 2
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    fut = np.zeros((1, TRAJECTORY_STEPS, channels))
    fut[0, :, 0], fut[0, :, 1], fut[0, :, 2] = x, y, yaw
    if channels == 6:
        fut[0, :, 3] = speed
    return fut


def test_straight_constant_speed(tiny_map, tiny_scenario):
    ego, feats = _features(tiny_map, tiny_scenario)
    assert feats[REF_MASK].all()
    out = build_targets(_future(21.0, 4.0), ego, feats, EDGES)
    assert tuple(out) == TARGET_KEYS
    traj = out[TARGET_TRAJECTORY]
    assert traj.shape == (1, 80, 4) and traj.dtype == np.float32
    np.testing.assert_allclose(traj[0, 0], [0.4, 0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(traj[0, -1], [32.0, 0.0, 1.0, 0.0], atol=1e-5)
    assert out[TARGET_REF].dtype == np.int64 and out[TARGET_LON].dtype == np.int64
    assert out[TARGET_REF].tolist() == [0]
    assert out[TARGET_LON].tolist() == [3]  # 32 m: 20 <= d < 40
    # Each speed lands in the bin its 8 s distance says.
    for speed, want in ((0.0, 0), (0.5, 1), (2.0, 2), (6.0, 4), (9.0, 5)):
        got = build_targets(_future(21.0, speed), ego, feats, EDGES)[TARGET_LON]
        assert got.tolist() == [want], speed


def test_future_ending_left_picks_the_left_line(tiny_map, tiny_scenario):
    ego, feats = _features(tiny_map, tiny_scenario)
    left = build_targets(_future(21.0, 8.0, 3.25), ego, feats, EDGES)
    assert left[TARGET_REF].tolist() == [1]  # ref_offsets = (0, +3.25, -3.25)
    right = build_targets(_future(21.0, 8.0, -3.25), ego, feats, EDGES)
    assert right[TARGET_REF].tolist() == [2]
    np.testing.assert_allclose(left[TARGET_TRAJECTORY][0, -1, :2], [64.0, 3.25], atol=1e-4)
    # When the left line is not valid (too little room), the nearest valid one is chosen.
    _, tight = _features(tiny_map, tiny_scenario, clearance=3.0)
    assert tight[REF_MASK].tolist() == [[True, False, False]]
    assert build_targets(_future(21.0, 8.0, 3.25), ego, tight, EDGES)[TARGET_REF].tolist() == [0]


def test_six_channel_future_and_bad_shapes(tiny_map, tiny_scenario):
    ego, feats = _features(tiny_map, tiny_scenario)
    three = build_targets(_future(21.0, 4.0, 1.0), ego, feats, EDGES)
    six = build_targets(_future(21.0, 4.0, 1.0, channels=6), ego, feats, EDGES)
    for key in TARGET_KEYS:
        np.testing.assert_array_equal(three[key], six[key])
    with pytest.raises(ValueError, match="ego_future"):
        build_targets(np.zeros((1, 40, 3)), ego, feats, EDGES)


def test_point_to_polylines():
    lines = np.zeros((1, 2, 3, 2))
    lines[0, 0, :, 0] = [0.0, 5.0, 5.0]  # ends with a repeated (padding) point
    lines[0, 1, :, 0] = [0.0, 5.0, 10.0]
    lines[0, 1, :, 1] = 2.0
    d = point_to_polylines(np.array([[8.0, 0.0]]), lines)
    np.testing.assert_allclose(d, [[3.0, 2.0]])
