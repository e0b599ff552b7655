"""The safety driver: watches the planner's plan every frame, takes over, hands back.

A human safety driver does not read the planner's mind; they see where the bus is heading and
what is around it. The monitor does the same with the plan the planner just produced (the
first seconds of it: what the bus is about to do) and the scene the planner saw. It takes
over when the plan is about to cause harm:

- ``ttc``: the plan's footprint meets an agent within ``ttc_threshold_s`` under both of two
  predictions of the agent (constant velocity; constant speed and turn rate), with the bus at
  fault: it moves, and its front meets the agent or the agent stands. Agents wholly behind
  the rear bumper, and movers that run into the bus's side, are left alone: taking the wheel
  would not avoid them;
- ``red_light``: the plan's front bumper passes a red stop line, although the bus can still
  stop before it braking at ``red_light_decel`` (the expert's rule too), sooner than a
  comfortable stop (``red_light_comfort_decel``) plus ``reaction_s`` would take: imminent;
- ``clearance``: along the plan's first ``clearance_horizon_s`` the bus leaves the drivable
  area (a wheel past the route clearance), or the body comes closer than
  ``guardrail_margin`` to a guardrail;
- ``stall``: the bus stands (``<= stall_speed``) and the plan goes nowhere (``<
  stall_plan_progress`` m in 8 s) while the expert's plan goes (``>= expert_go_progress`` m)
  for ``stall_time_s`` in a row: stuck in traffic where a human would drive on.

While the human drives (status ``off``) the expert's plan is executed: it is the human's
corrective action. The planner keeps planning in shadow mode; the driver hands back once the
planner's plan has raised no trigger for ``hand_back_clear_s`` and at least
``min_takeover_s`` have passed since the takeover. Drivers also take over now and then for
no trigger at all (``discretionary_hold`` in ``advance``; the fleet draws them at a seeded
rate per km): the short ones are the blips the mining rule drops, the long ones reach the
cloud, whose replay filter must find that the planner did nothing wrong.

Everything is batched over ``B`` buses; ``assess`` is a pure function, ``advance`` is the
state machine's pure transition.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dtccl import DT
from dtccl.clips.record import (
    STATUS_CRUISE,
    STATUS_OFF,
    TRIGGER_CLEARANCE,
    TRIGGER_NONE,
    TRIGGER_RED_LIGHT,
    TRIGGER_STALL,
    TRIGGER_TTC,
)
from dtccl.geometry import FloatArray, box_corners, boxes_overlap
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import footprint_corners
from dtccl.world.map.types import LIGHT_RED
from dtccl.world.scenes.types import AGENT_STATIC


@dataclass(frozen=True)
class SafetyDriverConfig:
    """Thresholds of the safety driver (SI units). Validated on construction."""

    ttc_threshold_s: float = 1.0
    turn_rate_window_s: float = 0.5  # history used to estimate an agent's turn rate
    max_turn_rate: float = 0.6  # rad/s
    standing_speed: float = 0.5  # m/s: an agent slower than this cannot be at fault
    frontal_slack: float = 1.0  # m behind the front bumper that still counts as frontal
    red_light_horizon_s: float = 4.0
    red_light_decel: float = 4.5  # m/s^2: firm, still comfortable-ish braking
    red_light_tolerance: float = 0.5  # m past the line a plan may reach (stops at the line)
    red_light_comfort_decel: float = 2.0  # m/s^2
    reaction_s: float = 1.0
    clearance_horizon_s: float = 2.0
    clearance_step_s: float = 0.5
    # m a wheel may lie beyond the route's clearance: the clearances follow the lanes and are
    # a little narrower than the paved area where lanes open into a junction.
    drivable_tolerance: float = 0.15
    guardrail_margin: float = 0.1  # m: about to scrape it
    stall_speed: float = 0.5  # m/s
    stall_plan_progress: float = 2.0  # m in 8 s
    expert_go_progress: float = 10.0  # m in 8 s
    stall_time_s: float = 3.0
    min_takeover_s: float = 2.5  # a driver who grabs the wheel for a reason keeps it a while
    hand_back_clear_s: float = 1.0
    discretionary_per_km: float = 0.3  # takeovers for no trigger, per km driven
    discretionary_s: tuple[float, float] = (0.5, 4.0)  # their length, uniform
    dt: float = DT

    def __post_init__(self) -> None:
        for name in (
            "ttc_threshold_s",
            "red_light_horizon_s",
            "red_light_decel",
            "red_light_comfort_decel",
            "clearance_horizon_s",
            "clearance_step_s",
            "stall_time_s",
            "min_takeover_s",
            "hand_back_clear_s",
            "dt",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"SafetyDriverConfig.{name} must be > 0, got {getattr(self, name)}"
                )
        for name in (
            "drivable_tolerance",
            "guardrail_margin",
            "stall_speed",
            "red_light_tolerance",
        ):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"SafetyDriverConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        if self.expert_go_progress <= self.stall_plan_progress:
            raise ValueError(
                "SafetyDriverConfig.expert_go_progress must exceed stall_plan_progress"
            )
        lo, hi = self.discretionary_s
        if not 0 < lo <= hi:
            raise ValueError(
                f"SafetyDriverConfig.discretionary_s must be (lo, hi) with 0 < lo <= hi, "
                f"got {self.discretionary_s}"
            )
        if self.discretionary_per_km < 0:
            raise ValueError("SafetyDriverConfig.discretionary_per_km must be >= 0")

    def frames(self, seconds: float) -> int:
        return max(1, round(seconds / self.dt))


# ---------------------------------------------------------------------------------------------
# Assessment (pure)


def plan_states(inputs: PlannerInput, plan: FloatArray, steps: int) -> FloatArray:
    """``(B, steps + 1, 3)``: the ego now followed by the plan's first ``steps`` poses."""
    return np.concatenate([inputs.ego[:, None, :3], plan[:, :steps, :3]], axis=1)


def predicted_collision(
    inputs: PlannerInput, plan: FloatArray, config: SafetyDriverConfig
) -> np.ndarray:
    """``(B,)``: the plan's footprint overlaps an agent within ``ttc_threshold_s``."""
    k = config.frames(config.ttc_threshold_s)
    poses = plan_states(inputs, plan, k)  # (B, K + 1, 3)
    ego = footprint_corners(poses, inputs.vehicle)  # (B, K + 1, 4, 2)
    valid = np.asarray(inputs.agent_valid, dtype=bool)
    if not valid.any():
        return np.zeros(inputs.batch_size, dtype=bool)
    # Agents wholly behind the rear bumper (every corner behind it) cannot be avoided.
    yaw0 = inputs.ego[:, 2]
    heading = np.stack([np.cos(yaw0), np.sin(yaw0)], -1)  # (B, 2)
    size = np.asarray(inputs.agent_size)
    corners0 = box_corners(
        inputs.agent_xy[..., 0],
        inputs.agent_xy[..., 1],
        inputs.agent_yaw,
        size[..., 0],
        size[..., 1],
    )  # (B, A, 4, 2)
    lon = np.einsum("bacx,bx->bac", corners0 - inputs.ego[:, None, None, :2], heading)
    behind = np.all(lon < -inputs.vehicle.rear_overhang, axis=-1)
    # Far agents cannot meet the bus within a second or two: a conservative distance bound.
    plan_reach = np.linalg.norm(poses[..., :2] - inputs.ego[:, None, :2], axis=-1).max(1)
    agent_speed = np.nan_to_num(np.abs(inputs.agent_speed))
    reach = (
        plan_reach[:, None]
        + agent_speed * (k * config.dt)
        + inputs.vehicle.length
        + np.linalg.norm(size, axis=-1)
    )  # (B, A)
    dist = np.linalg.norm(inputs.agent_xy - inputs.ego[:, None, :2], axis=-1)
    near = valid & ~behind & (dist < reach)
    rows, cols = np.nonzero(near)
    hit = np.zeros(inputs.batch_size, dtype=bool)
    if not rows.size:
        return hit
    # Two hypotheses of where each agent goes: straight on, and on its current curve. A
    # driver expects a collision only when both say so (a car in a bend follows the bend; a
    # car leaving one straightens out).
    length, width = size[rows, cols, 0][:, None], size[rows, cols, 1][:, None]
    overlap = np.ones((rows.size, k + 1), dtype=bool)
    for turn in (False, True):
        x, y, yaw = _predict_agents(inputs, rows, cols, k, config, turn=turn)  # (Q, K + 1)
        overlap &= boxes_overlap(ego[rows], box_corners(x, y, yaw, length, width))
    # Who is at fault, as a driver sees it: the bus when its front meets the agent (the
    # agent's centre ahead of the bus's front bumper, less a metre, in the bus's predicted
    # pose), or when the agent stands; a moving agent that runs into the bus's side is not
    # something the safety driver can prevent by taking the wheel.
    first = np.argmax(overlap, axis=1)
    q = np.arange(rows.size)
    pose = poses[rows, first]  # (Q, 3)
    rel_x, rel_y = x[q, first] - pose[:, 0], y[q, first] - pose[:, 1]
    lon = rel_x * np.cos(pose[:, 2]) + rel_y * np.sin(pose[:, 2])
    standing = np.abs(np.nan_to_num(inputs.agent_speed[rows, cols])) < config.standing_speed
    standing |= inputs.agent_kind[rows, cols] == AGENT_STATIC
    frontal = lon >= inputs.vehicle.front_offset - config.frontal_slack
    # A bus that stands (and plans to) is not at fault either: people walk into buses.
    moved = np.linalg.norm(pose[:, :2] - inputs.ego[rows, :2], axis=-1)
    moving = (np.abs(inputs.ego[rows, 3]) >= config.standing_speed) | (moved > 0.2)
    at_fault = overlap.any(axis=1) & (frontal | standing) & moving
    np.logical_or.at(hit, rows, at_fault)
    return hit


def _turn_rate(
    inputs: PlannerInput, rows: np.ndarray, cols: np.ndarray, config: SafetyDriverConfig
) -> FloatArray:
    """``(Q,)`` turn rate of agents ``(rows, cols)`` over the last ``turn_rate_window_s`` of
    history (0 without that history), clipped to ``max_turn_rate``."""
    w = config.frames(config.turn_rate_window_s)
    hist_yaw = inputs.agent_history_yaw[rows, cols]  # (Q, H + 1)
    if hist_yaw.shape[1] <= w:
        return np.zeros(rows.size)
    hist_ok = inputs.agent_history_valid[rows, cols]
    ok = hist_ok[:, -1] & hist_ok[:, -1 - w]
    turned = np.angle(np.exp(1j * (hist_yaw[:, -1] - hist_yaw[:, -1 - w])))
    rate = np.where(ok, turned / (w * config.dt), 0.0)
    return np.clip(np.nan_to_num(rate), -config.max_turn_rate, config.max_turn_rate)


def _predict_agents(
    inputs: PlannerInput,
    rows: np.ndarray,
    cols: np.ndarray,
    k: int,
    config: SafetyDriverConfig,
    *,
    turn: bool,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centre ``x, y`` and ``yaw`` ``(Q, K + 1)`` of agents ``(rows, cols)`` at ``0..K`` steps:
    constant speed, and with ``turn`` constant turn rate (from the last
    ``turn_rate_window_s`` of history), else constant heading; static objects stand."""
    speed = np.nan_to_num(inputs.agent_speed[rows, cols])
    speed = np.where(inputs.agent_kind[rows, cols] == AGENT_STATIC, 0.0, speed)
    yaw0 = inputs.agent_yaw[rows, cols]
    rate = _turn_rate(inputs, rows, cols, config) if turn else np.zeros(rows.size)
    t = config.dt * np.arange(k + 1)
    yaw = yaw0[:, None] + rate[:, None] * t  # (Q, K + 1)
    # Integrate the heading over each step (midpoint rule: exact enough over a second).
    mid = yaw0[:, None] + rate[:, None] * (t[1:] - config.dt / 2)
    dx = np.concatenate([np.zeros((rows.size, 1)), np.cumsum(np.cos(mid), 1)], 1)
    dy = np.concatenate([np.zeros((rows.size, 1)), np.cumsum(np.sin(mid), 1)], 1)
    step = (speed * config.dt)[:, None]
    x = inputs.agent_xy[rows, cols, 0][:, None] + step * dx
    y = inputs.agent_xy[rows, cols, 1][:, None] + step * dy
    return x, y, yaw


def _plan_arc_length(frame: RouteFrame, inputs: PlannerInput, poses: FloatArray) -> FloatArray:
    """Route arc length ``(B, K)`` of rear-axle ``poses (B, K, >=2)`` (seeded by distance)."""
    s0, _ = frame.project_ego(inputs.ego)
    step = np.linalg.norm(np.diff(poses[..., :2], axis=1), axis=-1)
    travelled = np.concatenate([np.zeros((poses.shape[0], 1)), np.cumsum(step, axis=1)], axis=1)
    s, _ = frame.project(poses[..., :2], s0[:, None] + travelled)
    return s


def red_light_violation(
    inputs: PlannerInput, plan: FloatArray, config: SafetyDriverConfig, frame: RouteFrame
) -> np.ndarray:
    """``(B,)``: the plan runs a red light that the bus can still stop for."""
    stop_s = np.asarray(inputs.stop_s, dtype=np.float64).reshape(inputs.batch_size, -1)
    red = (np.asarray(inputs.stop_state).reshape(stop_s.shape) == LIGHT_RED) & np.isfinite(stop_s)
    if not red.any():
        return np.zeros(inputs.batch_size, dtype=bool)
    k = config.frames(config.red_light_horizon_s)
    s = _plan_arc_length(frame, inputs, plan_states(inputs, plan, k))  # (B, K + 1)
    front = s + inputs.vehicle.front_offset
    gap = np.where(red, stop_s, np.inf) - front[:, :1]  # (B, S): line ahead of the bumper now
    v = np.maximum(inputs.ego[:, 3:4], 0.0)
    can_stop = (gap > 0.0) & (v * v <= 2.0 * config.red_light_decel * gap)
    # When the plan's bumper passes the line (first step past it; never: infinity).
    past = front[:, None, :] > stop_s[:, :, None] + config.red_light_tolerance  # (B, S, K + 1)
    t_cross = np.where(past.any(-1), np.argmax(past, -1) * config.dt, np.inf)
    # Imminent: the plan leaves no more time than a comfortable stop plus a reaction needs.
    # A bus creeping to the line with a plan that goes on a few seconds later is not yet a
    # reason to grab the wheel; one that rolls on at speed is.
    imminent = t_cross <= v / config.red_light_comfort_decel + config.reaction_s
    return np.any(red & can_stop & imminent, axis=1)


def clearance_violation(
    inputs: PlannerInput, plan: FloatArray, config: SafetyDriverConfig, frame: RouteFrame
) -> np.ndarray:
    """``(B,)``: along the plan's first seconds a wheel leaves the drivable area (more than
    ``drivable_tolerance`` past the route clearance), or the body comes closer than
    ``guardrail_margin`` to a guardrail. Wheels, not body corners, for the drivable area: a
    bus's overhangs sweep over the kerb in every tight turn, which is how buses are driven;
    its wheels must stay on the road, and its body off the guardrail."""
    every = config.frames(config.clearance_step_s)
    k = config.frames(config.clearance_horizon_s)
    poses = plan_states(inputs, plan, k)[:, ::every]  # (B, J, 3)
    b, j = poses.shape[:2]
    vehicle = inputs.vehicle
    c, s_ = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    lon = np.array([0.0, 0.0, vehicle.wheelbase, vehicle.wheelbase])
    lat = np.array([0.5, -0.5, 0.5, -0.5]) * vehicle.width
    wheels = np.stack(
        [
            poses[..., 0, None] + lon * c[..., None] - lat * s_[..., None],
            poses[..., 1, None] + lon * s_[..., None] + lat * c[..., None],
        ],
        axis=-1,
    )  # (B, J, 4, 2): rear left, rear right, front left, front right
    corners = footprint_corners(poses, vehicle)  # (B, J, 4, 2)
    points = np.concatenate([wheels, corners], axis=2).reshape(b, j * 8, 2)
    s_axle = _plan_arc_length(frame, inputs, poses)  # (B, J)
    s, d = frame.project(points, np.repeat(s_axle, 8, axis=1))
    left, right, rail_l, rail_r = frame.sample_fields(
        s, ("left_clearance", "right_clearance", "extra0", "extra1")
    )
    is_wheel = np.tile(np.arange(8) < 4, j)[None, :]  # (1, J * 8)
    wheel_out = is_wheel & (
        (d > left + config.drivable_tolerance) | (-d > right + config.drivable_tolerance)
    )
    body_rail = ~is_wheel & (
        ((rail_l > 0.5) & (d > left - config.guardrail_margin))
        | ((rail_r > 0.5) & (-d > right - config.guardrail_margin))
    )
    return np.any(wheel_out | body_rail, axis=1)


def plan_progress(plan: FloatArray, inputs: PlannerInput) -> FloatArray:
    """``(B,)`` straight-line distance (m) from the ego to the plan's last pose."""
    return np.linalg.norm(plan[:, -1, :2] - inputs.ego[:, :2], axis=-1)


def assess(
    inputs: PlannerInput,
    planner_plan: FloatArray,
    expert_plan: FloatArray,
    config: SafetyDriverConfig,
    frame: RouteFrame | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Instant triggers ``(B,)`` uint8 (``TTC | RED_LIGHT | CLEARANCE``) and the stall
    condition ``(B,)`` bool (the plan goes nowhere while the expert's goes), for this frame.

    ``frame``: the route frame of ``inputs`` (built here if not given; it does not change
    during a scene, so callers may keep it).
    """
    frame = frame or RouteFrame.from_input(inputs)
    bits = np.zeros(inputs.batch_size, dtype=np.uint8)
    bits |= np.where(predicted_collision(inputs, planner_plan, config), TRIGGER_TTC, 0).astype(
        np.uint8
    )
    bits |= np.where(
        red_light_violation(inputs, planner_plan, config, frame), TRIGGER_RED_LIGHT, 0
    ).astype(np.uint8)
    bits |= np.where(
        clearance_violation(inputs, planner_plan, config, frame), TRIGGER_CLEARANCE, 0
    ).astype(np.uint8)
    stalled = (plan_progress(planner_plan, inputs) < config.stall_plan_progress) & (
        plan_progress(expert_plan, inputs) >= config.expert_go_progress
    )
    return bits, stalled


# ---------------------------------------------------------------------------------------------
# State machine (pure)


@dataclass(frozen=True)
class DriverState:
    """Per bus ``(B,)``: who drives (``off``), frames since the takeover, the least frames the
    driver keeps control this time (``hold_frames``), consecutive trigger-free frames while
    off, consecutive frames of the stall condition."""

    off: np.ndarray
    off_frames: np.ndarray
    hold_frames: np.ndarray
    clear_frames: np.ndarray
    stall_frames: np.ndarray

    @classmethod
    def cruising(cls, batch_size: int) -> DriverState:
        def zeros() -> np.ndarray:
            return np.zeros(batch_size, dtype=np.int64)

        return cls(np.zeros(batch_size, dtype=bool), zeros(), zeros(), zeros(), zeros())

    @property
    def status(self) -> np.ndarray:
        return np.where(self.off, STATUS_OFF, STATUS_CRUISE).astype(np.uint8)


def advance(
    state: DriverState,
    bits: np.ndarray,
    stalled: np.ndarray,
    speed: FloatArray,
    config: SafetyDriverConfig,
    discretionary_hold: np.ndarray | None = None,
) -> tuple[DriverState, np.ndarray]:
    """One frame: the new state (its ``status`` says who drives from this frame to the next)
    and the trigger bits ``(B,)`` that held this frame (the stall bit included).

    ``discretionary_hold (B,)``: frames of a takeover the driver makes now for no trigger
    (0 = none; only cruising buses take one). Drivers do that: a feeling, a glance at the
    mirror. Short ones are the blips the mining rule drops; long ones become events the
    cloud's replay filter must reject, because the planner did nothing wrong.
    """
    # Cruising, a stall needs the bus standing for stall_time_s; while off the human keeps
    # the bus going, so the plan-vs-expert comparison alone says the planner would stall.
    condition = np.where(state.off, stalled, stalled & (speed <= config.stall_speed))
    stall_frames = np.where(condition, state.stall_frames + 1, 0)
    stall_now = np.where(state.off, condition, stall_frames >= config.frames(config.stall_time_s))
    bits = (np.asarray(bits, dtype=np.uint8) | np.where(stall_now, TRIGGER_STALL, 0)).astype(
        np.uint8
    )
    triggered = bits != TRIGGER_NONE
    hold_in = np.zeros_like(state.hold_frames) if discretionary_hold is None else discretionary_hold
    take_over = ~state.off & (triggered | (hold_in > 0))
    hold = np.where(
        take_over,
        np.where(triggered, config.frames(config.min_takeover_s), hold_in),
        state.hold_frames,
    )
    off_frames = np.where(state.off, state.off_frames + 1, 0)
    clear = np.where(state.off & ~triggered, state.clear_frames + 1, 0)
    # A discretionary takeover ends when its time is up (unless a trigger came up meanwhile:
    # then the usual trigger-free second is needed).
    need_clear = np.minimum(config.frames(config.hand_back_clear_s), np.maximum(hold, 1))
    hand_back = state.off & (off_frames >= hold) & (clear >= need_clear)
    # A trigger during a discretionary takeover makes it a full one.
    hold = np.where(
        state.off & triggered, np.maximum(hold, config.frames(config.min_takeover_s)), hold
    )
    off = (state.off & ~hand_back) | take_over
    new = replace(
        state,
        off=off,
        off_frames=np.where(off, off_frames, 0),
        hold_frames=np.where(off, hold, 0),
        clear_frames=np.where(off, clear, 0),
        stall_frames=stall_frames,
    )
    return new, bits


def draw_discretionary(
    rng: np.random.Generator, speed: FloatArray, config: SafetyDriverConfig
) -> np.ndarray:
    """``(B,)`` frames of a discretionary takeover starting this frame (0 = none): a Poisson
    process in distance driven (``discretionary_per_km``), lengths uniform in
    ``discretionary_s``. Draws the same numbers whatever the outcome, so runs stay aligned."""
    km = np.abs(np.asarray(speed, dtype=np.float64)) * config.dt / 1000.0
    fire = rng.random(km.shape) < -np.expm1(-config.discretionary_per_km * km)
    lo, hi = (config.frames(x) for x in config.discretionary_s)
    length = rng.integers(lo, hi + 1, size=km.shape)
    return np.where(fire, length, 0)


__all__ = [
    "DriverState",
    "SafetyDriverConfig",
    "advance",
    "assess",
    "clearance_violation",
    "draw_discretionary",
    "plan_progress",
    "predicted_collision",
    "red_light_violation",
]
