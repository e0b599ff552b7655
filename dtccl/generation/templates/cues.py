"""Cue building blocks of the templates: where the bus is in the probe drive, the braking
it would need, scripted (open-loop) vehicles and their speed profiles, and reactive ones
coming up to a lane's end."""

from __future__ import annotations

import numpy as np

from dtccl.generation.templates.context import SceneContext
from dtccl.generation.traffic import AgentInit, lane_path_from, random_lane_walk
from dtccl.geometry import FloatArray
from dtccl.world.scenes.types import AGENT_VEHICLE


def bus_front_s(ctx: SceneContext, ego: FloatArray, around: float | None = None) -> FloatArray:
    """Route arc length of the bus's front bumper for ego states ``(F, 6)`` -> ``(F,)``
    (searched within [around - 30, around + 400] m of the route when ``around`` is given)."""
    ref = ctx.reference
    lo, hi = 0, len(ref.s)
    if around is not None:
        lo, hi = np.searchsorted(ref.s, [around - 30.0, around + 400.0])
    rxy, ryaw, rs = ref.xy[lo:hi], ref.yaw[lo:hi], ref.s[lo:hi]
    xy = ego[:, :2]
    d2 = np.sum((rxy[None, :, :] - xy[:, None, :]) ** 2, axis=-1)  # (F, N)
    i = np.argmin(d2, axis=1)
    tangent = np.stack([np.cos(ryaw[i]), np.sin(ryaw[i])], -1)
    return rs[i] + np.sum((xy - rxy[i]) * tangent, -1) + ctx.vehicle.front_offset


def first_frame(condition: np.ndarray, lo: int) -> int | None:
    """The first frame ``>= lo`` where ``condition (F,)`` holds, or None."""
    hit = np.nonzero(condition[lo:])[0]
    return int(lo + hit[0]) if len(hit) else None


def required_decel(v: FloatArray, distance: FloatArray) -> FloatArray:
    """Constant deceleration (m/s^2) that stops from speed ``v`` within ``distance`` m."""
    return np.asarray(v) ** 2 / (2.0 * np.maximum(distance, 0.1))


def scripted_vehicle(
    xy: FloatArray,
    size: tuple[float, float],
    *,
    role: str,
    valid: np.ndarray | None = None,
    dt: float,
) -> AgentInit:
    """An open-loop vehicle (it replays its script in both replay modes, like nuPlan's
    pedestrians) following positions ``xy (T, 2)``; heading and speed from the motion."""
    d = np.diff(xy, axis=0)
    step = np.linalg.norm(d, axis=1)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    # Standing still keeps the last heading.
    for k in range(1, len(yaw)):
        if step[k] < 1e-4:
            yaw[k] = yaw[k - 1]
    yaw = np.concatenate([yaw, yaw[-1:]])
    speed = np.concatenate([step, step[-1:]]) / dt
    return AgentInit(
        kind=AGENT_VEHICLE,
        size=size,
        reactive=False,
        role=role,
        script_xy=xy,
        script_yaw=yaw,
        script_speed=speed,
        script_valid=np.ones(len(xy), bool) if valid is None else valid,
    )


def speed_profile(
    t: FloatArray, v0: float, t_brake: float, decel: float, v_end: float
) -> tuple[FloatArray, FloatArray]:
    """Distance and speed ``(T,)`` of a car at ``v0`` that brakes at ``decel`` from
    ``t_brake`` until it reaches ``v_end``, then holds it."""
    t_stop = t_brake + max(v0 - v_end, 0.0) / max(decel, 1e-6)
    v = np.where(t < t_brake, v0, np.maximum(v0 - decel * (t - t_brake), v_end))
    tb = np.clip(t, None, t_brake)
    tm = np.clip(t, t_brake, t_stop) - t_brake
    dist = v0 * tb + v0 * tm - 0.5 * decel * tm**2 + v_end * np.maximum(t - t_stop, 0.0)
    return dist, v


def smoothstep(u: FloatArray) -> FloatArray:
    """``3 u^2 - 2 u^3`` of ``u`` clipped to ``[0, 1]``."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def vehicle_before_lane_end(
    ctx: SceneContext,
    lane_id: str,
    distance: float,
    speed: float,
    rng: np.random.Generator,
    role: str = "traffic",
) -> AgentInit | None:
    """A vehicle (``role``) ``distance`` m before the end of ``lane_id`` (walking back through
    predecessors when the lane is short), driving straight on at ``speed``."""
    chain = [lane_id]
    remaining = distance - ctx.road_map.lane(lane_id).length
    while remaining > 0:
        preds = [p for p in ctx.road_map.lane(chain[0]).predecessors if p in ctx.road_map.lanes]
        if not preds:
            break
        chain.insert(0, preds[0])
        remaining -= ctx.road_map.lanes[preds[0]].length
    start = max(-remaining, 0.0)
    walk = random_lane_walk(ctx.road_map, lane_id, 200.0, rng, prefer="straight")
    path = lane_path_from(ctx.road_map, chain[:-1] + walk, start_s=start)
    if path.length < 20.0:
        return None
    lane = ctx.road_map.lane(lane_id)
    return AgentInit(
        kind=0,
        size=(4.6, 1.9),
        path=path,
        v0=speed,
        desired_speed=max(speed, lane.speed_limit * 0.9),
        role=role,
    )
