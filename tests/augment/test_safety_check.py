"""The safety checker on hand-built cases: a standing car ahead, leaving the road, a jerk.

Scenes come from the tiny scenario of tests/conftest.py: an eastbound road along y = 0, the
route reference s = x with 2 m of clearance on the left (a kerb) and 3 m on the right; the
bus at rear-axle x = 5 + 8 t heading east at 8 m/s. Agents are replaced by hand.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.sim.planner_interface import TRAJECTORY_TIMES
from dtccl.sim.simulator import Simulator
from dtccl.vehicle import BUS
from dtccl.world.scenes.types import AGENT_VEHICLE, AgentTracks
from services.augment.safety_check import (
    CHECK_ACCEL,
    CHECK_COLLISION,
    CHECK_DRIVABLE,
    CHECK_JERK,
    CHECK_YAW_RATE,
    AgentFutures,
    SafetyCheckConfig,
    check_names,
    check_trajectories,
)

CFG = SafetyCheckConfig()


def scene_with(tiny_scenario, agent=None):
    """The tiny scene with at most one agent ``(x, y, yaw, speed)`` moving at constant
    velocity over every frame; returns ``(inputs, futures)`` at "now"."""
    t = tiny_scenario.num_frames
    times = DT * (np.arange(t) - tiny_scenario.history_steps)
    if agent is None:
        tracks = AgentTracks(
            ids=("a",),
            kind=np.array([AGENT_VEHICLE]),
            size=np.array([[4.6, 1.9]]),
            xy=np.zeros((1, t, 2)),
            yaw=np.zeros((1, t)),
            speed=np.zeros((1, t)),
            valid=np.zeros((1, t), dtype=bool),
        )
    else:
        x, y, yaw, v = agent
        xy = np.stack([x + v * np.cos(yaw) * times, y + v * np.sin(yaw) * times], -1)[None]
        tracks = AgentTracks(
            ids=("a",),
            kind=np.array([AGENT_VEHICLE]),
            size=np.array([[4.6, 1.9]]),
            xy=xy,
            yaw=np.full((1, t), yaw),
            speed=np.full((1, t), v),
            valid=np.ones((1, t), dtype=bool),
        )
    be = tiny_scenario.behavior
    sc = replace(
        tiny_scenario,
        agents=tracks,
        behavior=replace(
            be,
            path_xy=be.path_xy[:1],
            path_len=np.zeros(1, dtype=be.path_len.dtype),
            desired_speed=be.desired_speed[:1],
            reactive=np.zeros(1, dtype=bool),
            stop_s=be.stop_s[:1],
            stop_light=be.stop_light[:1],
            yield_s=be.yield_s[:1],
        ),
    )
    sim = Simulator()
    state = sim.reset([sc])
    return sim.planner_input(state), AgentFutures.from_batch(state.batch, state.frame, CFG.steps)


def plan_from_accel(inputs, accel, lateral_rate=0.0):
    """``(1, 80, 3)`` straight east from the ego with acceleration profile ``accel (80,)``
    (speed floored at 0), drifting north at ``lateral_rate`` m/s."""
    v = np.maximum(inputs.ego[0, 3] + np.cumsum(accel) * DT, 0.0)
    x = inputs.ego[0, 0] + np.cumsum(v) * DT
    y = inputs.ego[0, 1] + lateral_rate * TRAJECTORY_TIMES
    yaw = np.full(TRAJECTORY_STEPS, np.arctan2(lateral_rate, max(v[0], 1e-6)))
    return np.stack([x, y, yaw], -1)[None]


def bits(inputs, futures, plan) -> int:
    return int(check_trajectories(inputs, plan, futures, CFG).failed[0])


def test_a_standing_car_ahead_is_a_collision_unless_the_bus_stops(tiny_scenario) -> None:
    front = tiny_scenario.ego_log[tiny_scenario.history_steps, 0] + BUS.front_offset
    inputs, futures = scene_with(tiny_scenario, (front + 14.0, 0.0, 0.0, 0.0))
    cruise = plan_from_accel(inputs, np.zeros(TRAJECTORY_STEPS))
    report = check_trajectories(inputs, cruise, futures, CFG)
    assert report.failed[0] == CHECK_COLLISION
    assert report.names(0) == ("collision",)
    # 14 m less half the car's 4.6 m at 8 m/s: the front meets its rear after ~1.46 s.
    assert 13 <= report.collision_step[0] <= 16 and report.collision_agent[0] == 0
    # Braking at 3 m/s² stops in 10.7 m, short of its rear 11.7 m ahead.
    brake = plan_from_accel(inputs, np.full(TRAJECTORY_STEPS, -3.0))
    assert bits(inputs, futures, brake) == 0


def test_a_car_behind_is_not_the_bus_s_collision(tiny_scenario) -> None:
    # A faster car 20 m behind the rear axle runs into the standing bus: not avoidable ahead.
    rear = tiny_scenario.ego_log[tiny_scenario.history_steps, 0] - BUS.rear_overhang
    inputs, futures = scene_with(tiny_scenario, (rear - 8.0, 0.0, 0.0, 10.0))
    stand = plan_from_accel(inputs, np.full(TRAJECTORY_STEPS, -4.0))
    assert not bits(inputs, futures, stand) & CHECK_COLLISION


def test_leaving_the_road_fails_the_drivable_check(tiny_scenario) -> None:
    inputs, futures = scene_with(tiny_scenario)
    straight = plan_from_accel(inputs, np.zeros(TRAJECTORY_STEPS))
    assert bits(inputs, futures, straight) == 0
    # Drifting north at 1 m/s: the left wheels cross the kerb (2 m from the centre line)
    # within the 3 s horizon.
    drift = plan_from_accel(inputs, np.zeros(TRAJECTORY_STEPS), lateral_rate=1.0)
    assert bits(inputs, futures, drift) == CHECK_DRIVABLE


def test_a_jump_to_full_braking_is_too_much_jerk_the_expert_s_stop_is_not(tiny_scenario) -> None:
    inputs, futures = scene_with(tiny_scenario)
    t = TRAJECTORY_TIMES
    # Accelerating at 1.5 m/s², then full braking from one frame to the next.
    jump = plan_from_accel(inputs, np.where(t < 1.0, 1.5, -6.0))
    report = check_trajectories(inputs, jump, futures, CFG)
    assert report.names(0) == ("jerk",), report.row(0)
    assert report.max_jerk[0] > CFG.max_jerk
    # The expert's emergency stop: braking ramps in at 12 m/s² to -6 m/s² and ends at a stand.
    ramp = plan_from_accel(inputs, -np.clip((t - 1.0) * 12.0, 0.0, 6.0))
    assert bits(inputs, futures, ramp) == 0


def test_acceleration_and_yaw_rate_beyond_a_bus(tiny_scenario) -> None:
    inputs, futures = scene_with(tiny_scenario)
    # 3 m/s² is beyond a loaded bus (max_accel 1.6 m/s² plus the 0.4 margin).
    assert bits(inputs, futures, plan_from_accel(inputs, np.full(TRAJECTORY_STEPS, 3.0))) & (
        CHECK_ACCEL
    )
    # Spinning at 1.5 rad/s on the spot (in place: the poses do not move).
    spin = np.repeat(inputs.ego[:, None, :3], TRAJECTORY_STEPS, 1).copy()
    spin[0, :, 2] = 1.5 * TRAJECTORY_TIMES
    assert bits(inputs, futures, spin) & CHECK_YAW_RATE


def test_checks_are_batched_and_named(tiny_scenario) -> None:
    front = tiny_scenario.ego_log[tiny_scenario.history_steps, 0] + BUS.front_offset
    one, futures = scene_with(tiny_scenario, (front + 14.0, 0.0, 0.0, 0.0))
    two = replace(
        one,
        **{
            name: np.concatenate([getattr(one, name)] * 2)
            for name in (
                "ego",
                "ego_history",
                "agent_xy",
                "agent_yaw",
                "agent_speed",
                "agent_valid",
                "agent_size",
                "agent_kind",
                "agent_history_xy",
                "agent_history_yaw",
                "agent_history_valid",
                "ref_xy",
                "ref_yaw",
                "ref_s",
                "ref_speed_limit",
                "ref_left_clearance",
                "ref_right_clearance",
                "ref_valid",
                "ref_guardrail_left",
                "ref_guardrail_right",
                "stop_s",
                "stop_state",
                "crosswalk_s",
                "bus_stop_s",
            )
        },
        scenario_ids=("a", "b"),
    )
    fut2 = AgentFutures(
        *(np.concatenate([getattr(futures, n)] * 2) for n in ("xy", "yaw", "valid", "size", "kind"))
    )
    plans = np.concatenate(
        [
            plan_from_accel(one, np.zeros(TRAJECTORY_STEPS), lateral_rate=0.5),
            plan_from_accel(one, np.full(TRAJECTORY_STEPS, -3.0)),
        ]
    )
    report = check_trajectories(two, plans, fut2, CFG)
    assert report.names(0) == ("collision", "drivable") and report.names(1) == ()
    assert report.passed.tolist() == [False, True]
    assert check_names(CHECK_COLLISION | CHECK_JERK) == ("collision", "jerk")


def test_the_expert_s_own_plans_pass_the_dynamic_limits(fleet_clips) -> None:
    """The limits are the bus's, not comfort: the labels the expert gives must fit them."""
    from dtccl.clips.record import STATUS_CRUISE
    from services.augment.safety_check import dynamics

    for record in fleet_clips[1]:
        frames = [
            f
            for f in range(record.num_frames)
            if record.status[f] == STATUS_CRUISE and np.all(np.isfinite(record.human_plans[f]))
        ]
        sim = Simulator()
        for f in frames[::3]:
            inputs = sim.planner_input(sim.reset([record.scenario], start_frame=f))
            dyn = dynamics(inputs, record.human_plans[f][None], CFG)
            assert dyn["max_jerk"][0] <= CFG.max_jerk, (record.metadata.clip_id, f, dyn)
            assert dyn["max_yaw_rate"][0] <= CFG.max_yaw_rate
            assert BUS.max_accel + CFG.accel_margin >= dyn["max_accel"][0]
            assert dyn["min_accel"][0] >= -(BUS.max_decel + CFG.decel_margin)


@pytest.mark.parametrize(
    ("field", "value"),
    [("horizon_s", 0.0), ("max_jerk", -1.0), ("smoothing_window", 4), ("horizon_s", 9.0)],
)
def test_the_config_checks_itself(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        SafetyCheckConfig(**{field: value})
