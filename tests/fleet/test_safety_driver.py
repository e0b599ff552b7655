"""The safety driver's triggers on hand-made situations, and its take-over / hand-back logic.

Inputs come from the tiny scenario of tests/conftest.py (an eastbound road along y = 0, the
route reference s = x, left clearance 2 m, right 3 m with a guardrail at 2.2 m for x in 40..80)
with the bus and one agent placed by hand.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dtccl import TRAJECTORY_STEPS
from dtccl.clips.record import (
    STATUS_CRUISE,
    STATUS_OFF,
    TRIGGER_CLEARANCE,
    TRIGGER_NONE,
    TRIGGER_RED_LIGHT,
    TRIGGER_STALL,
    TRIGGER_TTC,
)
from dtccl.fleet.safety_driver import (
    DriverState,
    SafetyDriverConfig,
    advance,
    assess,
    draw_discretionary,
)
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import TRAJECTORY_TIMES, PlannerInput
from dtccl.sim.simulator import Simulator
from dtccl.vehicle import BUS
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_VEHICLE

CFG = SafetyDriverConfig()


@pytest.fixture(scope="module")
def base(tiny_scenario) -> PlannerInput:
    sim = Simulator()
    return sim.planner_input(sim.reset([tiny_scenario]))


def scene(
    base: PlannerInput,
    *,
    x: float = 20.0,
    v: float = 8.0,
    agent: tuple[float, float, float, float] | None = None,
    kind: int = AGENT_VEHICLE,
    size: tuple[float, float] = (4.6, 1.9),
    light: int = LIGHT_GREEN,
) -> PlannerInput:
    """The bus at rear-axle ``x`` (y = 0, heading east) at ``v``; at most one agent
    ``(x, y, yaw, speed)``, standing there for its whole 2 s history; the stop line at
    x = 120 in state ``light``."""
    ego = np.array([[x, 0.0, 0.0, v, 0.0, 0.0]])
    hist = np.repeat(ego[:, None], base.ego_history.shape[1], 1)
    a, h = base.agent_xy.shape[1], base.agent_history_xy.shape[2]
    valid = np.zeros((1, a), dtype=bool)
    axy, ayaw, aspd = np.zeros((1, a, 2)), np.zeros((1, a)), np.zeros((1, a))
    akind = base.agent_kind.copy()
    asize = base.agent_size.copy()
    if agent is not None:
        axy[0, 0], ayaw[0, 0], aspd[0, 0] = agent[:2], agent[2], agent[3]
        valid[0, 0], akind[0, 0], asize[0, 0] = True, kind, size
    return replace(
        base,
        ego=ego,
        ego_history=hist,
        agent_xy=axy,
        agent_yaw=ayaw,
        agent_speed=aspd,
        agent_valid=valid,
        agent_kind=akind,
        agent_size=asize,
        agent_history_xy=np.repeat(axy[:, :, None], h, 2),
        agent_history_yaw=np.repeat(ayaw[:, :, None], h, 2),
        agent_history_valid=np.repeat(valid[:, :, None], h, 2),
        stop_state=np.full_like(base.stop_state, light),
    )


def straight_plan(inp: PlannerInput, speed: float, lateral_rate: float = 0.0) -> np.ndarray:
    """``(1, 80, 3)``: east at ``speed``, drifting north at ``lateral_rate`` m/s."""
    x0, y0 = inp.ego[0, 0], inp.ego[0, 1]
    heading = np.arctan2(lateral_rate, speed) if speed else 0.0
    return np.stack(
        [
            x0 + speed * TRAJECTORY_TIMES,
            y0 + lateral_rate * TRAJECTORY_TIMES,
            np.full(TRAJECTORY_STEPS, heading),
        ],
        -1,
    )[None]


def stopping_plan(inp: PlannerInput, distance: float) -> np.ndarray:
    """Brakes smoothly to a stand after ``distance`` m."""
    v0 = inp.ego[0, 3]
    t_stop = 2 * distance / v0
    t = np.minimum(TRAJECTORY_TIMES, t_stop)
    s = v0 * t - 0.5 * (v0 / t_stop) * t * t
    x = inp.ego[0, 0] + s
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)[None]


def bits_of(inp: PlannerInput, plan: np.ndarray, expert: np.ndarray | None = None) -> int:
    expert = plan if expert is None else expert
    bits, _ = assess(inp, plan, expert, CFG, RouteFrame.from_input(inp))
    return int(bits[0])


FRONT = BUS.front_offset  # rear axle to front bumper


# --- time to collision -------------------------------------------------------------------


def test_a_plan_into_a_standing_car_triggers_ttc(base) -> None:
    # The car's rear 5 m ahead of the front bumper: the bus covers 8 m in the next second.
    inp = scene(base, agent=(20 + FRONT + 5 + 2.3, 0.0, 0.0, 0.0))
    assert bits_of(inp, straight_plan(inp, 8.0)) == TRIGGER_TTC
    assert bits_of(inp, stopping_plan(inp, 3.0)) == TRIGGER_NONE


def test_a_car_further_ahead_or_in_the_next_lane_is_no_trigger(base) -> None:
    far = scene(base, agent=(20 + FRONT + 12 + 2.3, 0.0, 0.0, 0.0))
    assert bits_of(far, straight_plan(far, 8.0)) == TRIGGER_NONE
    beside = scene(base, agent=(20 + FRONT + 4, 3.5, 0.0, 0.0))
    assert bits_of(beside, straight_plan(beside, 8.0)) == TRIGGER_NONE


def test_agents_the_driver_cannot_avoid_are_left_alone(base) -> None:
    # A car closing fast from behind the rear bumper.
    behind = scene(base, agent=(20 - BUS.rear_overhang - 3.0, 0.0, 0.0, 15.0))
    assert bits_of(behind, straight_plan(behind, 8.0)) == TRIGGER_NONE
    # A car driving into the bus's side from the north.
    side = scene(base, agent=(20 + 4.0, 4.0, -np.pi / 2, 6.0))
    assert bits_of(side, straight_plan(side, 8.0)) == TRIGGER_NONE
    # A pedestrian walking into the front of a bus that stands and stays.
    standing = scene(
        base,
        v=0.0,
        agent=(20 + FRONT + 0.5, 2.0, -np.pi / 2, 1.5),
        kind=AGENT_PEDESTRIAN,
        size=(0.6, 0.6),
    )
    assert bits_of(standing, straight_plan(standing, 0.0)) == TRIGGER_NONE


def test_a_pedestrian_stepping_in_front_of_a_moving_bus_triggers(base) -> None:
    ped = scene(
        base, agent=(20 + FRONT + 6.0, 1.5, -np.pi / 2, 1.5), kind=AGENT_PEDESTRIAN, size=(0.6, 0.6)
    )
    assert bits_of(ped, straight_plan(ped, 8.0)) == TRIGGER_TTC


# --- red light ---------------------------------------------------------------------------


def test_running_a_red_the_bus_can_stop_for_triggers(base) -> None:
    # Front bumper 30 m before the line at x = 120: 8 m/s stops in 7 m at 4.5 m/s^2.
    x = 120 - FRONT - 30
    red = scene(base, x=x, light=LIGHT_RED)
    assert bits_of(red, straight_plan(red, 8.0)) == TRIGGER_RED_LIGHT
    assert bits_of(red, stopping_plan(red, 29.0)) == TRIGGER_NONE
    for light in (LIGHT_GREEN, LIGHT_YELLOW):
        other = scene(base, x=x, light=light)
        assert bits_of(other, straight_plan(other, 8.0)) == TRIGGER_NONE


def test_a_red_too_close_to_stop_for_is_no_trigger(base) -> None:
    close = scene(base, x=120 - FRONT - 3, light=LIGHT_RED)  # needs 7 m, has 3
    assert bits_of(close, straight_plan(close, 8.0)) == TRIGGER_NONE


def test_a_red_beyond_the_horizon_is_no_trigger_yet(base) -> None:
    far = scene(base, x=120 - FRONT - 60, light=LIGHT_RED)  # 8 m/s x 4 s = 32 m < 60 m
    assert bits_of(far, straight_plan(far, 8.0)) == TRIGGER_NONE


# --- clearance ---------------------------------------------------------------------------


def test_leaving_the_road_triggers_clearance(base) -> None:
    inp = scene(base, x=90.0)  # left clearance 2.0 m, no guardrail here
    assert bits_of(inp, straight_plan(inp, 8.0)) == TRIGGER_NONE
    # Drifting 0.6 m/s north: the left wheels (1.275 m off the axle) pass 2.15 m in 2 s.
    assert bits_of(inp, straight_plan(inp, 8.0, lateral_rate=0.6)) == TRIGGER_CLEARANCE
    assert bits_of(inp, straight_plan(inp, 8.0, lateral_rate=0.3)) == TRIGGER_NONE


def test_brushing_the_guardrail_triggers_clearance(base) -> None:
    # Guardrail on the right at 2.2 m for x in 40..80: the body's right side is at 1.275 m;
    # drifting south 0.5 m/s it comes within 0.1 m of the rail inside the 2 s horizon
    # (its wheels stay on the road).
    inp = scene(base, x=45.0)
    assert bits_of(inp, straight_plan(inp, 8.0, lateral_rate=-0.5)) == TRIGGER_CLEARANCE
    off_rail = scene(base, x=100.0)  # right clearance 3 m there, no rail
    assert bits_of(off_rail, straight_plan(off_rail, 8.0, lateral_rate=-0.5)) == TRIGGER_NONE


# --- stall -------------------------------------------------------------------------------


def test_the_stall_condition_compares_with_the_expert(base) -> None:
    inp = scene(base, v=0.0)
    _, stalled = assess(inp, straight_plan(inp, 0.0), straight_plan(inp, 5.0), CFG)
    assert stalled[0]
    _, stalled = assess(inp, straight_plan(inp, 0.0), straight_plan(inp, 0.0), CFG)
    assert not stalled[0]


# --- take over and hand back -------------------------------------------------------------


def run_driver(bits_per_frame, *, stalled=None, speed=0.0, whims=None):
    """Status and bits per frame for one bus fed ``bits_per_frame``."""
    n = len(bits_per_frame)
    stalled = np.zeros(n, bool) if stalled is None else np.asarray(stalled)
    whims = np.zeros(n, int) if whims is None else np.asarray(whims)
    state, status, out = DriverState.cruising(1), [], []
    for f in range(n):
        state, bits = advance(
            state,
            np.array([bits_per_frame[f]], np.uint8),
            np.array([stalled[f]]),
            np.array([speed]),
            CFG,
            np.array([whims[f]]),
        )
        status.append(int(state.status[0]))
        out.append(int(bits[0]))
    return np.array(status), np.array(out)


def test_a_trigger_holds_control_for_min_takeover_then_hands_back() -> None:
    bits = np.zeros(60, np.uint8)
    bits[5] = TRIGGER_TTC
    status, _ = run_driver(bits)
    hold = CFG.frames(CFG.min_takeover_s)
    assert status[:5].tolist() == [STATUS_CRUISE] * 5
    assert status[5 : 5 + hold].tolist() == [STATUS_OFF] * hold
    assert status[5 + hold :].tolist() == [STATUS_CRUISE] * (60 - 5 - hold)


def test_control_comes_back_a_clear_second_after_the_last_trigger() -> None:
    bits = np.zeros(100, np.uint8)
    bits[10:50] = TRIGGER_RED_LIGHT
    status, _ = run_driver(bits)
    clear = CFG.frames(CFG.hand_back_clear_s)
    off = np.flatnonzero(status == STATUS_OFF)
    assert off[0] == 10 and off[-1] == 49 + clear - 1
    assert np.all(status[off[0] : off[-1] + 1] == STATUS_OFF)


def test_discretionary_takeovers_last_their_time_and_a_trigger_extends_them() -> None:
    whims = np.zeros(60, int)
    whims[3] = 8
    status, bits = run_driver(np.zeros(60, np.uint8), whims=whims)
    assert np.flatnonzero(status == STATUS_OFF).tolist() == list(range(3, 11))
    assert not bits.any()
    trig = np.zeros(60, np.uint8)
    trig[6] = TRIGGER_CLEARANCE
    status, _ = run_driver(trig, whims=whims)
    assert np.sum(status == STATUS_OFF) >= CFG.frames(CFG.min_takeover_s)


def test_a_stall_needs_stall_time_standing() -> None:
    need = CFG.frames(CFG.stall_time_s)
    stalled = np.ones(need + 5, bool)
    status, bits = run_driver(np.zeros(need + 5, np.uint8), stalled=stalled, speed=0.0)
    first = int(np.flatnonzero(status == STATUS_OFF)[0])
    assert first == need - 1 and bits[first] == TRIGGER_STALL
    status, _ = run_driver(np.zeros(need + 5, np.uint8), stalled=stalled, speed=3.0)
    assert not np.any(status == STATUS_OFF)


def test_discretionary_draws_are_seeded() -> None:
    speed = np.full(64, 10.0)
    a = draw_discretionary(
        np.random.default_rng(3), speed, replace(CFG, discretionary_per_km=500.0)
    )
    b = draw_discretionary(
        np.random.default_rng(3), speed, replace(CFG, discretionary_per_km=500.0)
    )
    assert np.array_equal(a, b) and a.any()
    lo, hi = (CFG.frames(x) for x in CFG.discretionary_s)
    assert np.all((a == 0) | ((a >= lo) & (a <= hi)))
    none = draw_discretionary(
        np.random.default_rng(3), speed, replace(CFG, discretionary_per_km=0.0)
    )
    assert not none.any()


def test_config_validates_itself() -> None:
    with pytest.raises(ValueError, match="ttc_threshold_s"):
        SafetyDriverConfig(ttc_threshold_s=0.0)
    with pytest.raises(ValueError, match="expert_go_progress"):
        SafetyDriverConfig(expert_go_progress=1.0)
    with pytest.raises(ValueError, match="discretionary_s"):
        SafetyDriverConfig(discretionary_s=(2.0, 1.0))
