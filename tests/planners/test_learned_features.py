"""The learned planner's feature builder and map-piece table on hand-checkable scenes.

Most cases use the tiny hand-made map (``conftest``: an eastbound road along y = 0, the bus
driving east at 8 m/s from x = 5, a lead car 35 m ahead at 6 m/s, a pedestrian crossing at
x = 62 from frame 30, a cone at (90, -1.3), the light yellow from frame 80 and red from 110).
The route reference's arc length equals x there, so expected values follow by hand.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dtccl.planners.learned import features as features_module
from dtccl.planners.learned.batch_keys import (
    AGENT_CHANNELS,
    AGENT_FEATURES,
    AGENT_KIND,
    AGENT_MASK,
    EGO_STATE,
    EGO_STATE_CHANNELS,
    FEATURE_KEYS,
    MAP_CHANNELS,
    MAP_LIGHT,
    MAP_MASK,
    MAP_ON_ROUTE,
    MAP_POINTS,
    MAP_SPEED_LIMIT,
    MAP_TYPE,
    POLYLINE_CONNECTOR,
    POLYLINE_CROSSWALK,
    POLYLINE_GUARDRAIL,
    POLYLINE_LANE,
    POLYLINE_ROAD_EDGE,
    REF_CHANNELS,
    REF_MASK,
    REF_POINTS,
)
from dtccl.planners.learned.config import FeatureConfig
from dtccl.planners.learned.features import (
    FeatureBuilder,
    apply_state_dropout,
    transform_to_world,
    world_to_ego,
)
from dtccl.planners.learned.map_polylines import build_map_polylines, map_polylines
from dtccl.sim.simulator import Simulator
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_STATIC, AGENT_VEHICLE

TINY_ROUTE = ("r0_0", "c0")
DTYPES = {
    EGO_STATE: np.float32,
    AGENT_FEATURES: np.float32,
    AGENT_KIND: np.int64,
    AGENT_MASK: np.bool_,
    MAP_POINTS: np.float32,
    MAP_TYPE: np.int64,
    MAP_ON_ROUTE: np.int64,
    MAP_LIGHT: np.int64,
    MAP_SPEED_LIMIT: np.float32,
    MAP_MASK: np.bool_,
    REF_POINTS: np.float32,
    REF_MASK: np.bool_,
}


def _shapes(cfg: FeatureConfig, b: int) -> dict[str, tuple[int, ...]]:
    na, h1, nm, p = cfg.max_agents, cfg.history_steps + 1, cfg.max_polylines, cfg.polyline_points
    r, nr = cfg.num_refs, cfg.ref_points
    return {
        EGO_STATE: (b, EGO_STATE_CHANNELS),
        AGENT_FEATURES: (b, na, h1, AGENT_CHANNELS),
        AGENT_KIND: (b, na),
        AGENT_MASK: (b, na),
        MAP_POINTS: (b, nm, p, MAP_CHANNELS),
        MAP_TYPE: (b, nm),
        MAP_ON_ROUTE: (b, nm),
        MAP_LIGHT: (b, nm),
        MAP_SPEED_LIMIT: (b, nm),
        MAP_MASK: (b, nm),
        REF_POINTS: (b, r, nr, REF_CHANNELS),
        REF_MASK: (b, r),
    }


def _tiny_builder(tiny_map, **cfg) -> FeatureBuilder:
    return FeatureBuilder(
        FeatureConfig(**cfg), maps={"tiny": tiny_map}, route_lanes={"tiny_route": TINY_ROUTE}
    )


def _tiny_input(tiny_scenario, frame: int):
    sim = Simulator()
    return sim.planner_input(sim.reset([tiny_scenario], start_frame=frame))


def _assert_contract(feats: dict, cfg: FeatureConfig, b: int) -> None:
    assert tuple(feats) == FEATURE_KEYS
    for key, shape in _shapes(cfg, b).items():
        assert feats[key].shape == shape, key
        assert feats[key].dtype == DTYPES[key], key
        if feats[key].dtype.kind == "f":
            assert np.all(np.isfinite(feats[key])), key


# ---------------------------------------------------------------------------------------
# Contract


def test_shapes_and_dtypes_tiny(tiny_map, tiny_scenario):
    fb = _tiny_builder(tiny_map)
    feats = fb.build(_tiny_input(tiny_scenario, 40))
    _assert_contract(feats, fb.config, 1)
    np.testing.assert_allclose(feats[EGO_STATE][0], [8.0, 0.0, 0.0])


def test_shapes_and_dtypes_corridor_and_other_sizes(corridor_scenarios):
    sim = Simulator()
    inputs = sim.planner_input(sim.reset(corridor_scenarios, start_frame=30))
    b = len(corridor_scenarios)
    for cfg in (
        FeatureConfig(),
        FeatureConfig(max_agents=3, max_polylines=7, polyline_points=4, ref_points=5),
    ):
        feats = FeatureBuilder(cfg).build(inputs)
        _assert_contract(feats, cfg, b)
        assert feats[MAP_MASK].all()  # the corridor has far more than 40 pieces within 100 m
        assert feats[REF_MASK][:, 0].all()  # the centre line is always valid


def test_builder_never_reads_the_future(tiny_map, tiny_scenario):
    class Forbidden:
        def __getattr__(self, name):
            raise AssertionError(f"the feature builder read the future ({name})")

        def __bool__(self):
            raise AssertionError("the feature builder looked at the future")

    inputs = _tiny_input(tiny_scenario, 40)
    assert inputs.future is None
    fb = _tiny_builder(tiny_map)
    plain = fb.build(inputs)
    spied = fb.build(replace(inputs, future=Forbidden()))
    for key in FEATURE_KEYS:
        np.testing.assert_array_equal(plain[key], spied[key])


# ---------------------------------------------------------------------------------------
# Agents


def test_agent_ten_metres_ahead(tiny_map, tiny_scenario):
    # Frame 125 (t = 12.5 s): the bus's rear axle at x = 105, the lead car's centre at 115.
    feats = _tiny_builder(tiny_map).build(_tiny_input(tiny_scenario, 125))
    car = feats[AGENT_FEATURES][0, 0]
    assert feats[AGENT_KIND][0, 0] == AGENT_VEHICLE and feats[AGENT_MASK][0, 0]
    np.testing.assert_allclose(car[-1], [10, 0, 1, 0, 6, 0, 4.6, 1.9, 1], atol=1e-4)
    # 2 s earlier the car was 12 m further back, relative to the bus's rear axle *now*.
    np.testing.assert_allclose(car[0, :2], [-2.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(car[:, 4], 6.0, atol=1e-3)


def test_agents_nearest_first_with_radius_cut_and_zero_padding(tiny_map, tiny_scenario):
    # Frame 20: bus at x = 21, car at 52 (31 m), cone at (90, -1.3) (69 m), no pedestrian yet.
    inputs = _tiny_input(tiny_scenario, 20)
    feats = _tiny_builder(tiny_map).build(inputs)
    mask, kind, af = feats[AGENT_MASK][0], feats[AGENT_KIND][0], feats[AGENT_FEATURES][0]
    np.testing.assert_array_equal(mask[:3], [True, True, False])
    np.testing.assert_array_equal(kind[:2], [AGENT_VEHICLE, AGENT_STATIC])
    np.testing.assert_allclose(af[0, -1, :2], [31.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(af[1, -1, :2], [69.0, -1.3], atol=1e-4)
    assert not mask[2:].any() and not kind[2:].any() and not af[2:].any()

    near = _tiny_builder(tiny_map, radius=50.0).build(inputs)
    np.testing.assert_array_equal(near[AGENT_MASK][0, :2], [True, False])
    assert not near[AGENT_FEATURES][0, 1:].any()
    one = _tiny_builder(tiny_map, max_agents=1).build(inputs)
    assert one[AGENT_FEATURES].shape[1] == 1 and one[AGENT_KIND][0, 0] == AGENT_VEHICLE


def test_agent_history_invalid_frames_are_zero(tiny_map, tiny_scenario):
    # Frame 40: the pedestrian appeared at frame 30, so the first 10 of 21 frames are invalid.
    feats = _tiny_builder(tiny_map).build(_tiny_input(tiny_scenario, 40))
    kinds = feats[AGENT_KIND][0]
    ped = feats[AGENT_FEATURES][0, int(np.flatnonzero(kinds == AGENT_PEDESTRIAN)[0])]
    assert not ped[:10].any()
    np.testing.assert_array_equal(ped[10:, 8], 1.0)
    np.testing.assert_array_equal(ped[10, 4:6], 0.0)  # its previous frame is invalid
    np.testing.assert_allclose(ped[11:, 4:6], np.tile([0.0, 1.3], (10, 1)), atol=1e-3)
    np.testing.assert_allclose(ped[-1, 2:4], [0.0, 1.0], atol=1e-6)  # walking north = left


def test_longer_history_takes_the_last_frames(tiny_map, tiny_scenario):
    inputs = _tiny_input(tiny_scenario, 60)
    full = _tiny_builder(tiny_map).build(inputs)[AGENT_FEATURES]
    short = _tiny_builder(tiny_map, history_steps=5).build(inputs)[AGENT_FEATURES]
    assert short.shape[2] == 6
    np.testing.assert_allclose(short[:, :, 1:], full[:, :, -5:], atol=1e-6)  # frame 0: fwd diff


def test_agents_and_reference_are_invariant_to_moving_the_world(tiny_map, tiny_scenario):
    """Rotate and shift everything the planner sees: ego-frame features must not change."""
    inputs = replace(_tiny_input(tiny_scenario, 40), networks=(), routes=(), light_lane_ids=())
    angle, shift = 2.0, np.array([300.0, -50.0])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def move_xy(xy):
        return xy @ rot.T + shift

    def move_pose(x):
        x = x.copy()
        x[..., :2] = move_xy(x[..., :2])
        x[..., 2] += angle
        return x

    moved = replace(
        inputs,
        ego=move_pose(inputs.ego),
        ego_history=move_pose(inputs.ego_history),
        agent_xy=move_xy(inputs.agent_xy),
        agent_yaw=inputs.agent_yaw + angle,
        agent_history_xy=move_xy(inputs.agent_history_xy),
        agent_history_yaw=inputs.agent_history_yaw + angle,
        ref_xy=move_xy(inputs.ref_xy),
        ref_yaw=inputs.ref_yaw + angle,
    )
    fb = _tiny_builder(tiny_map)
    a, b = fb.build(inputs), fb.build(moved)
    for key in FEATURE_KEYS:
        np.testing.assert_allclose(a[key], b[key], atol=2e-4, err_msg=key)
    assert not a[MAP_MASK].any()  # no network named: no map pieces


# ---------------------------------------------------------------------------------------
# Map pieces


def test_tiny_piece_table(tiny_map):
    table = build_map_polylines(tiny_map, 20.0, 10)
    counts = {k: int(np.sum(table.kind == k)) for k in range(5)}
    # road 120 m -> 6, connector 60 m -> 3, crosswalk 8 m -> 1, kerb 180 m -> 9, rail 40 m -> 2
    assert counts == {
        POLYLINE_LANE: 6,
        POLYLINE_CONNECTOR: 3,
        POLYLINE_CROSSWALK: 1,
        POLYLINE_ROAD_EDGE: 9,
        POLYLINE_GUARDRAIL: 2,
    }
    pts = table.points
    step = np.linalg.norm(np.diff(pts[:, :, :2], axis=1), axis=-1).sum(1)
    assert np.all(step <= 20.0 + 1e-9)
    lanes = np.isin(table.kind, (POLYLINE_LANE, POLYLINE_CONNECTOR))
    np.testing.assert_allclose(pts[lanes][..., 5], 1.75)  # left boundary y
    np.testing.assert_allclose(pts[lanes][..., 7], -1.75)  # right boundary y
    np.testing.assert_allclose(pts[lanes][..., 2:4], np.broadcast_to([1.0, 0.0], (9, 10, 2)))
    np.testing.assert_allclose(table.speed_limit[lanes], 13.9)
    edges = np.isin(table.kind, (POLYLINE_ROAD_EDGE, POLYLINE_GUARDRAIL))
    for side in (slice(4, 6), slice(6, 8)):
        np.testing.assert_array_equal(pts[edges][..., side], pts[edges][..., :2])
    assert np.all(table.speed_limit[~lanes] == 0.0) and np.all(table.lane[~lanes] == -1)
    cw = pts[table.kind == POLYLINE_CROSSWALK][0]
    np.testing.assert_allclose(np.abs(cw[:, 2:4]), np.broadcast_to([0.0, 1.0], (10, 2)), atol=1e-9)
    np.testing.assert_allclose(sorted([cw[0, 4], cw[0, 6]]), [60.0, 64.0])
    np.testing.assert_allclose(cw[:, 0], 62.0)
    assert map_polylines(tiny_map, 20.0, 10) is map_polylines(tiny_map, 20.0, 10)  # memoised


def test_query_is_exact_against_brute_force(corridor_scenarios):
    fb = FeatureBuilder(FeatureConfig())
    table = fb.polylines("corridor")
    rng = np.random.default_rng(0)
    lo, hi = table.anchor.min(0) - 50, table.anchor.max(0) + 50
    xy = rng.uniform(lo, hi, size=(300, 2))
    for k, radius in ((40, 100.0), (5, 30.0), (1, 1e4)):
        index, dist = table.query(xy, k, radius)
        gap = np.linalg.norm(table.centre[None] - xy[:, None, None], axis=-1).min(-1)  # (Q, M)
        gap = np.where(gap <= radius, gap, np.inf)
        want = np.sort(gap, axis=1)[:, :k]
        np.testing.assert_allclose(dist, want)
        real = index >= 0
        np.testing.assert_array_equal(real, np.isfinite(want))
        got = np.take_along_axis(gap, np.maximum(index, 0), axis=1)
        np.testing.assert_allclose(np.where(real, got, np.inf), want)


def test_map_nearest_first_radius_and_padding(tiny_map, tiny_scenario):
    # Frame 20, bus at x = 21: with a 30 m radius the tiny map has fewer than 40 pieces.
    fb = _tiny_builder(tiny_map, radius=30.0)
    feats = fb.build(_tiny_input(tiny_scenario, 20))
    mask = feats[MAP_MASK][0]
    n = int(mask.sum())
    assert 0 < n < 40 and mask[:n].all() and not mask[n:].any()
    centre = feats[MAP_POINTS][0, :n, :, :2]
    d = np.linalg.norm(centre, axis=-1).min(-1)
    assert np.all(np.diff(d) >= -1e-5) and np.all(d <= 30.0 + 1e-4)
    for key in (MAP_POINTS, MAP_TYPE, MAP_ON_ROUTE, MAP_LIGHT, MAP_SPEED_LIMIT):
        assert not feats[key][0, n:].any(), key
    # The crosswalk at x = 60..64 lies 39 m ahead: outside 30 m, inside the default radius.
    assert POLYLINE_CROSSWALK not in feats[MAP_TYPE][0, :n]
    wide = _tiny_builder(tiny_map).build(_tiny_input(tiny_scenario, 20))
    assert POLYLINE_CROSSWALK in wide[MAP_TYPE][0][wide[MAP_MASK][0]]


def test_on_route_pieces(corridor_scenarios):
    sim = Simulator()
    inputs = sim.planner_input(sim.reset(corridor_scenarios, start_frame=30))
    fb = FeatureBuilder(FeatureConfig())
    feats = fb.build(inputs)
    table = fb.polylines("corridor")
    route = set(fb.route_lane_ids("corridor-main"))
    lane_id = np.array([*table.lane_ids, ""])  # index -1: not a lane
    index, _ = table.query(inputs.ego[:, :2], 40, 100.0)
    names = lane_id[np.where(index >= 0, table.lane[np.maximum(index, 0)], -1)]
    on = feats[MAP_ON_ROUTE].astype(bool)
    np.testing.assert_array_equal(on, np.isin(names, list(route)))
    off_road_lanes = np.isin(feats[MAP_TYPE], (POLYLINE_LANE, POLYLINE_CONNECTOR)) & ~on
    assert off_road_lanes.any()  # other roads and parallel lanes are in view, off the route
    assert not on[np.isin(feats[MAP_TYPE], (POLYLINE_CROSSWALK, POLYLINE_ROAD_EDGE))].any()
    for b in range(len(corridor_scenarios)):
        ahead = feats[MAP_POINTS][b, on[b], :, 0] > 5.0
        assert ahead.any(), b  # the route continues in front of the bus
        # On-route pieces lie along the route's centre line (the offset-0 reference line).
        ref = feats[REF_POINTS][b, 0, :, :2]
        pts = feats[MAP_POINTS][b, on[b], :, :2].reshape(-1, 2)
        near = np.linalg.norm(pts[:, None] - ref[None], axis=-1).min(1)
        close = (pts[:, 0] > -5.0) & (pts[:, 0] < 60.0)  # within the reference line's span
        assert np.all(near[close] < 4.0), b


def test_light_state_on_the_route_connector(tiny_map, tiny_scenario):
    fb = _tiny_builder(tiny_map)
    for frame, want in ((50, LIGHT_GREEN), (115, LIGHT_RED)):
        feats = fb.build(_tiny_input(tiny_scenario, frame))
        mask, kind, light = feats[MAP_MASK][0], feats[MAP_TYPE][0], feats[MAP_LIGHT][0]
        conn = mask & (kind == POLYLINE_CONNECTOR)
        assert conn.any(), frame
        np.testing.assert_array_equal(light[conn], want)
        np.testing.assert_array_equal(light[mask & ~conn], LIGHT_UNKNOWN)
        np.testing.assert_array_equal(feats[MAP_ON_ROUTE][0][mask & (kind <= 1)], 1)
        np.testing.assert_allclose(feats[MAP_SPEED_LIMIT][0][mask & (kind <= 1)], 13.9, rtol=1e-6)


# ---------------------------------------------------------------------------------------
# Reference lines


def test_reference_lines_and_their_event_flags(tiny_map, tiny_scenario):
    # Frame 110 (red from 110): bus at s = x = 93; samples at s = 83, 88, ..., 198 (clamped to
    # the reference's end at 180); the stop line at 120 falls in [118, 123): sample 7.
    fb = _tiny_builder(tiny_map)
    ref = fb.build(_tiny_input(tiny_scenario, 110))[REF_POINTS][0]
    np.testing.assert_allclose(ref[0, :4, 0], [-10, -5, 0, 5], atol=1e-4)
    np.testing.assert_allclose(ref[:, 0, 1], [0.0, 3.25, -3.25], atol=1e-4)  # lateral offsets
    np.testing.assert_allclose(ref[..., 2:4], np.broadcast_to([1.0, 0.0], ref[..., 2:4].shape))
    np.testing.assert_allclose(ref[..., 4], 13.9, rtol=1e-6)
    for r in range(3):
        np.testing.assert_array_equal(np.flatnonzero(ref[r, :, 5]), [7])
        np.testing.assert_allclose(ref[r, 7, 0], 25.0, atol=1e-4)
    # Past the reference's end (s = 180) the samples repeat its last point with no events.
    end = ref[0, :, 0] == ref[0, -1, 0]
    np.testing.assert_allclose(ref[0, -1, 0], 180.0 - 93.0, atol=1e-4)
    assert end.sum() == 4 and not ref[:, end, 5:].any()  # s = 183, 188, 193, 198 -> 180

    green = fb.build(_tiny_input(tiny_scenario, 50))[REF_POINTS][0]
    assert not green[..., 5].any()  # a green light is no stop

    # Frame 20: bus at s = 21, samples at 11, 16, ...: the crosswalk [60, 64] overlaps the
    # intervals [56, 61) and [61, 66), the bus stop [20, 40] those from [16, 21) to [36, 41).
    early = fb.build(_tiny_input(tiny_scenario, 20))[REF_POINTS][0]
    np.testing.assert_array_equal(np.flatnonzero(early[0, :, 6]), [9, 10])
    np.testing.assert_array_equal(np.flatnonzero(early[0, :, 7]), [1, 2, 3, 4, 5])


def test_reference_mask_follows_the_clearance(tiny_map, tiny_scenario):
    inputs = _tiny_input(tiny_scenario, 20)  # bus at s = 21; needs 3.25 + 1.275 = 4.525 m
    fb = _tiny_builder(tiny_map)
    np.testing.assert_array_equal(fb.build(inputs)[REF_MASK][0], [True, False, False])
    s = inputs.ref_s
    wide = replace(
        inputs, ref_left_clearance=np.full_like(s, 4.6), ref_right_clearance=np.full_like(s, 4.6)
    )
    np.testing.assert_array_equal(fb.build(wide)[REF_MASK][0], [True, True, True])
    # A narrow spot 30 m ahead blocks the left line; the same spot 50 m ahead does not.
    for spot, want in ((51.0, False), (71.0, True)):
        left = np.where(np.abs(s - spot) < 1.0, 4.4, 4.6)
        narrow = replace(wide, ref_left_clearance=left)
        np.testing.assert_array_equal(fb.build(narrow)[REF_MASK][0], [True, want, True])


def test_reference_window_matches_the_whole_reference(corridor_scenarios, monkeypatch):
    """The fast path (a window of the reference around the bus) against the whole row."""
    sim = Simulator()
    fb = FeatureBuilder(FeatureConfig())
    for frame in (20, 90):
        inputs = sim.planner_input(sim.reset(corridor_scenarios, start_frame=frame))
        fast = fb.build(inputs)
        with monkeypatch.context() as m:
            m.setattr(features_module, "_WINDOW_MARGIN", 1e6)  # window = the whole row
            slow = fb.build(inputs)
        for key in (REF_POINTS, REF_MASK):
            np.testing.assert_allclose(fast[key], slow[key], atol=1e-3, err_msg=key)


# ---------------------------------------------------------------------------------------
# Augmentation and frame conversions


def test_state_dropout_zeroes_exactly_a_and_steer():
    rng = np.random.default_rng(0)
    ego = rng.uniform(0.5, 2.0, size=(64, 3)).astype(np.float32)
    other = np.ones((64, 2), np.float32)
    feats = {EGO_STATE: ego, AGENT_MASK: other}
    out = apply_state_dropout(feats, np.random.default_rng(7), 0.5)
    again = apply_state_dropout(feats, np.random.default_rng(7), 0.5)
    np.testing.assert_array_equal(out[EGO_STATE], again[EGO_STATE])  # deterministic
    dropped = np.all(out[EGO_STATE][:, 1:] == 0.0, axis=1)
    assert 10 < dropped.sum() < 54
    np.testing.assert_array_equal(out[EGO_STATE][:, 0], ego[:, 0])  # speed is kept
    np.testing.assert_array_equal(out[EGO_STATE][~dropped], ego[~dropped])
    assert np.all(ego[:, 1:] > 0) and feats[EGO_STATE] is ego  # input not mutated
    assert out[AGENT_MASK] is other and out is not feats
    assert not apply_state_dropout(feats, rng, 1.0)[EGO_STATE][:, 1:].any()
    np.testing.assert_array_equal(apply_state_dropout(feats, rng, 0.0)[EGO_STATE], ego)
    with pytest.raises(ValueError):
        apply_state_dropout(feats, rng, 1.5)


def test_world_to_ego_and_back_is_identity():
    rng = np.random.default_rng(3)
    ego = np.zeros((5, 6))
    ego[:, :2] = rng.uniform(-500, 500, (5, 2))
    ego[:, 2] = rng.uniform(-np.pi, np.pi, 5)
    poses = np.concatenate(
        [rng.uniform(-500, 500, (5, 80, 2)), rng.uniform(-np.pi, np.pi, (5, 80, 1))], -1
    )
    local = world_to_ego(poses, ego)
    assert local.shape == (5, 80, 4)
    back = transform_to_world(local, ego)
    np.testing.assert_allclose(back[..., :2], poses[..., :2], atol=1e-9)
    dyaw = np.angle(np.exp(1j * (back[..., 2] - poses[..., 2])))
    np.testing.assert_allclose(dyaw, 0.0, atol=1e-9)
    # The ego's own pose is the origin; a point 10 m ahead is (10, 0).
    c, s = np.cos(ego[:, 2]), np.sin(ego[:, 2])
    ahead = np.stack([ego[:, 0] + 10 * c, ego[:, 1] + 10 * s, ego[:, 2]], -1)[:, None]
    np.testing.assert_allclose(world_to_ego(ahead, ego)[:, 0], [[10, 0, 1, 0]] * 5, atol=1e-9)
