"""Scene editing for the augmentation: crops, agent rows, the ego's state and plan.

Every variant of a clip frame is a ``Scenario`` made with ``dataclasses.replace``, so it can
be validated, rendered, saved and replayed like any other. The frame is cropped to
``history + 1 + 80`` frames with "now" at ``history_steps``: every variant of every clip has
the same time axis, so thousands of them batch into one ``ScenarioBatch``, and
``Simulator.reset(variants)`` at their ``history_steps`` gives exactly the ``PlannerInput``
the features are built from. After "now" the ego's log holds the variant's plan (the label
of an anchor or positive, the candidate judged unsafe for a negative), so a replay or a
picture shows it; nothing after "now" reaches the features.

Poses are rear-axle ``[x, y, yaw]``; perturbations ``(δx, δy, δψ, δv)`` are in the ego frame
(x forward, y left), so ``δy`` is a lateral offset whatever the heading.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.vehicle import VehicleParams
from dtccl.world.scenes.types import (
    EGO_A,
    EGO_STATE_DIM,
    EGO_STEER,
    EGO_V,
    EGO_X,
    EGO_Y,
    EGO_YAW,
    AgentBehavior,
    AgentTracks,
    Scenario,
)

FUTURE_FRAMES = TRAJECTORY_STEPS  # frames kept after "now": one full plan


def crop(scenario: Scenario, frame: int, history: int, new_id: str) -> Scenario:
    """``scenario`` around ``frame``: frames ``[frame - history, frame + 80]``, "now" at
    ``history``. Frames before the log repeat its first (agents invalid there), frames past
    its end repeat its last (agents invalid, lights held)."""
    t = scenario.num_frames
    idx = np.arange(frame - history, frame + FUTURE_FRAMES + 1)
    outside = (idx < 0) | (idx > t - 1)
    idx = np.clip(idx, 0, t - 1)
    ag = scenario.agents
    agents = replace(
        ag,
        xy=ag.xy[:, idx],
        yaw=ag.yaw[:, idx],
        speed=ag.speed[:, idx],
        valid=ag.valid[:, idx] & ~outside[None, :],
    )
    return replace(
        scenario,
        id=new_id,
        ego_log=scenario.ego_log[idx].copy(),
        agents=agents,
        light_states=scenario.light_states[:, idx],
        history_steps=history,
    )


def select_agents(scenario: Scenario, keep: np.ndarray) -> Scenario:
    """``scenario`` with only the agents where ``keep (A,)`` is True (tracks and behaviour
    alike). The kept agents' tracks, paths and timing are untouched."""
    keep = np.asarray(keep, dtype=bool)
    ag, be = scenario.agents, scenario.behavior
    agents = AgentTracks(
        ids=tuple(i for i, k in zip(ag.ids, keep, strict=True) if k),
        kind=ag.kind[keep],
        size=ag.size[keep],
        xy=ag.xy[keep],
        yaw=ag.yaw[keep],
        speed=ag.speed[keep],
        valid=ag.valid[keep],
    )
    behavior = AgentBehavior(
        path_xy=be.path_xy[keep],
        path_len=be.path_len[keep],
        desired_speed=be.desired_speed[keep],
        reactive=be.reactive[keep],
        stop_s=be.stop_s[keep],
        stop_light=be.stop_light[keep],
        yield_s=be.yield_s[keep],
    )
    return replace(scenario, agents=agents, behavior=behavior)


def append_agent(
    scenario: Scenario,
    agent_id: str,
    kind: int,
    size: tuple[float, float],
    xy: FloatArray,
    yaw: FloatArray,
    speed: FloatArray,
) -> Scenario:
    """``scenario`` with one more agent, valid at every frame, following the track
    ``xy (T, 2)``, ``yaw (T,)``, ``speed (T,)``. It is scripted (no IDM path: it replays its
    track in reactive runs too, like the templates' scripted agents)."""
    ag, be = scenario.agents, scenario.behavior
    t = scenario.num_frames
    p = be.path_xy.shape[1]
    k = be.stop_s.shape[1]
    agents = AgentTracks(
        ids=(*ag.ids, agent_id),
        kind=np.append(ag.kind, np.asarray(kind, dtype=ag.kind.dtype)),
        size=np.concatenate([ag.size.reshape(-1, 2), np.asarray([size], dtype=np.float64)]),
        xy=np.concatenate([ag.xy.reshape(-1, t, 2), np.asarray(xy, dtype=np.float64)[None]]),
        yaw=np.concatenate([ag.yaw.reshape(-1, t), np.asarray(yaw, dtype=np.float64)[None]]),
        speed=np.concatenate([ag.speed.reshape(-1, t), np.asarray(speed, dtype=np.float64)[None]]),
        valid=np.concatenate([ag.valid.reshape(-1, t), np.ones((1, t), dtype=bool)]),
    )
    behavior = AgentBehavior(
        path_xy=np.concatenate([be.path_xy.reshape(-1, p, 2), np.zeros((1, p, 2))]),
        path_len=np.append(be.path_len, np.asarray(0, dtype=be.path_len.dtype)),
        desired_speed=np.append(be.desired_speed, float(np.max(speed))),
        reactive=np.append(be.reactive, False),
        stop_s=np.concatenate([be.stop_s.reshape(-1, k), np.full((1, k), np.nan)]),
        stop_light=np.concatenate(
            [be.stop_light.reshape(-1, k), np.full((1, k), -1, dtype=be.stop_light.dtype)]
        ),
        yield_s=np.append(be.yield_s, np.nan),
    )
    return replace(scenario, agents=agents, behavior=behavior)


def states_from_poses(
    ego_now: FloatArray, poses: FloatArray, vehicle: VehicleParams, dt: float = DT
) -> FloatArray:
    """Full ego states ``(K, 6)`` along rear-axle ``poses (K, 3)`` that start from
    ``ego_now (6,)``: speed along the heading and acceleration by finite differences,
    steering from the curvature (``atan(wheelbase · yaw rate / v)``, 0 when standing)."""
    ego_now = np.asarray(ego_now, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    path = np.concatenate([ego_now[None, :3], poses[:, :3]])
    step = np.diff(path[:, :2], axis=0)
    heading = path[:-1, 2]
    v = (step[:, 0] * np.cos(heading) + step[:, 1] * np.sin(heading)) / dt
    a = np.diff(np.concatenate([[ego_now[EGO_V]], v])) / dt
    yaw_rate = wrap_angle(np.diff(path[:, 2])) / dt
    moving = np.abs(v) > 0.3
    curvature = np.where(moving, yaw_rate / np.where(moving, v, 1.0), 0.0)
    steer = np.clip(np.arctan(vehicle.wheelbase * curvature), -vehicle.max_steer, vehicle.max_steer)
    out = np.empty((len(poses), EGO_STATE_DIM))
    out[:, EGO_X], out[:, EGO_Y], out[:, EGO_YAW] = poses[:, 0], poses[:, 1], poses[:, 2]
    out[:, EGO_V], out[:, EGO_A], out[:, EGO_STEER] = v, a, steer
    return out


def with_plan(scenario: Scenario, plan: FloatArray, vehicle: VehicleParams) -> Scenario:
    """``scenario`` whose ego log after "now" follows ``plan (80, 3)`` (from the ego now)."""
    h = scenario.history_steps
    log = scenario.ego_log.copy()
    future = states_from_poses(log[h], plan, vehicle, scenario.dt)
    n = min(len(future), len(log) - h - 1)
    log[h + 1 : h + 1 + n] = future[:n]
    return replace(scenario, ego_log=log)


def moved_pose(pose: FloatArray, delta: FloatArray) -> FloatArray:
    """Pose ``(3,)`` moved by ``delta = (δx, δy, δψ, ...)`` in its own frame."""
    x, y, yaw = pose[:3]
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            x + delta[0] * c - delta[1] * s,
            y + delta[0] * s + delta[1] * c,
            wrap_angle(yaw + delta[2]),
        ]
    )


def transport(poses: FloatArray, old: FloatArray, new: FloatArray) -> FloatArray:
    """Poses ``(..., 3)`` carried rigidly from a frame at pose ``old (3,)`` to one at
    ``new (3,)``: the same motion, started somewhere else."""
    poses = np.asarray(poses, dtype=np.float64)
    dyaw = new[2] - old[2]
    c, s = np.cos(dyaw), np.sin(dyaw)
    dx, dy = poses[..., 0] - old[0], poses[..., 1] - old[1]
    out = np.array(poses, copy=True)
    out[..., 0] = new[0] + c * dx - s * dy
    out[..., 1] = new[1] + s * dx + c * dy
    out[..., 2] = wrap_angle(poses[..., 2] + dyaw)
    return out


def perturb_ego(scenario: Scenario, delta: FloatArray) -> Scenario:
    """The ego now moved by ``delta = (δx, δy, δψ, δv)`` (ego frame; speed floored at 0).

    The history is carried along rigidly, so the bus arrives at its new pose with its new
    heading without a jump (the features read only the ego now, the pictures the whole
    track). ``a`` and ``steer`` are kept."""
    h = scenario.history_steps
    log = scenario.ego_log.copy()
    old = log[h, :3].copy()
    new = moved_pose(old, np.asarray(delta, dtype=np.float64))
    log[: h + 1, :3] = transport(log[: h + 1, :3], old, new)
    log[h, EGO_V] = max(0.0, log[h, EGO_V] + float(delta[3]))
    return replace(scenario, ego_log=log)


def invert_light(scenario: Scenario, row: int, from_state: int, to_state: int) -> Scenario:
    """``scenario`` with light ``row``'s ``from_state`` frames set to ``to_state``."""
    lights = scenario.light_states.copy()
    lights[row] = np.where(lights[row] == from_state, to_state, lights[row])
    return replace(scenario, light_states=lights)


__all__ = [
    "FUTURE_FRAMES",
    "append_agent",
    "crop",
    "invert_light",
    "moved_pose",
    "perturb_ego",
    "select_agents",
    "states_from_poses",
    "transport",
    "with_plan",
]
