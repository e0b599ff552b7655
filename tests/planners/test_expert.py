"""The expert planner on hand-built scenes (straight and curved roads, see planner_scenes).

Closed-loop checks use a perfect tracker (the bus takes the first planned pose, speed and
acceleration each 0.1 s), so they test the planner's decisions and its consistency from call
to call; the LQR-tracked loop is exercised by the simulator's own tests.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from planner_scenes import Agent, Scene, min_clearance, rollout, stack

from dtccl import TRAJECTORY_STEPS
from dtccl.geometry import box_corners, boxes_overlap, wrap_angle
from dtccl.planners.expert import (
    ExpertConfig,
    ExpertPlanner,
    lateral_blend,
    obb_overlap,
    plan_expert,
    stop_decision,
    travel,
)
from dtccl.planners.idm import (
    IDMParams,
    IDMRollout,
    braking_profile,
    fastest_arrival_times,
    idm_acceleration,
    plan_idm_profile,
    speed_envelope,
    time_to_cover,
)
from dtccl.planners.route_frame import RouteFrame, cos_sin, uniform_interp, uniform_interp_many
from dtccl.vehicle import BUS
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN, LIGHT_YELLOW
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_STATIC

FRONT = BUS.front_offset  # rear axle to front bumper


def _plan(inputs):
    return plan_expert(inputs)


# ---------------------------------------------------------------------------------------
# Pure helpers


def test_speed_envelope_meets_every_later_limit():
    lim = np.full(200, 14.0)
    lim[120:] = 5.0
    env = speed_envelope(lim, 1.0, 1.0)
    assert np.all(env <= lim + 1e-9)
    # From each sample the bus can brake at 1 m/s^2 to meet the lower limit at 120 m.
    pos = np.arange(200.0)
    need = np.sqrt(np.maximum(25.0 + 2.0 * (120.0 - pos), 0.0))
    assert np.all(env[:120] <= need[:120] + 1e-9)
    assert env[0] == pytest.approx(14.0) and env[119] == pytest.approx(np.sqrt(27.0))


def test_idm_acceleration_free_road_and_standstill_gap():
    p = IDMParams()
    free = idm_acceleration(np.array(0.0), np.array(10.0), np.array(1e6), 0.0, False, p)
    assert free == pytest.approx(p.a_max)
    at_target = idm_acceleration(np.array(10.0), np.array(10.0), np.array(1e6), 0.0, False, p)
    assert at_target == pytest.approx(0.0, abs=1e-12)
    # Standing still exactly min_gap behind a standing leader: balanced.
    still = idm_acceleration(np.array(0.0), np.array(10.0), np.array(p.min_gap), 0.0, True, p)
    assert still == pytest.approx(0.0, abs=1e-12)
    # Far above the desired speed the free-road braking is capped at b_comf.
    fast = idm_acceleration(np.array(14.0), np.array(3.0), np.array(1e6), 0.0, False, p)
    assert fast == pytest.approx(-p.b_comf)


def test_plan_idm_profile_stops_at_a_stop_point_smoothly():
    p = IDMParams()
    stop_at = 40.0  # the front bumper must stop here
    m = 200
    shape = (1, 1, 1)  # (lead..., J, Mt)
    prof = plan_idm_profile(
        v0=np.array([8.0]),
        a0=np.array([0.0]),
        v_desired=np.full((1, m), 13.9),
        ds=1.0,
        obstacle_s=np.full(shape, stop_at + p.min_gap),
        obstacle_ahead_s=np.full(shape, 1e3),
        obstacle_v=np.zeros(shape),
        obstacle_on=np.ones(shape, dtype=bool),
        obstacle_dt=0.5,
        params=p,
        steps=150,
        dt=0.1,
        front_offset=FRONT,
    )
    front = prof.sigma[0] + FRONT
    # IDM settles within a few cm of the standstill gap (the stop buffers absorb that).
    assert stop_at - 1.0 < front[-1] <= stop_at + 0.25
    assert prof.v[0, -1] == pytest.approx(0.0, abs=1e-3)
    assert np.all(np.diff(prof.sigma[0]) >= 0.0)  # never reverses
    jerk = np.diff(prof.a[0]) / 0.1
    assert np.abs(jerk).max() <= max(p.jerk_down, p.jerk_up) + 1e-9
    assert prof.a[0].min() >= -p.decel_limit


def test_braking_profile_and_travel():
    prof = braking_profile(np.array([10.0]), np.array([0.0]), 6.0, 12.0, 40, 0.1)
    assert prof.v[0, -1] == 0.0
    assert prof.a[0].min() >= -6.0 - 1e-9
    moving = prof.v[0, 1:] > 0.0
    assert np.abs(np.diff(prof.a[0])[moving]).max() <= 1.2 + 1e-9
    dist, spd = travel(np.array(10.0), np.array(-2.0), np.array([0.0, 1.0, 5.0, 9.0]))
    np.testing.assert_allclose(dist, [0.0, 9.0, 25.0, 25.0])
    np.testing.assert_allclose(spd, [10.0, 8.0, 0.0, 0.0])


def test_time_helpers():
    t = time_to_cover(np.array([0.0, 50.0, 500.0]), np.array(0.0), 1.0, np.array(10.0))
    np.testing.assert_allclose(t, [0.0, 10.0, 55.0])
    times = fastest_arrival_times(np.array([10.0]), 1.0, np.full((1, 101), 10.0), 1.0)
    assert times[0, -1] == pytest.approx(10.0)


def test_lateral_blend_endpoints():
    sigma = np.linspace(0.0, 50.0, 501)
    d = lateral_blend(0.3, 0.05, 1.0, sigma, 30.0)
    assert d[0] == pytest.approx(0.3)
    assert np.gradient(d, sigma)[0] == pytest.approx(0.05, abs=1e-3)
    assert np.all(d[sigma >= 30.0] == pytest.approx(1.0))


def test_obb_overlap_matches_boxes_overlap():
    rng = np.random.default_rng(3)
    n = 4000
    ca = rng.uniform(-6, 6, (n, 2))
    cb = rng.uniform(-6, 6, (n, 2))
    ya, yb = rng.uniform(-np.pi, np.pi, (2, n))
    ha = rng.uniform(0.3, 6.0, (n, 2))
    hb = rng.uniform(0.3, 3.0, (n, 2))
    fast = obb_overlap(ca, ya, ha, cb, yb, hb)
    ref = boxes_overlap(
        box_corners(ca[:, 0], ca[:, 1], ya, 2 * ha[:, 0], 2 * ha[:, 1]),
        box_corners(cb[:, 0], cb[:, 1], yb, 2 * hb[:, 0], 2 * hb[:, 1]),
    )
    assert 0.1 < ref.mean() < 0.9
    np.testing.assert_array_equal(fast, ref)


def test_stop_decision_by_light_and_distance():
    states = np.array(
        [LIGHT_RED, LIGHT_RED, LIGHT_YELLOW, LIGHT_YELLOW, LIGHT_GREEN, LIGHT_UNKNOWN]
    )
    dist = np.array([30.0, 3.0, 30.0, 5.0, 30.0, 30.0])
    stop = stop_decision(dist, np.full(6, 10.0), states, 3.0, 4.5)
    # Red far: stop; red too close to stop at 4.5 m/s^2: go; yellow: stop only with room.
    np.testing.assert_array_equal(stop, [True, False, True, False, False, False])


def test_route_frame_padding_projection_and_round_trip():
    sc = Scene(radius=40.0, ref_pad=7)
    other = Scene(ref_pad=0, length=200.0)
    inp = stack([sc, other])
    frame = RouteFrame.from_arrays(
        inp.ref_xy,
        inp.ref_yaw,
        inp.ref_s,
        inp.ref_speed_limit,
        inp.ref_left_clearance,
        inp.ref_right_clearance,
        inp.ref_valid,
        inp.ego,
    )
    assert np.all(np.diff(frame.s, axis=1) > 0)
    s = np.array([[10.0, 35.0, 61.3], [5.0, 80.0, 150.0]])
    d = np.array([[1.0, -0.5, 0.8], [0.0, 2.0, -1.0]])
    xy, _ = frame.to_xy(s, d)
    s_back, d_back = frame.project(xy, s + 0.7, iterations=4)
    np.testing.assert_allclose(s_back, s, atol=0.05)
    np.testing.assert_allclose(d_back, d, atol=0.05)
    lim = frame.sample(np.array([[1e4], [1e4]]), "speed_limit")  # past the end: held
    np.testing.assert_allclose(lim, 13.9)
    vals = uniform_interp(np.arange(10.0)[None], 1.0, np.array([[2.5, 12.0]]))
    np.testing.assert_allclose(vals, [[2.5, 12.0]])


# ---------------------------------------------------------------------------------------
# The planner


def test_output_shape_finite_and_interface():
    planner = ExpertPlanner()
    assert planner.name == "expert" and not planner.may_see_future
    inp = stack([Scene(ego_v=5.0), Scene(ego_v=0.0, agents=[Agent(20.0, 0.0)])])
    traj = planner.compute_trajectories(inp)
    assert traj.shape == (2, TRAJECTORY_STEPS, 3)
    assert np.all(np.isfinite(traj))
    one = planner.compute_trajectory(stack([Scene(ego_v=3.0)]))
    assert one.shape == (TRAJECTORY_STEPS, 3)
    with pytest.raises(PermissionError):
        planner.compute_trajectories(replace(inp, future=object()))


def test_trajectory_starts_at_the_ego_and_is_continuous():
    sc = Scene(ego_x=3.0, ego_y=0.6, ego_yaw=0.04, ego_v=9.0, ego_a=0.4)
    plan = _plan(stack([sc]))
    first = plan.poses[0, 0]
    step = np.hypot(first[0] - sc.ego_x, first[1] - sc.ego_y)
    assert step == pytest.approx(0.1 * sc.ego_v, abs=0.05)
    assert abs(wrap_angle(first[2] - sc.ego_yaw)) < 0.02
    gaps = np.linalg.norm(np.diff(plan.poses[0, :, :2], axis=0), axis=1)
    assert gaps.max() < 0.1 * 14.0 + 1e-6
    assert plan.speed[0, 0] == sc.ego_v and plan.accel[0, 0] == sc.ego_a
    assert np.abs(np.diff(plan.accel[0, :41]) / 0.1).max() <= 2.5 + 1e-6


def test_free_road_accelerates_toward_the_limit_and_never_exceeds_it():
    run = rollout(Scene(ego_v=2.0), 200, _plan)
    v = run.ego[:, 3]
    assert np.all(np.diff(v) >= -1e-9)
    assert v.max() <= 13.9 + 1e-9
    assert v[-1] > 0.95 * 13.9
    assert all(p.speed.max() <= 13.9 + 1e-9 for p in run.plans)
    assert np.abs(run.ego[:, 1]).max() < 1e-6  # stays on the centerline


def test_stops_at_least_two_metres_behind_a_stopped_car():
    car = Agent(x=40.0, y=0.0)  # rear at 37.75 m
    plan = _plan(stack([Scene(ego_v=8.0, agents=[car])]))
    assert plan.poses[0, -1, 0] + FRONT <= 37.75 - 2.0
    run = rollout(Scene(ego_v=8.0, agents=[car]), 150, _plan)
    front = run.ego[:, 0] + FRONT
    assert front.max() <= 37.75 - 2.0
    assert run.ego[-1, 3] < 0.05
    assert min_clearance(run) >= 2.0


def test_follows_a_slow_lead_at_its_speed():
    run = rollout(Scene(ego_v=10.0, agents=[Agent(x=40.0, y=0.0, speed=5.0)]), 200, _plan)
    assert run.ego[-1, 3] == pytest.approx(5.0, abs=0.5)
    assert min_clearance(run) > 4.0


def test_red_light_stops_before_the_line_green_passes():
    red = rollout(Scene(ego_v=8.0, stops=[(30.0, LIGHT_RED)]), 120, _plan)
    front = red.ego[:, 0] + FRONT
    assert front.max() <= 30.0
    assert front[-1] > 28.0 and red.ego[-1, 3] < 0.05
    assert all(p.stop_light[0] for p in red.plans)
    green = rollout(Scene(ego_v=8.0, stops=[(30.0, LIGHT_GREEN)]), 80, _plan)
    assert green.ego[-1, 0] + FRONT > 60.0
    assert green.ego[:, 3].min() >= 8.0 - 1e-9


def test_yellow_stops_with_room_goes_without():
    far = rollout(Scene(ego_v=8.0, stops=[(40.0, LIGHT_YELLOW)]), 120, _plan)
    assert far.ego[:, 0].max() + FRONT <= 40.0
    close = rollout(Scene(ego_v=12.0, stops=[(20.0, LIGHT_YELLOW)]), 40, _plan)
    assert close.ego[-1, 0] + FRONT > 30.0
    assert close.ego[:, 4].min() > -1.0


def test_pedestrian_on_the_crosswalk_makes_the_bus_stop_before_it():
    ped = Agent(x=42.0, y=1.0, yaw=np.pi / 2, speed=0.0, length=0.6, width=0.6)
    ped.kind = AGENT_PEDESTRIAN
    run = rollout(Scene(ego_v=10.0, crosswalks=[(40.0, 44.0)], agents=[ped]), 120, _plan)
    front = run.ego[:, 0] + FRONT
    assert front.max() <= 40.0
    assert run.ego[-1, 3] < 0.05
    assert all(p.stop_crosswalk[0] for p in run.plans)
    # Nobody on it: the bus drives through.
    free = rollout(Scene(ego_v=10.0, crosswalks=[(40.0, 44.0)]), 60, _plan)
    assert free.ego[-1, 0] > 50.0


def _obstacle_half_in_lane() -> Agent:
    # A 2 m wide van spanning y = -2.85 .. -0.85: about half of it in the 3.5 m lane.
    return Agent(x=40.0, y=-1.85, length=5.0, width=2.0, kind=AGENT_STATIC)


def test_passes_a_static_obstacle_with_clearance_when_there_is_room():
    sc = Scene(ego_v=8.0, left=1.75 + 3.5 + 0.5, agents=[_obstacle_half_in_lane()])
    run = rollout(sc, 120, _plan)
    assert run.ego[-1, 0] > 100.0  # passed it without stopping
    assert run.ego[:, 3].min() > 7.0
    assert min_clearance(run) >= 0.5
    assert any(p.offset[0] == 1.0 for p in run.plans)
    assert abs(run.ego[-1, 1]) < 0.1  # back on the centerline afterwards


def test_does_not_pass_when_a_guardrail_leaves_no_room():
    sc = Scene(ego_v=8.0, left=2.6, agents=[_obstacle_half_in_lane()])
    run = rollout(sc, 120, _plan)
    assert run.ego[-1, 3] < 0.05
    assert run.ego[:, 0].max() + FRONT <= 37.5 - 2.0
    assert all(p.offset[0] == 0.0 for p in run.plans)
    # The corners never get within the margin of the guardrail (left clearance 2.6 m).
    assert run.ego[:, 1].max() + 0.5 * BUS.width <= 2.6 - 0.4 + 1e-6


def test_slows_for_a_curve_and_for_a_lower_limit_ahead():
    curve = rollout(Scene(ego_x=-60.0, ego_v=12.0, radius=30.0, s_start=-100.0), 110, _plan)
    in_curve = (curve.ego[:, 1] > 1.0) & (curve.ego[:, 1] < 29.0)
    assert in_curve.sum() > 20
    assert (curve.ego[in_curve, 3] ** 2 / 30.0).max() <= 1.8  # ~1.5 m/s^2 target
    drop = rollout(Scene(ego_v=13.9, limit_profile=(80.0, 8.3)), 100, _plan)
    past = drop.ego[:, 0] + BUS.center_offset >= 80.0
    assert drop.ego[past, 3].max() <= 8.3 + 0.25


def test_unprotected_left_yields_to_oncoming_then_goes():
    def left_turn(car_x: float) -> Scene:
        car = Agent(x=car_x, y=3.5, yaw=np.pi, speed=10.0)
        return Scene(ego_x=-40.0, ego_v=6.0, radius=20.0, s_start=-80.0, left=5.75, agents=[car])

    near = rollout(left_turn(60.0), 150, _plan)
    assert any(p.yielding[0].any() for p in near.plans)
    assert min_clearance(near) > 0.5
    assert near.ego[-1, 1] > 5.0  # turned after the car had passed
    assert near.ego[:, 4].min() > -3.0
    far = rollout(left_turn(160.0), 120, _plan)
    assert not any(p.yielding[0].any() for p in far.plans)
    assert far.ego[-1, 1] > 12.0  # went first, through the conflict zone (y ~ 3.5)


def test_batched_equals_one_at_a_time():
    scenes = [
        Scene(ego_v=5.0),
        Scene(ego_v=8.0, agents=[Agent(x=40.0, y=0.0)]),
        Scene(ego_v=8.0, stops=[(30.0, LIGHT_RED)], ref_pad=13),
        Scene(ego_v=8.0, stops=[(30.0, LIGHT_GREEN), (90.0, LIGHT_RED)]),
        Scene(
            ego_v=10.0,
            crosswalks=[(40.0, 44.0)],
            agents=[Agent(42.0, 1.0, np.pi / 2, 0.0, 0.6, 0.6, AGENT_PEDESTRIAN)],
        ),
        Scene(ego_v=8.0, left=5.75, agents=[_obstacle_half_in_lane(), Agent(-30.0, 0.0, 0, 9)]),
        Scene(ego_x=-60.0, ego_v=12.0, radius=30.0, s_start=-100.0, length=300.0),
        Scene(
            ego_x=-40.0,
            ego_v=6.0,
            radius=20.0,
            s_start=-80.0,
            left=5.75,
            agents=[Agent(60.0, 3.5, np.pi, 10.0), Agent(10.0, -9.0, np.pi / 2, 1.2)],
        ),
    ]
    batch = _plan(stack(scenes))
    for i, sc in enumerate(scenes):
        single = _plan(stack([sc]))
        np.testing.assert_allclose(batch.poses[i], single.poses[0], atol=1e-9, err_msg=f"#{i}")
        np.testing.assert_allclose(batch.scores[i], single.scores[0], atol=1e-9)
        assert batch.chosen[i] == single.chosen[0]


def test_planning_is_deterministic():
    sc = Scene(ego_v=8.0, left=5.75, agents=[_obstacle_half_in_lane(), Agent(70.0, 3.5, np.pi, 9)])
    a = _plan(stack([sc] * 3))
    b = _plan(stack([sc] * 3))
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.poses[0], a.poses[2])


def test_config_validates_itself():
    with pytest.raises(ValueError, match="speed_fractions"):
        ExpertConfig(speed_fractions=())
    with pytest.raises(ValueError, match="blend_min"):
        ExpertConfig(blend_min=50.0, blend_max=40.0)
    with pytest.raises(ValueError, match="b_comf"):
        IDMParams(b_comf=0.0)
    assert ExpertConfig().num_proposals == 18


def test_b1_and_b256_on_random_crowded_scenes():
    """256 random scenes of 32 agents each (any kind, heading and speed, 0-13 m/s ego), a red
    light at 60 m and a crosswalk at 90 m: the batch of 256 plans each scene exactly as it is
    planned alone (B = 1: the batched kernels pad and group, the single call does not), the
    public ``compute_trajectories`` returns those poses, every plan is finite and moves
    forward, and every bus stops for the red light with its front bumper short of the line.
    (Speed is measured by ``dtccl bench sim``, not here.)"""
    rng = np.random.default_rng(0)
    scenes = []
    for _ in range(256):
        agents = [
            Agent(
                x=float(rng.uniform(-30, 150)),
                y=float(rng.uniform(-8, 8)),
                yaw=float(rng.uniform(-np.pi, np.pi)),
                speed=float(rng.uniform(0, 10)),
                kind=int(rng.integers(0, 4)),
            )
            for _ in range(32)
        ]
        scenes.append(
            Scene(
                ego_v=float(rng.uniform(0, 13)),
                agents=agents,
                stops=[(60.0, LIGHT_RED)],
                crosswalks=[(90.0, 94.0)],
            )
        )
    inputs = stack(scenes)
    batch = _plan(inputs)
    assert batch.poses.shape == (256, TRAJECTORY_STEPS, 3) and np.isfinite(batch.poses).all()
    np.testing.assert_array_equal(ExpertPlanner().compute_trajectories(inputs), batch.poses)
    for i in (0, 1, 127, 255):
        single = _plan(stack([scenes[i]]))
        np.testing.assert_allclose(batch.poses[i], single.poses[0], atol=1e-9, err_msg=f"#{i}")
        np.testing.assert_allclose(batch.speed[i], single.speed[0], atol=1e-9)
        assert batch.chosen[i] == single.chosen[0]
    assert (batch.speed >= 0).all() and np.isfinite(batch.accel).all()
    # The ego starts at x = 0 heading east on the straight road: x never decreases.
    assert (np.diff(batch.poses[:, :, 0], axis=1) >= -1e-9).all()
    assert batch.stop_light.all()  # the red light is a stop for every scene
    front = batch.poses[:, :, 0] + FRONT * np.cos(batch.poses[:, :, 2])
    assert front.max() < 60.0  # no bumper past the red light's line in the 8 s plan


def test_closed_loop_through_the_simulator_and_the_metrics(tiny_scenario, tiny_map):
    """LQR tracker + kinematic bicycle on the tiny map: follow the lead car, wait at the
    crosswalk for the pedestrian, never reach the red line; scored with the metrics."""
    from dtccl.metrics.inputs import MetricInput
    from dtccl.metrics.score import evaluate_run
    from dtccl.sim.simulator import Simulator

    sc = tiny_scenario
    result = Simulator().rollout(ExpertPlanner(), [sc], reactive=True)
    ego = result.ego[0]
    assert np.all(np.isfinite(ego))
    front = ego[:, 0] + FRONT * np.cos(ego[:, 2])
    assert front.max() <= 120.0  # never near the red line (the lead car stops before it)
    # Waited before the crosswalk (x = 60 m) while the pedestrian crossed, then went on.
    stopped = ego[:, 3] < 0.1
    assert stopped.any() and front[stopped].max() <= 60.0
    assert front[-1] > 64.0
    a = sc.agents.num_agents
    score = evaluate_run(
        MetricInput.from_scenario(
            sc,
            tiny_map,
            ego,
            agent_xy=result.agent_xy[0, :a],
            agent_yaw=result.agent_yaw[0, :a],
            agent_speed=result.agent_speed[0, :a],
            agent_valid=result.agent_valid[0, :a],
        )
    )
    values = {name: r.value for name, r in score.results.items()}
    assert values["no_ego_at_fault_collisions"] == 1.0
    assert values["drivable_area_compliance"] == 1.0
    assert values["speed_limit_compliance"] == 1.0


def test_bus_before_the_start_of_the_cropped_reference():
    plan = _plan(stack([Scene(ego_x=-15.0, ego_v=8.0, s_start=0.0)]))
    assert plan.s0[0] == pytest.approx(-15.0)
    assert plan.d0[0] == pytest.approx(0.0, abs=1e-9)
    assert np.abs(plan.poses[0, :, 1]).max() < 1e-6


def test_idm_rollout_in_parts_equals_one_run():
    """Simulating every row a while, then continuing a few (as the expert does with the
    proposal it picks after scoring) gives exactly the profile of one full run."""
    rng = np.random.default_rng(7)
    p = IDMParams()
    g, f, j, mt, m = 4, 3, 5, 21, 120
    v0 = rng.uniform(0.0, 12.0, (g, f))
    a0 = rng.uniform(-1.0, 1.0, (g, f))
    v_des = rng.uniform(3.0, 14.0, (g, f, m))
    shape = (g, 1, j, mt)  # obstacles shared by the f rows of a group
    o_s = rng.uniform(5.0, 80.0, shape)
    o_ahead = o_s + rng.uniform(-10.0, 10.0, shape)
    o_v = rng.uniform(0.0, 8.0, shape)
    o_on = rng.uniform(size=shape) < 0.4
    o_on[1] = False  # a group without any obstacle
    stretch = rng.uniform(0.9, 1.1, (g, 1, m))
    args = (v0, a0, v_des, 1.0, o_s, o_ahead, o_v, o_on, 0.5, p, 80, 0.1, FRONT, stretch)
    full = plan_idm_profile(*args)
    run = IDMRollout(*args)
    run.advance(40)
    part = run.profile()
    np.testing.assert_array_equal(part.sigma, full.sigma[..., :41])
    rows = np.array([0, 4, 11])  # flat (group, row) indices
    rest = run.subset(rows)
    rest.advance(40)
    tail = rest.profile()
    for name in ("sigma", "v", "a", "gap", "closing"):
        np.testing.assert_array_equal(
            getattr(tail, name), getattr(full, name).reshape(g * f, -1)[rows], err_msg=name
        )


def test_route_frame_locate_on_a_non_uniform_reference():
    """The segment index is guessed from the spacing; where the reference is not uniformly
    sampled the answer must still be the searched one."""
    rng = np.random.default_rng(5)
    sc = Scene(ref_pad=5)
    inp = stack([sc, Scene()])
    s = np.array(inp.ref_s, dtype=np.float64)
    s[0, 50:120] += np.cumsum(rng.uniform(0.0, 0.6, 70))  # uneven samples in row 0
    s[0, 120:] += s[0, 119] - inp.ref_s[0, 119]
    frame = RouteFrame.from_arrays(
        np.stack([s, np.zeros_like(s)], -1),
        inp.ref_yaw,
        s,
        inp.ref_speed_limit,
        inp.ref_left_clearance,
        inp.ref_right_clearance,
        inp.ref_valid,
        inp.ego,
    )
    q = rng.uniform(frame.s[:, :1] - 20.0, frame.s[:, -1:] + 20.0, (2, 500))
    g, frac = frame.locate(q)
    n = frame.s.shape[1]
    for r in range(2):
        want = np.clip(np.searchsorted(frame.s[r], q[r], side="right") - 1, 0, n - 2)
        np.testing.assert_array_equal(g[r] - r * n, want)
    lo = frame.s.reshape(-1)[g]
    np.testing.assert_allclose(lo + frac * (frame.s.reshape(-1)[g + 1] - lo), q, atol=1e-9)
    # The coarse nearest-sample search keeps to its window.
    pts = np.stack([q[:, :40], rng.uniform(-5.0, 5.0, (2, 40))], -1)
    s_min, s_max = np.array([0.0, 10.0]), np.array([150.0, 90.0])
    near = frame.nearest_s(pts, s_min, s_max, stride=3)
    grid = frame.s[:, ::3]
    for r in range(2):
        ok = (grid[r] >= s_min[r]) & (grid[r] <= s_max[r])
        dist = np.abs(pts[r, :, None, 0] - frame.xy[r, ::3, 0][None]) ** 2 + pts[r, :, None, 1] ** 2
        want = grid[r][np.argmin(np.where(ok, dist, np.inf), -1)]
        np.testing.assert_array_equal(near[r], want)


def test_idm_rollout_speed_fractions_equal_multiplied_out():
    """``v_scale`` (one envelope per group, a speed fraction per row) gives exactly the
    profile of the desired speeds multiplied out, also when continued after ``subset``."""
    rng = np.random.default_rng(11)
    p = IDMParams()
    g, f, j, mt, m = 5, 4, 3, 21, 150
    v0 = rng.uniform(0.0, 12.0, (g, 1))
    a0 = rng.uniform(-1.0, 1.0, (g, 1))
    env = rng.uniform(3.0, 14.0, (g, 1, m))
    fr = np.array([0.25, 0.5, 0.75, 1.0])
    shape = (g, 1, j, mt)
    o_s = rng.uniform(5.0, 80.0, shape)
    o_ahead = o_s + rng.uniform(-10.0, 10.0, shape)
    o_v = rng.uniform(0.0, 8.0, shape)
    o_on = rng.uniform(size=shape) < 0.5
    stretch = rng.uniform(0.9, 1.1, (g, 1, m))
    common = (1.0, o_s, o_ahead, o_v, o_on, 0.5, p, 80, 0.1, FRONT, stretch)
    lead = (g, f)
    v0b, a0b = np.broadcast_to(v0, lead), np.broadcast_to(a0, lead)
    plain = IDMRollout(v0b, a0b, fr[None, :, None] * env, *common)
    scaled = IDMRollout(v0b, a0b, env, *common, v_scale=fr[None, :], record_gaps=False)
    for run in (plain, scaled):
        run.advance(40)
    np.testing.assert_array_equal(scaled.profile().sigma, plain.profile().sigma)
    assert scaled.profile().gap is None
    rows = np.array([1, 6, 19])
    tails = [run.subset(rows) for run in (plain, scaled)]
    for run in tails:
        run.advance(40)
    for name in ("sigma", "v", "a"):
        np.testing.assert_array_equal(
            getattr(tails[1].profile(), name), getattr(tails[0].profile(), name), err_msg=name
        )


def test_fast_helpers_match_numpy():
    rng = np.random.default_rng(3)
    angle = rng.uniform(-40.0, 40.0, 10000)
    c, s = cos_sin(angle)
    assert np.abs(c - np.cos(angle)).max() < 2e-7
    assert np.abs(s - np.sin(angle)).max() < 2e-7
    values = rng.normal(size=(3, 4, 50))
    sigma = rng.uniform(-2.0, 60.0, (3, 4, 30))
    many = uniform_interp_many((values, 2.0 * values), 1.0, sigma)
    np.testing.assert_array_equal(many[0], uniform_interp(values, 1.0, sigma))
    np.testing.assert_array_equal(many[1], uniform_interp(2.0 * values, 1.0, sigma))


def test_route_frame_cache_notices_changed_references():
    """The expert keeps the cleaned route frame of a batch between calls: a reference
    changed since (even in place, the same array) must be planned on afresh."""
    import dtccl.planners.expert as expert

    inp = stack([Scene(ego_v=8.0), Scene(ego_v=8.0, radius=30.0)])
    inp = replace(inp, ref_xy=np.array(inp.ref_xy, copy=True))
    first = _plan(inp).poses
    np.testing.assert_array_equal(_plan(inp).poses, first)  # from the cache
    inp.ref_xy[..., 1] += 0.5  # in place: the cached frame is stale now
    got = _plan(inp).poses
    expert.clear_frame_cache()
    np.testing.assert_array_equal(got, _plan(inp).poses)  # as built afresh
    assert np.abs(got - first).max() > 0.1
