"""Reactive traffic: IDM vehicles that follow their lane paths, stop for red lights and yield.

Pure, batched functions over ``(B, A)`` agents. An agent's state is its arc length ``s``
along its own path (uniformly sampled every ``PATH_STEP`` m) and its speed ``v``; the box
centre and heading are read off the path. Obstacles are every other agent (any kind) and the
ego bus: one counts as a leader when its body lies on the agent's path ahead, inside the
agent's corridor; crossing traffic that physically occupies the path is therefore also
respected.

IDM (Treiber): ``a = a_max [1 - (v / v0)^4 - (s* / gap)^2]`` with
``s* = s0 + v T + v dv / (2 sqrt(a_max b))``; defaults from nuPlan's reactive agents
(``shared/ANCHORS.md`` §2): s0 = 1 m, T = 1.5 s, a_max = 1.0, b = 2.0 m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.world.map.types import LIGHT_RED, LIGHT_YELLOW
from dtccl.world.scenes.types import AGENT_BICYCLE, AGENT_VEHICLE, PATH_STEP


@dataclass(frozen=True)
class IDMParams:
    min_gap: float = 1.0  # s0, m
    headway: float = 1.5  # T, s
    max_accel: float = 1.0  # a_max, m/s^2
    comfort_decel: float = 2.0  # b, m/s^2
    max_decel: float = 6.0  # emergency braking bound, m/s^2
    lookahead: float = 48.0  # m of path searched for leaders
    lookahead_step: float = 2.0  # m between path probe points
    lateral_margin: float = 0.4  # m added to half widths for the corridor test
    candidates: int = 6  # nearest obstacles per agent given the exact corridor test
    yield_radius: float = 40.0  # m around a yield point where approaching traffic matters
    yield_speed: float = 1.0  # m/s: slower vehicles do not block a yielding agent


def path_pose(
    path_xy: FloatArray, path_len: np.ndarray, s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Pose on uniformly sampled paths: ``path_xy (..., P, 2)``, ``s (...)`` -> xy, yaw.

    Past the path's end the pose is extrapolated along the last segment.
    """
    last = np.maximum(path_len - 1, 1)
    f = s / PATH_STEP
    i0 = np.clip(np.floor(f).astype(np.int64), 0, last - 1)
    frac = (f - i0)[..., None]
    p0 = np.take_along_axis(path_xy, i0[..., None, None].repeat(2, -1), axis=-2)[..., 0, :]
    p1 = np.take_along_axis(path_xy, (i0 + 1)[..., None, None].repeat(2, -1), axis=-2)[..., 0, :]
    seg = p1 - p0
    xy = p0 + frac * seg
    yaw = np.arctan2(seg[..., 1], seg[..., 0])
    return xy, yaw


def idm_accel(
    v: FloatArray, v0: FloatArray, gap: FloatArray, dv: FloatArray, p: IDMParams
) -> FloatArray:
    """IDM acceleration (m/s^2). ``gap`` is bumper to bumper (inf = free road)."""
    v0 = np.maximum(v0, 0.1)
    s_star = p.min_gap + np.maximum(
        0.0, v * p.headway + v * dv / (2.0 * np.sqrt(p.max_accel * p.comfort_decel))
    )
    interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    a = p.max_accel * (1.0 - (v / v0) ** 4 - interaction)
    return np.clip(a, -p.max_decel, p.max_accel)


def _point_segment_distance(pts: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points ``(..., 2)`` to segments ``a``-``b`` ``(..., 2)`` (broadcast)."""
    abx, aby = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    px, py = pts[..., 0] - a[..., 0], pts[..., 1] - a[..., 1]
    t = np.clip((px * abx + py * aby) / np.maximum(abx * abx + aby * aby, 1e-9), 0.0, 1.0)
    dx, dy = px - t * abx, py - t * aby
    return np.sqrt(dx * dx + dy * dy)


@dataclass(frozen=True)
class Obstacles:
    """Everything an agent may have to stop for, ``O`` per scenario.

    ``xy (B, O, 2)`` centre, ``yaw``, ``speed``, ``length``, ``width``, ``valid (B, O)``;
    ``is_vehicle (B, O)`` marks vehicles (and the ego) for yielding decisions.
    """

    xy: FloatArray
    yaw: FloatArray
    speed: FloatArray
    length: FloatArray
    width: FloatArray
    valid: np.ndarray
    is_vehicle: np.ndarray


def idm_step(
    *,
    s: FloatArray,
    v: FloatArray,
    active: np.ndarray,
    path_xy: FloatArray,
    path_len: np.ndarray,
    desired_speed: FloatArray,
    length: FloatArray,
    width: FloatArray,
    stop_s: FloatArray,
    stop_state: np.ndarray,
    yield_s: FloatArray,
    obstacles: Obstacles,
    self_index: np.ndarray,
    dt: float,
    params: IDMParams,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One IDM step for ``(B, A)`` agents; returns new ``(s, v, accel)``.

    ``stop_s / stop_state (B, A, K)``: stop lines on each path with their current light;
    ``self_index (B, A)`` is each agent's own row in ``obstacles`` (-1 if none), so an agent
    never follows itself. Inactive agents keep their state.
    """
    b, a = s.shape
    front = s + length / 2.0
    # Probe points along each agent's path ahead of its front bumper: (B, A, M, 2).
    offsets = np.arange(0.0, params.lookahead, params.lookahead_step)
    probe_s = front[..., None] + offsets
    probe_xy, _ = path_pose(path_xy[:, :, None], path_len[..., None], probe_s)
    probe_xy = probe_xy.reshape(b, a, len(offsets), 2)
    _, probe_yaw = path_pose(path_xy, path_len, front)

    # Candidates: the few obstacles nearest to the probe path (centre distance to every 4th
    # probe), so the exact corridor test below runs on (B, A, K, M) instead of (B, A, O, M).
    o = obstacles.valid.shape[1]
    not_self = np.arange(o)[None, None, :] != self_index[..., None]
    usable = obstacles.valid[:, None, :] & not_self  # (B, A, O)
    coarse = probe_xy[:, :, None, ::4, :] - obstacles.xy[:, None, :, None, :]
    near = np.sqrt(np.min(np.sum(coarse * coarse, -1), -1))  # (B, A, O)
    near = np.where(usable, near, np.inf)
    k = min(o, params.candidates)
    cand = (
        np.argpartition(near, k - 1, axis=-1)[..., :k]
        if k < o
        else np.broadcast_to(np.arange(o), near.shape)
    )
    cand_ok = np.take_along_axis(near, cand, -1) < params.lookahead + 20.0  # (B, A, K)

    def gather(x: np.ndarray) -> np.ndarray:  # (B, O, ...) -> (B, A, K, ...)
        idx = cand.reshape(b, a * k)
        extra = x.shape[2:]
        idx = idx.reshape(b, a * k, *([1] * len(extra)))
        out = np.take_along_axis(x, np.broadcast_to(idx, (b, a * k, *extra)), 1)
        return out.reshape(b, a, k, *extra)

    c_xy, c_yaw = gather(obstacles.xy), gather(obstacles.yaw)
    c_len, c_wid, c_spd = gather(obstacles.length), gather(obstacles.width), gather(obstacles.speed)
    # Obstacle long axis as a segment, so a 12 m bus blocks along its whole length.
    half = np.maximum(c_len - c_wid, 0.0) / 2.0
    axis = np.stack([np.cos(c_yaw), np.sin(c_yaw)], -1) * half[..., None]  # (B, A, K, 2)
    seg_a = (c_xy - axis)[..., None, :]  # (B, A, K, 1, 2)
    seg_b = (c_xy + axis)[..., None, :]
    dist = _point_segment_distance(probe_xy[:, :, None], seg_a, seg_b)  # (B, A, K, M)
    tol = (width[..., None] + c_wid) / 2.0 + params.lateral_margin
    hit = (dist < tol[..., None]) & cand_ok[..., None]
    any_hit = hit.any(-1)  # (B, A, K)
    first = np.argmax(hit, axis=-1)
    # Gap to the obstacle's near end: the probe that first touches it, minus the part of the
    # obstacle's body (up to its half width) that reaches toward the agent.
    gap_o = np.where(any_hit, offsets[first] - c_wid / 2.0, np.inf)
    gap_o = np.maximum(gap_o, 0.0)
    rel = np.cos(c_yaw - probe_yaw[..., None])
    lead_speed_o = np.maximum(c_spd * rel, 0.0)
    lead = np.argmin(gap_o, axis=-1)  # (B, A)
    gap = np.take_along_axis(gap_o, lead[..., None], -1)[..., 0]
    lead_v = np.take_along_axis(lead_speed_o, lead[..., None], -1)[..., 0]

    # Red (and yellow, when there is room to stop comfortably) lights: a stopped obstacle at
    # the stop line.
    to_line = stop_s - front[..., None]
    brake_dist = v[..., None] ** 2 / (2.0 * params.comfort_decel * 1.5)
    must_stop = (stop_state == LIGHT_RED) | ((stop_state == LIGHT_YELLOW) & (to_line > brake_dist))
    must_stop &= np.isfinite(stop_s) & (to_line > -0.5)
    line_gap = np.where(must_stop, np.maximum(to_line, 0.0), np.inf).min(-1)
    use_line = line_gap < gap
    gap = np.where(use_line, line_gap, gap)
    lead_v = np.where(use_line, 0.0, lead_v)

    # Yield points (unprotected turns): wait while a vehicle approaches the yield point.
    yield_xy, _ = path_pose(path_xy, path_len, np.nan_to_num(yield_s, nan=0.0))
    rel_xy = yield_xy[:, :, None, :] - obstacles.xy[:, None, :, :]  # (B, A, O, 2)
    d_yield = np.linalg.norm(rel_xy, axis=-1)
    heading = np.stack([np.cos(obstacles.yaw), np.sin(obstacles.yaw)], -1)[:, None]
    closing = np.sum(rel_xy * heading, -1) / np.maximum(d_yield, 1e-6) * obstacles.speed[:, None]
    blocking = (
        obstacles.is_vehicle[:, None]
        & obstacles.valid[:, None]
        & not_self
        & (d_yield < params.yield_radius)
        & (closing > params.yield_speed)
    ).any(-1)
    to_yield = yield_s - front
    wait = np.isfinite(yield_s) & (to_yield > -0.5) & blocking
    yield_gap = np.where(wait, np.maximum(to_yield, 0.0), np.inf)
    use_yield = yield_gap < gap
    gap = np.where(use_yield, yield_gap, gap)
    lead_v = np.where(use_yield, 0.0, lead_v)

    acc = idm_accel(v, desired_speed, gap, v - lead_v, params)
    v_new = np.maximum(v + acc * dt, 0.0)
    s_new = s + 0.5 * (v + v_new) * dt
    acc = (v_new - v) / dt
    return (
        np.where(active, s_new, s),
        np.where(active, v_new, v),
        np.where(active, acc, 0.0),
    )


VEHICLE_KINDS = (AGENT_VEHICLE, AGENT_BICYCLE)
