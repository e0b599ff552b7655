"""Stage 3, the agents in the route frame: each agent's route position, extents and speed
per prediction bin. Agents that move along the route (either way, or stand) are predicted at
constant velocity (or their current braking) in the Frenet frame, following the road; the
others (crossing, oncoming in the bus's corridor) along their heading, each bin projected
onto the route afresh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl import DT
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.helpers import travel
from dtccl.planners.route_frame import RouteFrame, cos_sin
from dtccl.sim.planner_interface import PlannerInput
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_STATIC

_FAR = 1e5  # m, where invalid agents are parked


@dataclass(frozen=True)
class Agents:
    """Agents in the route frame; ``(B, A)`` now, ``(B, A, Mt)`` per prediction bin."""

    valid: np.ndarray
    kind: np.ndarray
    follower: np.ndarray  # moves along the route, either way (or stands): Frenet prediction
    size: FloatArray  # (B, A, 2)
    xy: FloatArray  # (B, A, 2) now
    yaw: FloatArray
    speed: FloatArray
    s: FloatArray  # (B, A, Mt) centre arc length
    d: FloatArray
    e_s: FloatArray  # half extent along the route
    e_d: FloatArray  # half extent across
    v_s: FloatArray  # speed along the route
    v_d0: FloatArray  # (B, A) lateral speed now
    rel_yaw0: FloatArray  # (B, A) heading relative to the route now (pi: lane-keeping oncoming)
    accel: FloatArray  # (B, A) braking estimated from the history (<= 0)
    drift: FloatArray  # (B, A) followers' lateral metres per metre travelled


def agents_in_frame(
    inputs: PlannerInput, frame: RouteFrame, s0: FloatArray, cfg: ExpertConfig
) -> Agents:
    half_width = 0.5 * inputs.vehicle.width
    valid = np.asarray(inputs.agent_valid, dtype=bool)
    xy_raw = np.asarray(inputs.agent_xy, dtype=np.float64)
    yaw_raw = np.asarray(inputs.agent_yaw, dtype=np.float64)
    spd_raw = np.asarray(inputs.agent_speed, dtype=np.float64)
    size_raw = np.asarray(inputs.agent_size, dtype=np.float64)
    valid = (
        valid
        & np.all(np.isfinite(xy_raw), -1)
        & np.isfinite(yaw_raw)
        & np.isfinite(spd_raw)
        & np.all(np.isfinite(size_raw), -1)
    )
    xy = np.where(valid[..., None], xy_raw, _FAR)
    yaw = np.where(valid, yaw_raw, 0.0)
    speed = np.where(valid, np.maximum(spd_raw, 0.0), 0.0)
    size = np.where(valid[..., None], np.maximum(size_raw, 0.1), 0.1)
    kind = np.asarray(inputs.agent_kind)
    b, a = valid.shape
    taus = cfg.agent_bin_times()
    mt = taus.size
    if a == 0:
        z = np.zeros((b, 0, mt))
        z2 = np.zeros((b, 0))
        return Agents(
            valid, kind, valid.copy(), size, xy, yaw, speed, z, z, z, z, z, z2, z2, z2, z2
        )

    accel = _braking_from_history(inputs, valid, speed, cfg)
    s_min = s0 - 40.0
    s_max = s0 + cfg.path_samples * cfg.path_ds + 20.0
    stride = max(round(2.0 / max(float(np.median(np.diff(frame.s[0]))), 1e-3)), 1)
    guess0, seg0 = frame.nearest_segments(xy, s_min, s_max, stride=stride)
    s_now, d_now, seg_now = frame.project_segments(xy, guess0, 3, guess_segment=seg0)
    (ry,) = frame.sample_segments(s_now, seg_now, ("yaw",))
    rel0 = wrap_angle(yaw - ry)
    standing = speed < cfg.static_speed
    # Followers: near the route now and moving along it, either way (or standing): they
    # follow the road's curvature in the Frenet frame (an oncoming car on a curved road
    # stays in its lane instead of cutting across ours). Everything else is predicted in
    # Cartesian coordinates.
    near_now = np.abs(d_now) < cfg.follow_lateral
    same_way = np.abs(rel0) < cfg.follow_heading
    # Oncoming traffic follows its own lane (box taken as aligned with the route, no drift)
    # only while its width clears the bus's corridor: one
    # in or entering the corridor (crossing at a junction, head-on) is a crossing agent.
    beside = np.abs(d_now) - 0.5 * size[..., 1] > half_width + cfg.corridor_margin
    reverse = (np.abs(rel0) > np.pi - cfg.follow_heading) & beside
    follower = near_now & (same_way | reverse | standing)
    v_d0 = speed * np.sin(rel0)

    # Followers: constant velocity (or braking) in the Frenet frame, following the road;
    # the others keep their projection now, but for the moving ones (crossing, below).
    dist, spd = travel(speed[..., None], accel[..., None], taus)  # (B, A, Mt)
    rel_f = np.where(reverse, np.pi, rel0)  # oncoming traffic keeps its lane
    s_fr = s_now[..., None] + dist * np.cos(rel_f)[..., None]
    drift = np.sin(rel_f)
    d_fr = d_now[..., None] + dist * drift[..., None]
    f3 = follower[..., None]
    s = np.where(f3, s_fr, s_now[..., None])
    d = np.where(f3, d_fr, d_now[..., None])
    # Heading relative to the route per bin: constant but for the moving crossing agents;
    # box extents along / across the route and the speed along it.
    rel_const = np.where(follower, rel_f, rel0)
    cos_c, sin_c = np.cos(rel_const), np.sin(rel_const)
    c_abs, s_abs = np.abs(cos_c), np.abs(sin_c)
    e_s = np.repeat((0.5 * (size[..., 0] * c_abs + size[..., 1] * s_abs))[..., None], mt, -1)
    e_d = np.repeat((0.5 * (size[..., 0] * s_abs + size[..., 1] * c_abs))[..., None], mt, -1)
    v_s = spd * cos_c[..., None]
    # Crossing / oncoming agents: constant velocity along their heading, each bin projected
    # afresh (an agent on a road the route leaves projects nowhere useful until it comes
    # near); only those agents, gathered into a flat list with their scenario row.
    # Standing ones keep their projection now (only the moving ones are predicted).
    rows, cols = np.nonzero(valid & ~follower & (speed >= cfg.static_speed))
    if rows.size:
        out_s, out_d, out_r = _predict_crossing(
            frame, rows, xy[rows, cols], yaw[rows, cols], speed[rows, cols], accel[rows, cols],
            s_now[rows, cols], d_now[rows, cols], seg_now[rows, cols], rel0[rows, cols],
            s_min, s_max, stride, cfg,
        )  # fmt: skip
        s[rows, cols], d[rows, cols] = out_s, out_d
        cos_r, sin_r = cos_sin(out_r)
        c_abs, s_abs = np.abs(cos_r), np.abs(sin_r)
        length, width = size[rows, cols, 0][:, None], size[rows, cols, 1][:, None]
        e_s[rows, cols] = 0.5 * (length * c_abs + width * s_abs)
        e_d[rows, cols] = 0.5 * (length * s_abs + width * c_abs)
        v_s[rows, cols] = spd[rows, cols] * cos_r
    valid = valid & (np.abs(d).min(-1) < cfg.agent_lateral_range)
    return Agents(
        valid, kind, follower, size, xy, yaw, speed, s, d, e_s, e_d, v_s, v_d0, rel_f, accel, drift
    )


def _predict_crossing(
    frame: RouteFrame,
    rows: np.ndarray,
    xy: FloatArray,
    yaw: FloatArray,
    speed: FloatArray,
    accel: FloatArray,
    s_now: FloatArray,
    d_now: FloatArray,
    seg_now: np.ndarray,
    rel_now: FloatArray,
    s_min: FloatArray,
    s_max: FloatArray,
    stride: int,
    cfg: ExpertConfig,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Route-frame ``s, d`` and heading relative to the route (not wrapped: its cosine and
    sine are what is used) ``(Q, Mt)`` of ``Q`` agents
    (scenario ``rows``, now at ``xy``, ``yaw``, ...; ``seg_now`` the route segment of
    ``s_now``, -1 if not known) moving at constant velocity (or their braking) along their
    heading, per prediction bin; ``s_min, s_max (B,)`` the search window per scenario."""
    taus = cfg.agent_bin_times()
    mt = taus.size
    c_yaw = yaw
    dist_q = travel(speed[:, None], accel[:, None], taus)[0]
    # (Q, Mt, 2), x and y each contiguous (a view of (2, Q, Mt)): faster to project.
    pos_q = np.empty((2, *dist_q.shape))
    pos_q[0] = xy[:, 0, None] + np.cos(yaw)[:, None] * dist_q
    pos_q[1] = xy[:, 1, None] + np.sin(yaw)[:, None] * dist_q
    pos_q = np.moveaxis(pos_q, 0, -1)
    # A fresh coarse search for every bin at once (used where the agent was far).
    fresh, fresh_seg = frame.nearest_segments(
        pos_q[:, 1:], s_min, s_max, stride=4 * stride, rows=rows, row_windows=True
    )
    # Every bin projected from its fresh seed at once (what the loop below takes where
    # the agent was far from the route the bin before); the loop then only tracks the
    # agents that were near. The segment of each answer is kept (-1: not known) for the
    # heading lookups.
    q_rows = rows[:, None]
    out_s, out_d = (np.empty((rows.size, mt)) for _ in range(2))
    seg = np.empty((rows.size, mt), dtype=np.int64)
    out_s[:, 1:], out_d[:, 1:], seg[:, 1:] = frame.project_segments(
        pos_q[:, 1:], fresh, 3, rows=q_rows, guess_segment=fresh_seg
    )
    out_s[:, 0], out_d[:, 0], seg[:, 0] = s_now, d_now, seg_now
    # Bin by bin, an agent that was near the route the bin before is tracked: projected
    # from the previous projection moved along the route's direction; one that was far
    # keeps the fresh projection. Solved for all bins at once: every tracked bin is
    # recomputed from its predecessor's current value, then again only the bins whose
    # predecessor changed, until none did (after pass k bins <= k are final, so this is
    # exactly the bin-by-bin result, in a few passes).
    fresh_s, fresh_d, fresh_seg = out_s[:, 1:].copy(), out_d[:, 1:].copy(), seg[:, 1:].copy()
    qq, kk = np.nonzero(np.abs(out_d[:, :-1]) <= cfg.follow_lateral)
    work = qq * mt + kk + 1  # flat (agent, bin) indices, bin >= 1
    flat_s, flat_d, flat_seg = out_s.reshape(-1), out_d.reshape(-1), seg.reshape(-1)
    flat_dist = dist_q.reshape(-1)
    while work.size:
        q, k = np.divmod(work, mt)
        near = np.abs(flat_d[work - 1]) <= cfg.follow_lateral
        new_s, new_d = fresh_s[q, k - 1], fresh_d[q, k - 1]
        new_seg = fresh_seg[q, k - 1]
        tn = np.flatnonzero(near)
        if tn.size:
            wn, qn, kn = work[tn], q[tn], k[tn]
            r_prev = rel_now[qn]
            later = np.flatnonzero(kn > 1)
            if later.size:  # (only its cosine is used: not wrapped)
                (yaw_prev,) = frame.sample_segments(
                    flat_s[wn[later] - 1], flat_seg[wn[later] - 1], ("yaw",), rows=rows[qn[later]]
                )
                r_prev[later] = c_yaw[qn[later]] - yaw_prev
            step = (flat_dist[wn] - flat_dist[wn - 1]) * np.cos(r_prev)
            new_s[tn], new_d[tn], new_seg[tn] = frame.project_segments(
                pos_q[qn, kn], flat_s[wn - 1] + step, 3, rows=rows[qn]
            )
        changed = (new_s != flat_s[work]) | (new_d != flat_d[work])
        flat_seg[work] = new_seg
        work = work[changed]
        flat_s[work], flat_d[work] = new_s[changed], new_d[changed]
        work = work[(work + 1) % mt != 0] + 1  # their successors
    out_r = np.empty_like(out_s)
    out_r[:, 0] = rel_now
    (yaw_r,) = frame.sample_segments(out_s[:, 1:], seg[:, 1:], ("yaw",), rows=q_rows)
    out_r[:, 1:] = c_yaw[:, None] - yaw_r
    return out_s, out_d, out_r


def _braking_from_history(
    inputs: PlannerInput, valid: np.ndarray, speed: FloatArray, cfg: ExpertConfig
) -> FloatArray:
    """``(B, A)`` deceleration (<= 0, m/s^2) of vehicles and cyclists that are braking: the
    speed now against the speed ``brake_window`` s ago from the position history; 0 when the
    history is missing, for other kinds, or below ``brake_min`` (noise)."""
    hist = np.asarray(inputs.agent_history_xy, dtype=np.float64)
    hval = np.asarray(inputs.agent_history_valid, dtype=bool)
    b, a = valid.shape
    h = hist.shape[2] if hist.ndim == 4 else 0
    k = round(cfg.brake_window / DT)
    if h < k + 2 or a == 0:
        return np.zeros((b, a))
    i1, i0 = h - 1 - k, h - 2 - k  # a 0.1 s step around the time brake_window ago
    ok = valid & hval[..., i1] & hval[..., i0]
    step = np.where(ok[..., None], hist[..., i1, :] - hist[..., i0, :], 0.0)
    v_then = np.sqrt(np.sum(step * step, -1)) / DT
    acc = (speed - v_then) / cfg.brake_window
    vehicle_like = ~np.isin(np.asarray(inputs.agent_kind), (AGENT_PEDESTRIAN, AGENT_STATIC))
    acc = np.where(ok & vehicle_like & np.isfinite(acc), acc, 0.0)
    acc = np.where(acc < -cfg.brake_min, np.maximum(acc, -cfg.brake_max), 0.0)
    return acc
