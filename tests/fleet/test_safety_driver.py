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
    a = base.agent_xy.shape[1]
    valid = np.zeros((1, a), dtype=bool)
    axy, ayaw, aspd = np.zeros((1, a, 2)), np.zeros((1, a)), np.zeros((1, a))
    akind = base.agent_kind.copy()
    asize = base.agent_size.copy()
    if agent is not None:
        axy[0, 0], ayaw[0, 0], aspd[0, 0] = agent[:2], agent[2], agent[3]
        valid[0, 0], akind[0, 0], asize[0, 0] = True, kind, size
    placed = replace(
        base,
        ego=ego,
        ego_history=hist,
        agent_kind=akind,
        agent_size=asize,
        stop_state=np.full_like(base.stop_state, light),
    )
    return standing_agents(placed, axy, ayaw, aspd, valid)


def standing_agents(
    inp: PlannerInput, xy: np.ndarray, yaw: np.ndarray, speed: np.ndarray, valid: np.ndarray
) -> PlannerInput:
    """``inp`` with the agents now at ``xy``, ``yaw``, ``speed``, ``valid`` ``(1, A, ...)``,
    there for their whole history."""
    h = inp.agent_history_xy.shape[2]
    return replace(
        inp,
        agent_xy=xy,
        agent_yaw=yaw,
        agent_speed=speed,
        agent_valid=valid,
        agent_history_xy=np.repeat(xy[:, :, None], h, 2),
        agent_history_yaw=np.repeat(yaw[:, :, None], h, 2),
        agent_history_valid=np.repeat(valid[:, :, None], h, 2),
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


# --- many buses at once, and the edges of each rule (mutation testing: docs/TESTING.md) ----


def batch(*inputs: PlannerInput) -> PlannerInput:
    """One ``PlannerInput`` of the buses of ``inputs`` (each of batch 1), in order."""
    from dataclasses import fields

    out = {}
    for f in fields(PlannerInput):
        values = [getattr(inp, f.name) for inp in inputs]
        if isinstance(values[0], np.ndarray):
            out[f.name] = np.concatenate(values, axis=0)
        elif isinstance(values[0], tuple) and f.name != "vehicle":
            out[f.name] = sum(values, ())
        else:
            out[f.name] = values[0]
    return PlannerInput(**out)


def test_each_bus_of_a_batch_is_judged_on_its_own_scene(base) -> None:
    """Five buses, one frame: each gets its own triggers, the same as alone, and one bus can
    raise two at once (a car standing at a red line it plans to run)."""
    x_red = 120 - FRONT - 30
    scenes = [
        (scene(base, agent=(20 + FRONT + 5 + 2.3, 0.0, 0.0, 0.0)), 8.0, 0.0, TRIGGER_TTC),
        (scene(base, x=x_red, light=LIGHT_RED), 8.0, 0.0, TRIGGER_RED_LIGHT),
        (scene(base, x=90.0), 8.0, 0.6, TRIGGER_CLEARANCE),
        (scene(base), 8.0, 0.0, TRIGGER_NONE),
        (
            scene(base, x=x_red, light=LIGHT_RED, agent=(x_red + FRONT + 5 + 2.3, 0.0, 0.0, 0.0)),
            8.0,
            0.0,
            TRIGGER_TTC | TRIGGER_RED_LIGHT,
        ),
    ]
    plans = [straight_plan(inp, v, lat) for inp, v, lat, _ in scenes]
    alone = [bits_of(inp, plan) for (inp, *_), plan in zip(scenes, plans, strict=True)]
    assert alone == [want for *_, want in scenes]
    inp, plan = batch(*(s[0] for s in scenes)), np.concatenate(plans)
    expert = np.concatenate([straight_plan(s[0], 8.0) for s in scenes])
    standing = np.concatenate([straight_plan(s[0], 0.0) for s in scenes])
    bits, stalled = assess(inp, plan, expert, CFG)
    assert bits.dtype == np.uint8 and bits.tolist() == alone
    assert not stalled.any()
    # The plan that stands while the expert's goes: stalled, bus by bus.
    mixed = plan.copy()
    mixed[1::2] = standing[1::2]
    _, stalled = assess(inp, mixed, expert, CFG)
    assert stalled.tolist() == [False, True, False, True, False]


def test_the_collision_rule_answers_a_bool_per_bus(base) -> None:
    from dtccl.fleet.safety_driver import predicted_collision

    near = scene(base, agent=(20 + FRONT + 5 + 2.3, 0.0, 0.0, 0.0))
    far = scene(base, agent=(200.0, 30.0, 0.0, 0.0))  # valid, but out of reach
    empty = scene(base)  # no valid agent
    for inp, want in ((near, [True]), (far, [False]), (empty, [False])):
        hit = predicted_collision(inp, straight_plan(inp, 8.0), CFG)
        assert hit.dtype == bool and hit.tolist() == want


def test_a_zero_tolerance_or_margin_is_allowed_and_a_negative_one_named() -> None:
    for name in ("drivable_tolerance", "guardrail_margin", "stall_speed", "red_light_tolerance"):
        assert getattr(SafetyDriverConfig(**{name: 0.0}), name) == 0.0
        with pytest.raises(ValueError) as info:
            SafetyDriverConfig(**{name: -0.25})
        assert str(info.value) == f"SafetyDriverConfig.{name} must be >= 0, got -0.25"


def test_the_progress_thresholds_and_the_takeover_lengths_are_checked_at_their_edges() -> None:
    with pytest.raises(ValueError) as info:
        SafetyDriverConfig(stall_plan_progress=5.0, expert_go_progress=5.0)
    assert (
        str(info.value) == "SafetyDriverConfig.expert_go_progress must exceed stall_plan_progress"
    )
    SafetyDriverConfig(stall_plan_progress=5.0, expert_go_progress=5.01)
    assert SafetyDriverConfig(discretionary_s=(1.0, 1.0)).discretionary_s == (1.0, 1.0)
    with pytest.raises(ValueError, match="discretionary_s"):
        SafetyDriverConfig(discretionary_s=(0.0, 1.0))
    with pytest.raises(ValueError) as info:
        SafetyDriverConfig(discretionary_per_km=-1.0)
    assert str(info.value) == "SafetyDriverConfig.discretionary_per_km must be >= 0"
    assert CFG.frames(0.01) == 1 and CFG.frames(0.1) == 1 and CFG.frames(0.2) == 2


def test_a_one_frame_whim_takes_the_wheel_for_one_frame() -> None:
    whims = np.zeros(10, int)
    whims[4] = 1
    status, bits = run_driver(np.zeros(10, np.uint8), whims=whims)
    assert np.flatnonzero(status == STATUS_OFF).tolist() == [4] and not bits.any()


def test_a_driver_without_whims_and_the_counters_after_hand_back() -> None:
    state = DriverState.cruising(2)
    speed = np.zeros(2)
    no = np.zeros(2, bool)
    state, _ = advance(state, np.array([TRIGGER_TTC, 0], np.uint8), no, speed, CFG)
    assert state.off.tolist() == [True, False]
    for _ in range(CFG.frames(CFG.min_takeover_s)):
        state, _ = advance(state, np.zeros(2, np.uint8), no, speed, CFG)
    assert not state.off.any()
    for counter in (state.off_frames, state.hold_frames, state.clear_frames, state.stall_frames):
        assert counter.tolist() == [0, 0]


def test_a_stall_counts_again_from_zero_after_a_break_and_holds_at_the_stall_speed() -> None:
    need = CFG.frames(CFG.stall_time_s)
    stalled = np.ones(2 * need - 1, bool)
    stalled[need - 1] = False  # one frame short, a break, one frame short again
    status, _ = run_driver(np.zeros(len(stalled), np.uint8), stalled=stalled, speed=0.0)
    assert not np.any(status == STATUS_OFF)
    status, bits = run_driver(
        np.zeros(need + 1, np.uint8), stalled=np.ones(need + 1, bool), speed=CFG.stall_speed
    )
    assert bits[need - 1] == TRIGGER_STALL


def test_while_the_human_drives_a_stalling_plan_is_a_trigger_at_any_speed() -> None:
    bits = np.zeros(12, np.uint8)
    bits[0] = TRIGGER_TTC
    stalled = np.zeros(12, bool)
    stalled[3:] = True
    status, out = run_driver(bits, stalled=stalled, speed=8.0)
    assert status[:12].tolist() == [STATUS_OFF] * 12
    assert out[3:].tolist() == [TRIGGER_STALL] * 9 and out[1:3].tolist() == [0, 0]


def _moved(inp: PlannerInput, plan: np.ndarray, angle: float, shift: tuple[float, float]):
    """``inp`` and ``plan`` turned by ``angle`` about the origin, then moved by ``shift``
    (only what the collision rule reads: the ego, the agents, their history)."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])

    def xy(a: np.ndarray) -> np.ndarray:
        return a @ rot.T + np.asarray(shift)

    ego = inp.ego.copy()
    ego[:, :2], ego[:, 2] = xy(ego[:, :2]), ego[:, 2] + angle
    moved_plan = plan.copy()
    moved_plan[..., :2], moved_plan[..., 2] = xy(plan[..., :2]), plan[..., 2] + angle
    return (
        replace(
            inp,
            ego=ego,
            agent_xy=xy(inp.agent_xy),
            agent_yaw=inp.agent_yaw + angle,
            agent_history_xy=xy(inp.agent_history_xy),
            agent_history_yaw=inp.agent_history_yaw + angle,
        ),
        moved_plan,
    )


def _collision_scenes(base: PlannerInput):
    """The hand-made collision situations above, each with its plan and the answer."""
    ped = {"kind": AGENT_PEDESTRIAN, "size": (0.6, 0.6)}
    out = [
        (scene(base, agent=(20 + FRONT + 5 + 2.3, 0.0, 0.0, 0.0)), 8.0, True),
        (scene(base, agent=(20 + FRONT + 12 + 2.3, 0.0, 0.0, 0.0)), 8.0, False),
        (scene(base, agent=(20 + FRONT + 4, 3.5, 0.0, 0.0)), 8.0, False),
        (scene(base, agent=(20 - BUS.rear_overhang - 3.0, 0.0, 0.0, 15.0)), 8.0, False),
        (scene(base, agent=(20 + 4.0, 4.0, -np.pi / 2, 6.0)), 8.0, False),
        (scene(base, v=0.0, agent=(20 + FRONT + 0.5, 2.0, -np.pi / 2, 1.5), **ped), 0.0, False),
        (scene(base, agent=(20 + FRONT + 6.0, 1.5, -np.pi / 2, 1.5), **ped), 8.0, True),
    ]
    return [(inp, straight_plan(inp, v), want) for inp, v, want in out]


@pytest.mark.parametrize(
    ("angle", "shift"),
    [(0.0, (0.0, 0.0)), (np.pi / 2, (0.0, 0.0)), (np.pi, (-500.0, 300.0)), (-2.0, (1e3, -2e3))],
)
def test_the_collision_rule_does_not_depend_on_where_the_road_runs(base, angle, shift) -> None:
    """A rule about the bus and what is around it: turning and moving the whole situation
    changes no answer."""
    from dtccl.fleet.safety_driver import predicted_collision

    for inp, plan, want in _collision_scenes(base):
        moved, moved_plan = _moved(inp, plan, angle, shift)
        assert predicted_collision(moved, moved_plan, CFG).tolist() == [want]


def test_a_standing_car_wholly_behind_the_rear_bumper_is_left_alone_even_backing_into_it(
    base,
) -> None:
    # The car's front 0.5 m behind the rear bumper; the plan backs 2 m in the next second.
    car_x = 20 - BUS.rear_overhang - 0.5 - 2.3
    inp = scene(base, v=2.0, agent=(car_x, 0.0, 0.0, 0.0))
    back = straight_plan(inp, -2.0)
    back[..., 2] = 0.0  # reversing: the heading stays east
    from dtccl.fleet.safety_driver import predicted_collision

    assert predicted_collision(inp, back, CFG).tolist() == [False]
    # Not wholly behind: its front 0.5 m past the rear bumper, beside the rear corner. Backing
    # into it is the bus's doing.
    corner = scene(base, v=2.0, agent=(car_x + 1.0, -1.275 - 0.95 + 0.5, 0.0, 0.0))
    assert predicted_collision(corner, back, CFG).tolist() == [True]


def _turning(base: PlannerInput, x: float, y: float, yaw: float, rate: float) -> PlannerInput:
    """A car at ``(x, y)`` heading ``yaw`` at 8 m/s whose 2 s history turns at ``rate``."""
    inp = scene(base, agent=(x, y, yaw, 8.0))
    h = inp.agent_history_yaw.shape[2]
    hist = inp.agent_history_yaw.copy()
    hist[0, 0] = yaw - rate * CFG.dt * np.arange(h)[::-1]
    return replace(inp, agent_history_yaw=hist)


def test_a_car_in_a_bend_is_expected_to_follow_it(base) -> None:
    """A car 5.5 m north of the bus's path, just ahead of its bumper, heading south: straight
    on it would meet the bus within the second; turning right at 0.3 rad/s (as its history
    turned) it clears the bus. The driver expects a collision only when both predictions say
    so, and reads the turn from the last ``turn_rate_window_s`` of valid history."""
    from dtccl.fleet.safety_driver import predicted_collision

    away = _turning(base, 30.0, 5.5, -np.pi / 2, -0.3)
    toward = _turning(base, 30.0, 5.5, -np.pi / 2, 0.3)
    plan = straight_plan(away, 8.0)
    assert predicted_collision(away, plan, CFG).tolist() == [False]
    assert predicted_collision(toward, plan, CFG).tolist() == [True]
    no_turns = replace(CFG, max_turn_rate=0.0)  # the turning prediction goes straight too
    assert predicted_collision(away, plan, no_turns).tolist() == [True]
    # The history frame the turn is measured from is missing: no turn is assumed.
    w = CFG.frames(CFG.turn_rate_window_s)
    gap = away.agent_history_valid.copy()
    gap[0, 0, -1 - w] = False
    assert predicted_collision(replace(away, agent_history_valid=gap), plan, CFG).tolist() == [True]


def _two_lines(inp: PlannerInput, lines: tuple[tuple[float, int], ...]) -> PlannerInput:
    """``inp`` with the stop lines ``(s, state)`` ahead of the bus instead of its one."""
    s = np.array([[at for at, _ in lines]])
    state = np.array([[light for _, light in lines]], dtype=inp.stop_state.dtype)
    return replace(inp, stop_s=s, stop_state=state)


def test_each_stop_line_is_judged_on_its_own(base) -> None:
    x = 120 - FRONT - 30  # the bumper 30 m before s = 120; the plan covers 32 m in 4 s
    inp = scene(base, x=x, light=LIGHT_RED)
    plan = straight_plan(inp, 8.0)
    # A red line it runs, and another beyond the horizon: the first decides.
    assert bits_of(_two_lines(inp, ((120.0, LIGHT_RED), (300.0, LIGHT_RED))), plan) == (
        TRIGGER_RED_LIGHT
    )
    # A green line it passes, and a red one it does not reach: no trigger.
    assert bits_of(_two_lines(inp, ((120.0, LIGHT_GREEN), (125.0, LIGHT_RED))), plan) == (
        TRIGGER_NONE
    )
    # The red one second in the list, the one it runs: a trigger.
    assert bits_of(_two_lines(inp, ((300.0, LIGHT_GREEN), (120.0, LIGHT_RED))), plan) == (
        TRIGGER_RED_LIGHT
    )


def test_the_red_light_rule_at_the_edges_of_stopping(base) -> None:
    # 6 m before the line at 8 m/s: stopping needs 64 / (2 x 4.5) = 7.1 m: too close.
    close = scene(base, x=120 - FRONT - 6, light=LIGHT_RED)
    assert bits_of(close, straight_plan(close, 8.0)) == TRIGGER_NONE
    # A plan that stops 0.3 m past the line stays within the 0.5 m tolerance.
    red = scene(base, x=120 - FRONT - 30, light=LIGHT_RED)
    assert bits_of(red, stopping_plan(red, 30.3)) == TRIGGER_NONE
    # Creeping at 0.5 m/s, 0.85 m before the line: a plan that rolls on at 3 m/s crosses at
    # 0.5 s (imminent: within 0.5 / 2 + 1 = 1.25 s) and the bus can still stop: a trigger;
    # one at 1 m/s crosses at 1.4 s, later than that: not yet.
    creep = scene(base, x=120 - FRONT - 0.85, v=0.5, light=LIGHT_RED)
    assert bits_of(creep, straight_plan(creep, 3.0)) == TRIGGER_RED_LIGHT
    assert bits_of(creep, straight_plan(creep, 1.0)) == TRIGGER_NONE


def test_discretionary_takeovers_come_at_their_rate_per_km_with_lengths_in_their_range() -> None:
    # 1 per km at 10 m/s: p = 1 - exp(-1 x 10 x 0.1 / 1000) ~ 1e-3 per frame; over 200,000
    # bus-frames ~ 200 (Poisson sd ~ 14).
    cfg = replace(CFG, discretionary_per_km=1.0)
    draws = draw_discretionary(np.random.default_rng(7), np.full(200_000, 10.0), cfg)
    fired = draws[draws > 0]
    assert 150 <= fired.size <= 250, fired.size
    lo, hi = (cfg.frames(x) for x in cfg.discretionary_s)
    assert fired.min() == lo and fired.max() == hi  # both ends are drawn (uniform, inclusive)
    assert np.unique(fired).size > 10  # each takeover draws its own length


def test_the_red_light_rule_answers_a_bool_per_bus(base) -> None:
    from dtccl.fleet.safety_driver import red_light_violation

    for light, want in ((LIGHT_GREEN, [False]), (LIGHT_RED, [True])):
        inp = scene(base, x=120 - FRONT - 30, light=light)
        got = red_light_violation(inp, straight_plan(inp, 8.0), CFG, RouteFrame.from_input(inp))
        assert got.dtype == bool and got.tolist() == want


def test_two_agents_met_at_once_are_each_judged_at_their_own_first_contact(base) -> None:
    """A car standing ahead (the bus's fault) and a car running into the bus's side (not):
    each is judged at its own first overlap and pose, so the pair still triggers; the side
    car alone does not."""
    from dtccl.fleet.safety_driver import predicted_collision

    inp = scene(base, agent=(20 + FRONT + 5 + 2.3, 0.0, 0.0, 0.0))
    side = (20 + 4.0, 4.0, -np.pi / 2, 6.0)
    axy, ayaw, aspd = inp.agent_xy.copy(), inp.agent_yaw.copy(), inp.agent_speed.copy()
    valid = inp.agent_valid.copy()
    axy[0, 1], ayaw[0, 1], aspd[0, 1], valid[0, 1] = side[:2], side[2], side[3], True
    both = standing_agents(inp, axy, ayaw, aspd, valid)
    plan = straight_plan(both, 8.0)
    assert predicted_collision(both, plan, CFG).tolist() == [True]
    side_valid = valid.copy()
    side_valid[0, 0] = False
    only_side = standing_agents(inp, axy, ayaw, aspd, side_valid)
    assert predicted_collision(only_side, plan, CFG).tolist() == [False]
