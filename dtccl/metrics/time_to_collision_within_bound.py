"""``time_to_collision_within_bound``: weight 5.

At every frame ``t``:

- ``TTC_t = 0`` if an at-fault collision starts at ``t`` (``no_ego_at_fault_collisions``);
- else ``TTC_t = inf`` if the ego speed ``|v_t| <= ttc_stopped_speed``;
- else the ego footprint and each considered track box are moved at constant velocity (ego:
  ``v_t`` along its yaw, signed, so a reversing ego is projected backwards; track:
  ``speed`` along its yaw, 0 for static objects), boxes keeping their heading, at
  ``k * ttc_step`` for ``k = 1 .. round(ttc_horizon / ttc_step)``;
  ``TTC_t`` = the first such time at which a projected pair overlaps (SAT, touching is not
  overlap), ``inf`` if none does.

Considered tracks at ``t`` (nuPlan's rule): valid at ``t``, not already collided with (first
overlap at or before ``t``), and either ahead (relative angle from the rear axle
< ``ahead_angle_deg`` = 30 deg) or, when the ego is not within its lane(s) or is in an
intersection, anywhere but behind (relative angle <= 150 deg).

Value: 1 if ``TTC_t > ttc_least_min`` at every frame, else 0.
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.common import agent_xy_clean, rect_overlap, relative_angle
from dtccl.metrics.config import (
    DEFAULT_THRESHOLDS,
    TIME_TO_COLLISION_WITHIN_BOUND,
    MetricThresholds,
)
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext
from dtccl.metrics.no_ego_at_fault_collisions import find_collisions
from dtccl.world.scenes.types import AGENT_STATIC, EGO_V, EGO_YAW


def _pair_ttc(
    inp: MetricInput,
    ctx: EgoMapContext,
    th: MetricThresholds,
    a_idx: np.ndarray,
    t_idx: np.ndarray,
) -> np.ndarray:
    """First projected overlap time ``(P,)`` of each (track, frame) pair, ``inf`` if none.

    Both boxes move at constant velocity, so only the relative motion matters: the track box
    is shifted by ``tau * (v_track - v_ego)`` against the ego footprint held at frame ``t``.
    Pairs whose circumscribed circles never meet are skipped; for the others the
    separating-axis test of the two rectangles needs only the centre offsets
    (``rect_overlap``), at every step.
    """
    ego = inp.ego_states[t_idx]
    n_steps = round(th.ttc_horizon / th.ttc_step)
    tau = np.arange(1, n_steps + 1) * th.ttc_step  # (K,) s
    v_e = ego[:, EGO_V]
    vel_e = np.stack([v_e * np.cos(ego[:, EGO_YAW]), v_e * np.sin(ego[:, EGO_YAW])], -1)
    static = inp.agent_kind[a_idx] == AGENT_STATIC
    v_a = np.where(static, 0.0, inp.agent_speed[a_idx, t_idx])
    yaw_a = inp.agent_yaw[a_idx, t_idx]
    vel_a = np.stack([v_a * np.cos(yaw_a), v_a * np.sin(yaw_a)], -1)
    rel_v = vel_a - vel_e  # (P, 2) m/s
    rel_c = inp.agent_xy[a_idx, t_idx] - ctx.center_xy[t_idx]  # (P, 2)
    veh = inp.vehicle
    hl_a, hw_a = 0.5 * inp.agent_size[a_idx, 0], 0.5 * inp.agent_size[a_idx, 1]
    # Circumscribed circles: a pair can only overlap if they come closer than the sum of
    # radii at some tau in [0, horizon] (closest approach of the relative straight motion).
    radius = 0.5 * np.hypot(veh.length, veh.width) + np.hypot(hl_a, hw_a)
    speed2 = np.einsum("pi,pi->p", rel_v, rel_v)
    closest = np.clip(
        -np.einsum("pi,pi->p", rel_c, rel_v) / np.maximum(speed2, 1e-12), 0.0, tau[-1]
    )
    near = np.linalg.norm(rel_c + closest[:, None] * rel_v, axis=1) < radius
    out = np.full(len(a_idx), np.inf)
    if not near.any():
        return out
    rel = rel_c[near, None] + tau[None, :, None] * rel_v[near, None]  # (P', K, 2)
    hit = rect_overlap(
        rel,
        ego[near, EGO_YAW, None],
        (0.5 * veh.length, 0.5 * veh.width),
        yaw_a[near, None],
        (hl_a[near, None], hw_a[near, None]),
    )  # (P', K)
    out[near] = np.where(hit.any(axis=1), tau[np.argmax(hit, axis=1)], np.inf)
    return out


def time_to_collision(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> np.ndarray:
    """Per-frame TTC ``(T,)`` in seconds (``inf`` = no projected collision)."""
    t_n = inp.num_frames
    ttc = np.full(t_n, np.inf)
    ego = inp.ego_states
    events = find_collisions(inp, ctx, th)
    at_fault_frames = np.array(sorted({e.frame for e in events if e.at_fault}), dtype=np.int64)
    moving = np.abs(ego[:, EGO_V]) > th.ttc_stopped_speed  # (T,)
    moving[at_fault_frames] = False

    a_n = inp.num_agents
    if a_n and moving.any():
        frames = np.arange(t_n)
        collided_since = np.full(a_n, t_n, dtype=np.int64)
        for e in events:
            collided_since[e.agent] = e.frame
        xy = agent_xy_clean(inp)  # (A, T, 2)
        angle = relative_angle(ego[None], xy)  # (A, T)
        ahead = angle < np.deg2rad(th.ahead_angle_deg)
        not_behind = angle <= np.deg2rad(th.behind_angle_deg)
        loose = ~ctx.within_lanes | ctx.in_intersection  # (T,)
        consider = (
            inp.agent_valid
            & moving[None]
            & (collided_since[:, None] > frames[None])
            & (ahead | (loose[None] & not_behind))
        )
        a_idx, t_idx = np.nonzero(consider)  # (P,) candidate (track, frame) pairs
        if len(a_idx):
            ttc_pair = _pair_ttc(inp, ctx, th, a_idx, t_idx)
            np.minimum.at(ttc, t_idx, ttc_pair)
    ttc[at_fault_frames] = 0.0
    return ttc


def time_to_collision_within_bound(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """1 if the constant-velocity TTC exceeds ``th.ttc_least_min`` at every frame (module
    docstring)."""
    ttc = time_to_collision(inp, ctx, th)
    low = np.nonzero(~(ttc > th.ttc_least_min))[0]
    return MetricResult(
        TIME_TO_COLLISION_WITHIN_BOUND,
        0.0 if len(low) else 1.0,
        True,
        {
            "min_ttc": float(ttc.min()) if np.isfinite(ttc.min()) else None,  # None: inf
            "first_violation_frame": int(low[0]) if len(low) else None,
            "frames_below_bound": len(low),
        },
    )
