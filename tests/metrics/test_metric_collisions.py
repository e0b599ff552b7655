"""no_ego_at_fault_collisions and time_to_collision_within_bound on hand-built scenes.

Geometry (see metric_scenes): rear axle at (x, y); the bus footprint spans
x in [x - 3.4, x + 8.6], y in [y - 1.275, y + 1.275]. A car is 4.5 x 1.8 m (half 2.25 x 0.9).
Ego at 5 m/s moves 0.5 m per frame. Lanes: L0 y in [-1.75, 1.75], L1 y in [1.75, 5.25].
"""

from __future__ import annotations

import numpy as np
import pytest
from metric_scenes import agent, constant_speed, ego_states, make_input, two_lane_road

from dtccl.metrics import build_context, evaluate_run
from dtccl.metrics.no_ego_at_fault_collisions import (
    ACTIVE_FRONT,
    ACTIVE_LATERAL,
    ACTIVE_REAR,
    STOPPED_EGO,
    STOPPED_TRACK,
    find_collisions,
    no_ego_at_fault_collisions,
)
from dtccl.metrics.time_to_collision_within_bound import (
    time_to_collision,
    time_to_collision_within_bound,
)
from dtccl.world.map.types import Junction, RoadMap
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_STATIC


@pytest.fixture(scope="module")
def road():
    return two_lane_road()


def _collisions(inp):
    ctx = build_context(inp)
    return ctx, find_collisions(inp, ctx), no_ego_at_fault_collisions(inp, ctx)


def test_stopped_track_rear_end_is_at_fault(road):
    # Ego at 5 m/s from x = 0: bumper at 8.6 + 0.5 t. Stopped car centred at x = 14.1 ->
    # its rear at 14.1 - 2.25 = 11.85. Overlap iff 8.6 + 0.5 t > 11.85 <=> t > 6.5 -> frame 7.
    # (Scenes avoid exact touching at a frame: floating point would decide it.)
    t = 12
    inp = make_input(constant_speed(t, 5.0), road, agents=[agent(t, 14.1, 0.0, speed=0.0)])
    _, events, res = _collisions(inp)
    assert [(e.agent, e.frame, e.collision_type, e.at_fault) for e in events] == [
        (0, 7, STOPPED_TRACK, True)
    ]
    assert res.value == 0.0  # one vehicle: max(0, 1 - 1 / (0 + 1)) = 0
    assert res.details["at_fault_counts"] == {"vehicle": 1, "vru": 0, "object": 0}
    assert evaluate_run(inp).score == 0.0


def test_stopped_ego_hit_from_behind_is_not_at_fault(road):
    # Ego stands at x = 0 (rear bumper at -3.4). Car at 5 m/s, centre -7.4 + 0.5 t -> front
    # at -5.15 + 0.5 t. Overlap iff -5.15 + 0.5 t > -3.4 <=> t > 3.5 -> frame 4; ego speed 0.
    t = 12
    tt = np.arange(t)
    inp = make_input(
        ego_states(np.zeros(t)), road, agents=[agent(t, -7.4 + 0.5 * tt, 0.0, speed=5.0)]
    )
    _, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [(4, STOPPED_EGO, False)]
    assert res.value == 1.0


def test_moving_ego_rear_ended_is_active_rear(road):
    # Ego at 1 m/s (0.1 m/frame, rear bumper at -3.4 + 0.1 t); car at 5 m/s behind, front at
    # -5.15 + 0.5 t. Overlap iff 0.4 t > 1.75 <=> t > 4.375 -> frame 5. The car centre
    # is straight behind the rear axle: relative angle 180 deg > 150 -> active rear, no fault.
    t = 12
    tt = np.arange(t)
    inp = make_input(
        constant_speed(t, 1.0), road, agents=[agent(t, -7.4 + 0.5 * tt, 0.0, speed=5.0)]
    )
    _, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [(5, ACTIVE_REAR, False)]
    assert res.value == 1.0


def test_lateral_collision_while_changing_lanes_is_at_fault(road):
    # Ego at 5 m/s drifting left: y_t = 1.0 + 0.05 t (yaw 0). Car alongside in L1: centre
    # (x_t + 3, 3.5), right side y = 2.6, x in [x_t + 0.75, x_t + 5.25] (inside the bus's
    # x-range, behind its bumper at x_t + 8.6). Overlap iff y_t + 1.275 > 2.6 <=> t > 6.5 ->
    # frame 7 (y = 1.35). Then the bus's left corners (y = 2.625) are in L1 only and its right
    # corners (y = 0.075) in L0 only: in two lanes, not within them -> lateral, at fault.
    # Relative angle from the rear axle: atan2(3.5 - 1.35, 3) = 35.6 deg: not behind.
    t = 20
    tt = np.arange(t)
    ego = ego_states(0.5 * tt, 1.0 + 0.05 * tt, 0.0, 5.0)
    inp = make_input(ego, road, agents=[agent(t, 3.0 + 0.5 * tt, 3.5, speed=5.0)])
    ctx, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [(7, ACTIVE_LATERAL, True)]
    assert ctx.multiple_lanes[7] and not ctx.within_lanes[7]
    assert res.value == 0.0


def test_car_side_swiping_a_bus_that_keeps_its_lane_is_not_at_fault(road):
    # Bus centred in L0 (corners y = +-1.275, all in L0). Car at x_t + 3 drifting right:
    # y_c = 3.5 - 0.1 t, right side y_c - 0.9. Overlap iff y_c - 0.9 < 1.275 <=> t > 13.25 ->
    # frame 14. Lateral, ego within its lane -> not at fault.
    t = 20
    tt = np.arange(t)
    inp = make_input(
        constant_speed(t, 5.0), road, agents=[agent(t, 3.0 + 0.5 * tt, 3.5 - 0.1 * tt, speed=5.0)]
    )
    ctx, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [
        (14, ACTIVE_LATERAL, False)
    ]
    assert ctx.within_lanes.all()
    assert res.value == 1.0


def _cone(t, x, y):
    return agent(t, x, y, speed=0.0, size=(0.5, 0.5), kind=AGENT_STATIC)


def test_static_cone_once_is_half_twice_is_zero(road):
    # Cone 1 at x = 10.95 (rear 10.7): 8.6 + 0.5 t > 10.7 <=> t > 4.2 -> frame 5.
    # Cone 2 at x = 13.95, y = 0.5 (rear 13.7): t > 10.2 -> frame 11. Both stopped tracks.
    # Objects allow one: 1 cone -> 1 - 1/2 = 0.5; 2 cones -> max(0, 1 - 2/2) = 0.
    t = 15
    one = make_input(constant_speed(t, 5.0), road, agents=[_cone(t, 10.95, 0.0)])
    two = make_input(
        constant_speed(t, 5.0), road, agents=[_cone(t, 10.95, 0.0), _cone(t, 13.95, 0.5)]
    )
    _, ev1, r1 = _collisions(one)
    _, ev2, r2 = _collisions(two)
    assert [(e.frame, e.collision_type) for e in ev1] == [(5, STOPPED_TRACK)]
    assert [(e.frame, e.collision_type) for e in ev2] == [(5, STOPPED_TRACK), (11, STOPPED_TRACK)]
    assert r1.value == 0.5
    assert r2.value == 0.0


def test_pedestrian_collision_is_vru_zero(road):
    # A standing pedestrian (0.6 x 0.6) at x = 11 in the lane: stopped track -> VRU count 1.
    t = 15
    ped = agent(t, 11.0, 0.0, speed=0.0, size=(0.6, 0.6), kind=AGENT_PEDESTRIAN)
    _, _, res = _collisions(make_input(constant_speed(t, 5.0), road, agents=[ped]))
    assert res.details["at_fault_counts"] == {"vehicle": 0, "vru": 1, "object": 0}
    assert res.value == 0.0


def test_invalid_frames_never_collide(road):
    t = 12
    car = agent(t, 14.1, 0.0)
    car["valid"][:] = False
    car["xy"][:] = np.nan
    _, events, res = _collisions(make_input(constant_speed(t, 5.0), road, agents=[car]))
    assert events == () and res.value == 1.0


# --- time to collision -------------------------------------------------------------------


def _ttc_scene(road, t_frames):
    # Ego at 10 m/s: rear axle x_t = t (1 m per frame), bumper at 8.6 + t. Stopped car centred
    # at 31.35 -> rear at 29.1: gap g_t = 20.5 - t. Projected k steps (0.1 s each) the ego moves
    # k m: overlap iff k > 20.5 - t -> k_min = 21 - t -> TTC_t = 0.1 (21 - t).
    # TTC_t > 0.95 <=> 21 - t >= 10 <=> t <= 11: frames 0..11 pass, frame 12 gives 0.9 s.
    car = agent(t_frames, 31.35, 0.0, speed=0.0)
    return make_input(constant_speed(t_frames, 10.0), road, agents=[car])


def test_ttc_just_above_bound(road):
    inp = _ttc_scene(road, 12)
    ctx = build_context(inp)
    ttc = time_to_collision(inp, ctx)
    np.testing.assert_allclose(ttc, 0.1 * (21 - np.arange(12)), atol=1e-12)
    res = time_to_collision_within_bound(inp, ctx)
    assert res.value == 1.0
    assert res.details["min_ttc"] == pytest.approx(1.0)


def test_ttc_just_below_bound(road):
    inp = _ttc_scene(road, 13)
    res = time_to_collision_within_bound(inp, build_context(inp))
    assert res.value == 0.0
    assert res.details["min_ttc"] == pytest.approx(0.9)
    assert res.details["first_violation_frame"] == 12


def test_ttc_stopped_ego_is_infinite(road):
    t = 5
    inp = make_input(ego_states(np.full(t, 20.0)), road, agents=[agent(t, 31.35, 0.0)])
    ttc = time_to_collision(inp, build_context(inp))
    assert np.all(np.isinf(ttc))


def test_ttc_zero_at_an_at_fault_collision(road):
    # The rear-end scene: at-fault collision at frame 7 -> TTC 0 there.
    t = 12
    inp = make_input(constant_speed(t, 5.0), road, agents=[agent(t, 14.1, 0.0)])
    ttc = time_to_collision(inp, build_context(inp))
    assert ttc[7] == 0.0
    assert np.isinf(ttc[8:]).all()  # the collided track is no longer considered


def test_ttc_lateral_tracks_count_only_when_ego_straddles_lanes(road):
    # A car whose centre is 4 m ahead of the rear axle at y = 4.5, heading 0.3 rad to the
    # right at 10 m/s (towards the bus: lateral 10 sin 0.3 = 2.96 m/s; longitudinal 9.55 m/s).
    # Its lowest corner (front right) is at y = 4.5 - 2.25 sin 0.3 - 0.9 cos 0.3 = 2.975,
    # x = 4 + 2.25 cos 0.3 + 0.9 sin 0.3 = 6.41 (inside the bus's x-range). Relative angle
    # from the rear axle atan2(4.5 - y, 4) = 48 deg (y = 0) / 41 deg (y = 1): never "ahead".
    # Bus in L0 (y = 0): the car is ignored -> TTC inf everywhere -> 1 (were it considered,
    # the 1.7 m gap would close in ~0.6 s).
    # Bus straddling L0/L1 (y = 1.0, corners y in [-0.275, 2.275]): the car is considered; the
    # 0.7 m gap closes in ~0.24 s -> TTC 0.3 s < 0.95 -> 0.
    t = 3
    tt = np.arange(t)
    for y_ego, want in ((0.0, 1.0), (1.0, 0.0)):
        ego = ego_states(tt * 1.0, y_ego, 0.0, 10.0)
        car = agent(t, 4.0 + tt * 1.0, 4.5, yaw=-0.3, speed=10.0)
        inp = make_input(ego, road, agents=[car])
        ctx = build_context(inp)
        assert ctx.within_lanes.all() == (y_ego == 0.0)
        assert time_to_collision_within_bound(inp, ctx).value == want


def test_ttc_lateral_tracks_count_in_an_intersection_even_within_the_lane(road):
    # The scene above with the bus centred in L0 (within its lane) but its rear axle inside a
    # junction polygon: nuPlan's rule considers every track that is not behind when the ego
    # is in an intersection, so the car coming in from the left at 48 deg counts.
    # Its lowest corner (y = 2.975) closes on the bus's left side (y = 1.275) at
    # 10 sin 0.3 = 2.955 m/s: 1.7 / 2.955 = 0.575 s -> first projected overlap at 0.6 s
    # (longitudinally the corner stays inside the bus's x-range: relative speed
    # 10 cos 0.3 - 10 = -0.45 m/s moves it 0.27 m back). 0.6 < 0.95 -> 0.
    junction = Junction("J", np.array([[-20.0, -1.75], [60.0, -1.75], [60.0, 5.25], [-20, 5.25]]))
    crossing = RoadMap(name="two_lane_junction", lanes=road.lanes, junctions=(junction,))
    t = 3
    tt = np.arange(t)
    ego = ego_states(tt * 1.0, 0.0, 0.0, 10.0)
    car = agent(t, 4.0 + tt * 1.0, 4.5, yaw=-0.3, speed=10.0)
    for road_map, want in ((road, 1.0), (crossing, 0.0)):
        inp = make_input(ego, road_map, agents=[car])
        ctx = build_context(inp)
        assert ctx.within_lanes.all()
        assert ctx.in_intersection.all() == (road_map is crossing)
        assert time_to_collision_within_bound(inp, ctx).value == want
    assert time_to_collision(inp, ctx)[0] == pytest.approx(0.6)


def test_reversing_into_a_stopped_car_is_stopped_track_at_fault(road):
    # The bus reverses at 1 m/s: rear axle x_t = -0.1 t, rear bumper -3.4 - 0.1 t. A parked car
    # centred at x = -6.0 (front at -3.75) is straight behind (relative angle 180 deg > 150).
    # Overlap iff -3.4 - 0.1 t < -3.75 <=> t > 3.5 -> frame 4. The track is stopped, which is
    # checked before "behind": stopped track, at fault (not an active rear-end).
    t = 8
    tt = np.arange(t)
    inp = make_input(ego_states(-0.1 * tt, 0.0, 0.0, -1.0), road, agents=[agent(t, -6.0, 0.0)])
    _, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [(4, STOPPED_TRACK, True)]
    assert res.value == 0.0


def test_a_stopped_ego_is_never_at_fault_even_against_a_stopped_track(road):
    # The bus stands at x = 0; a standing pedestrian appears (valid from frame 3) right in
    # front of the bumper (x = 8.0, inside [-3.4, 8.6]). Both stopped: stopped_ego is checked
    # first -> not at fault, the score keeps 1.
    t = 6
    ped = agent(t, 8.0, 0.0, size=(0.6, 0.6), kind=AGENT_PEDESTRIAN)
    ped["valid"][:3] = False
    inp = make_input(ego_states(np.zeros(t)), road, agents=[ped])
    _, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [(3, STOPPED_EGO, False)]
    assert res.value == 1.0


def test_running_into_a_slower_car_ahead_is_active_front_at_fault(road):
    # Ego at 10 m/s (bumper 8.6 + t); a car at 5 m/s centred at 20.4 + 0.5 t (rear at
    # 18.15 + 0.5 t). Overlap iff 0.5 t > 9.55 <=> t > 19.1 -> frame 20: the bumper (x = 28.6)
    # is inside the car's box (x in [28.15, 32.65]); straight ahead, moving -> active front.
    t = 25
    tt = np.arange(t)
    car = agent(t, 20.4 + 0.5 * tt, 0.0, speed=5.0)
    inp = make_input(constant_speed(t, 10.0), road, agents=[car])
    _, events, res = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [(20, ACTIVE_FRONT, True)]
    assert res.value == 0.0


# --- found by mutation testing (docs/TESTING.md) -----------------------------------------


def test_ttc_result_names_itself_and_reports_every_detail(road):
    # Moving with no track at all: TTC inf everywhere, valid, the three details exact.
    inp = make_input(constant_speed(5, 10.0), road)
    res = time_to_collision_within_bound(inp, build_context(inp))
    assert (res.name, res.value, res.valid) == ("time_to_collision_within_bound", 1.0, True)
    assert res.details == {"min_ttc": None, "first_violation_frame": None, "frames_below_bound": 0}
    below = _ttc_scene(road, 14)  # frames 12 (0.9 s) and 13 (0.8 s) are below 0.95
    res = time_to_collision_within_bound(below, build_context(below))
    assert res.details["frames_below_bound"] == 2 and res.valid is True


def test_ttc_horizon_is_exactly_three_seconds(road):
    # Ego at 10 m/s (1 m per 0.1 s step), bumper at x + 8.6; a stopped car centred at 40.35
    # (rear 38.1). Rear axle at x = 0: gap 29.5 m -> first overlap at k = 30 -> TTC 3.0 s
    # (the last step); at x = -1: gap 30.5 m -> k = 31 > 30 -> inf. At 3.0 s the two centres
    # are 40.35 - 32.6 = 7.75 m apart: the pre-filter must reach the horizon's last step.
    ego = ego_states([-1.0, 0.0], 0.0, 0.0, 10.0)
    inp = make_input(ego, road, agents=[agent(2, 40.35, 0.0)])
    ttc = time_to_collision(inp, build_context(inp))
    assert np.isinf(ttc[0]) and ttc[1] == pytest.approx(3.0)


def test_ttc_projects_the_ego_along_its_heading(road):
    # The 12-frame TTC scene rotated by 0.5 rad about the origin: the same TTCs,
    # 0.1 (21 - t) s (the ego's velocity is v (cos yaw, sin yaw)).
    t = 12
    c, s = np.cos(0.5), np.sin(0.5)
    d = np.arange(t) * 1.0
    ego = ego_states(d * c, d * s, 0.5, 10.0)
    car = agent(t, 31.35 * c, 31.35 * s, yaw=0.5)
    inp = make_input(ego, road, agents=[car])
    ttc = time_to_collision(inp, build_context(inp))
    np.testing.assert_allclose(ttc, 0.1 * (21 - np.arange(t)), atol=1e-9)


def test_a_static_object_is_projected_standing_whatever_speed_it_records(road):
    # The TTC scene with a static object (a 4.5 x 1.8 m skip) in place of the car, its track
    # carrying a bogus 3 m/s: projected as standing, so the TTCs are those of a stopped car.
    t = 12
    skip = agent(t, 31.35, 0.0, speed=3.0, kind=AGENT_STATIC)
    inp = make_input(constant_speed(t, 10.0), road, agents=[skip])
    ttc = time_to_collision(inp, build_context(inp))
    np.testing.assert_allclose(ttc, 0.1 * (21 - np.arange(t)), atol=1e-12)


def test_ttc_thresholds_are_the_ones_passed(road):
    # The 12-frame scene's least TTC is exactly 1.0 s (frame 11): above the default 0.95,
    # not above a bound of 1.0 ("exceeds", strictly).
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    inp = _ttc_scene(road, 12)
    ctx = build_context(inp)
    assert time_to_collision_within_bound(inp, ctx).value == 1.0
    strict = replace(DEFAULT_THRESHOLDS, ttc_least_min=1.0)
    res = time_to_collision_within_bound(inp, ctx, strict)
    assert res.value == 0.0 and res.details["first_violation_frame"] == 11
    # Collision thresholds reach the TTC's at-fault frames too: with stopped_speed 6 m/s the
    # 5 m/s rear-end of a stopped car is a stopped-ego contact (not at fault): no TTC of 0.
    t = 12
    rear_end = make_input(constant_speed(t, 5.0), road, agents=[agent(t, 14.1, 0.0)])
    ctx = build_context(rear_end)
    assert time_to_collision(rear_end, ctx)[7] == 0.0
    assert time_to_collision(rear_end, ctx, replace(DEFAULT_THRESHOLDS, stopped_speed=6.0))[7] > 0


def test_ttc_at_exactly_the_stopped_speed_is_infinite(road):
    # With ttc_stopped_speed = 1 m/s a bus at exactly 1 m/s counts as stopped: TTC inf. A bit
    # faster it is projected: a stopped car centred at 11.0 (rear 8.75) is 0.15 m from the
    # bumper, closed at k = 2 steps of 0.1 m -> 0.2 s.
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    th = replace(DEFAULT_THRESHOLDS, ttc_stopped_speed=1.0)
    for v, want in ((1.0, np.inf), (1.0 + 1e-9, 0.2)):
        inp = make_input(ego_states(np.zeros(1), 0.0, 0.0, v), road, agents=[agent(1, 11.0, 0.0)])
        assert time_to_collision(inp, build_context(inp), th)[0] == pytest.approx(want)
    # The bound passes its thresholds on: a bus below 20 m/s is "stopped", so the 13-frame
    # scene that fails by default (0.9 s at frame 12) has no finite TTC and passes.
    inp = _ttc_scene(road, 13)
    ctx = build_context(inp)
    assert time_to_collision_within_bound(inp, ctx).value == 0.0
    slow = replace(DEFAULT_THRESHOLDS, ttc_stopped_speed=20.0)
    assert time_to_collision_within_bound(inp, ctx, slow).value == 1.0


def test_a_track_is_not_projected_at_the_frame_it_first_touches(road):
    # A car ahead in L1 (centre x_t + 5, drifting right: y = 3.5 - 0.1 t, heading 0, 5 m/s
    # like the bus) touches the bus's left side at frame 14 (3.5 - 0.1 t - 0.9 < 1.275 <=>
    # t > 13.25): lateral, the bus within its lane, not at fault. Projected along its heading
    # it never closes: TTC inf before; from frame 14 on it is a collided track, not
    # considered (as nuPlan) -> inf at 14 too, and the metric keeps 1.
    # Relative angle at 14: atan2(2.1, 5) = 22.8 deg < 30: "ahead".
    t = 16
    tt = np.arange(t)
    car = agent(t, 5.0 + 0.5 * tt, 3.5 - 0.1 * tt, speed=5.0)
    inp = make_input(constant_speed(t, 5.0), road, agents=[car])
    ctx = build_context(inp)
    _, events, _ = _collisions(inp)
    assert [(e.frame, e.collision_type, e.at_fault) for e in events] == [
        (14, ACTIVE_LATERAL, False)
    ]
    assert np.isinf(time_to_collision(inp, ctx)).all()
    assert time_to_collision_within_bound(inp, ctx).value == 1.0


def test_ttc_catches_a_fast_crossing_car_that_is_gone_within_a_second(road):
    # A car (yaw pi/2: 1.8 m wide in x, 4.5 m long in y) crossing at 15 m/s just in front of
    # the bus: centre (10, -4 + 15 tau); the bus (10 m/s) front at 8.6 + 10 tau. At tau = 0.1
    # the bumper (9.6) is past the car's near side (9.1) and the car spans y in [-4.75,
    # -0.25], inside the bus's [-1.275, 1.275]: TTC 0.1 s. By 1 s the car is 11 m away: the
    # pre-filter must look at the closest approach (0.41 s), not only later.
    ego = ego_states([0.0, 1.0], 0.0, 0.0, 10.0)
    car = agent(2, 10.0, [-4.0, -2.5], yaw=np.pi / 2, speed=15.0)
    inp = make_input(ego, road, agents=[car])
    assert time_to_collision(inp, build_context(inp))[0] == pytest.approx(0.1)


def test_the_collision_result_names_itself_and_reports_every_detail(road):
    # The stopped-track rear-end of the first test: one at-fault vehicle collision at frame 7.
    t = 12
    inp = make_input(constant_speed(t, 5.0), road, agents=[agent(t, 14.1, 0.0, speed=0.0)])
    ctx = build_context(inp)
    res = no_ego_at_fault_collisions(inp, ctx)
    assert (res.name, res.value, res.valid) == ("no_ego_at_fault_collisions", 0.0, True)
    assert res.details == {
        "at_fault_counts": {"vehicle": 1, "vru": 0, "object": 0},
        "class_scores": {"vehicle": 0.0, "vru": 1.0, "object": 1.0},
        "num_collisions": 1,
        "num_at_fault": 1,
        "at_fault_frames": [7],
        "events": [
            {"agent": 0, "frame": 7, "kind": "vehicle", "type": STOPPED_TRACK, "at_fault": True}
        ],
    }


def test_the_collision_metric_uses_the_thresholds_it_is_given(road):
    # The same rear-end with the car rolling at 0.4 m/s: a moving track the bus runs into
    # under the default stopped_speed (0.05 m/s), a stopped one with stopped_speed 0.5.
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    t = 12
    tt = np.arange(t)
    car = agent(t, 14.1 + 0.04 * tt, 0.0, speed=0.4)
    inp = make_input(constant_speed(t, 5.0), road, agents=[car])
    ctx = build_context(inp)
    default = no_ego_at_fault_collisions(inp, ctx)
    loose = no_ego_at_fault_collisions(inp, ctx, replace(DEFAULT_THRESHOLDS, stopped_speed=0.5))
    assert default.details["events"][0]["type"] != STOPPED_TRACK
    assert loose.details["events"][0]["type"] == STOPPED_TRACK


def test_a_speed_of_exactly_the_stopped_speed_counts_as_stopped(road):
    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    stopped = DEFAULT_THRESHOLDS.stopped_speed  # "at or below": the bound itself is stopped
    # The rear-end of the first test with the car recording exactly that speed.
    t = 12
    inp = make_input(constant_speed(t, 5.0), road, agents=[agent(t, 14.1, 0.0, speed=stopped)])
    _, events, _ = _collisions(inp)
    assert [(e.collision_type, e.at_fault) for e in events] == [(STOPPED_TRACK, True)]
    # The bus hit from behind while it records exactly that speed: a stopped ego.
    tt = np.arange(t)
    ego = ego_states(np.zeros(t), 0.0, 0.0, stopped)
    inp = make_input(ego, road, agents=[agent(t, -7.4 + 0.5 * tt, 0.0, speed=5.0)])
    _, events, _ = _collisions(inp)
    assert [(e.collision_type, e.at_fault) for e in events] == [(STOPPED_EGO, False)]
