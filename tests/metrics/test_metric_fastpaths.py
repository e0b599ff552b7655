"""Fast paths checked against simple reference implementations."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from metric_scenes import DT, agent, make_input, two_lane_road
from scipy.signal import savgol_filter

from dtccl.geometry import box_corners, boxes_overlap
from dtccl.metrics import build_context, evaluate_run
from dtccl.metrics.common import rect_overlap, relative_angle, savgol
from dtccl.metrics.no_ego_at_fault_collisions import find_collisions
from dtccl.metrics.time_to_collision_within_bound import time_to_collision
from dtccl.vehicle import footprint_corners
from dtccl.world.scenes.types import AGENT_STATIC, AGENT_VEHICLE

finite = st.floats(-20.0, 20.0, allow_nan=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
size = st.floats(0.3, 12.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(finite, finite, angle, size, size, angle, size, size)
def test_rect_overlap_equals_boxes_overlap(dx, dy, ya, la, wa, yb, lb, wb):
    a = box_corners(np.array(0.0), np.array(0.0), np.array(ya), np.array(la), np.array(wa))
    b = box_corners(np.array(dx), np.array(dy), np.array(yb), np.array(lb), np.array(wb))
    want = bool(boxes_overlap(a, b))
    got = bool(rect_overlap(np.array([dx, dy]), ya, (la / 2, wa / 2), yb, (lb / 2, wb / 2)))
    if want != got:  # only a touching configuration may differ by rounding
        gap = min(
            abs(np.abs(dx * np.cos(u) + dy * np.sin(u)) - r)
            for u, r in _axes(ya, la, wa, yb, lb, wb)
        )
        assert gap < 1e-9


def _axes(ya, la, wa, yb, lb, wb):
    out = []
    for u in (ya, ya + np.pi / 2, yb, yb + np.pi / 2):
        r = 0.0
        for y, hl, hw in ((ya, la / 2, wa / 2), (yb, lb / 2, wb / 2)):
            r += hl * abs(np.cos(u - y)) + hw * abs(np.sin(u - y))
        out.append((u, r))
    return out


def test_savgol_odd_windows_equal_scipy_interp():
    x = np.random.default_rng(1).normal(size=40)
    for w, p, d in ((5, 2, 1), (5, 3, 2), (15, 2, 1), (9, 2, 0)):
        np.testing.assert_allclose(
            savgol(x, w, p, deriv=d, delta=DT),
            savgol_filter(x, w, p, deriv=d, delta=DT, mode="interp"),
            atol=1e-9,
        )


def _reference_ttc(inp, ctx, th_ahead=30.0, th_behind=150.0, horizon=3.0, step=0.1):
    """nuPlan's loop: per frame, per considered track, per step, corner-based SAT."""
    t_n = inp.num_frames
    events = find_collisions(inp, ctx)
    collided_at = {e.agent: e.frame for e in events}
    at_fault = {e.frame for e in events if e.at_fault}
    out = np.full(t_n, np.inf)
    for t in range(t_n):
        if t in at_fault:
            out[t] = 0.0
            continue
        yaw, v = inp.ego_states[t, 2:4]
        if abs(v) <= 5e-3:
            continue
        loose = (not ctx.within_lanes[t]) or ctx.in_intersection[t]
        for a in range(inp.num_agents):
            if not inp.agent_valid[a, t] or collided_at.get(a, t_n) <= t:
                continue
            ang = relative_angle(inp.ego_states[t], inp.agent_xy[a, t])
            if not (ang < np.deg2rad(th_ahead) or (loose and ang <= np.deg2rad(th_behind))):
                continue
            sp = 0.0 if inp.agent_kind[a] == AGENT_STATIC else inp.agent_speed[a, t]
            ya = inp.agent_yaw[a, t]
            tau = np.arange(1, round(horizon / step) + 1) * step  # (K,) all steps at once
            ego = np.repeat(inp.ego_states[t][None], len(tau), axis=0)
            ego[:, 0] += v * np.cos(yaw) * tau
            ego[:, 1] += v * np.sin(yaw) * tau
            eb = footprint_corners(ego, inp.vehicle)  # (K, 4, 2)
            cx = inp.agent_xy[a, t, 0] + sp * np.cos(ya) * tau
            cy = inp.agent_xy[a, t, 1] + sp * np.sin(ya) * tau
            one = np.ones_like(tau)
            ab = box_corners(
                cx, cy, ya * one, inp.agent_size[a, 0] * one, inp.agent_size[a, 1] * one
            )
            hit = boxes_overlap(eb, ab)
            if hit.any():
                out[t] = min(out[t], tau[np.argmax(hit)])
    return out


def test_ttc_matches_reference_loop():
    rng = np.random.default_rng(3)
    road = two_lane_road()
    t_n = 40
    t = np.arange(t_n) * DT
    ego = np.zeros((t_n, 6))
    ego[:, 0] = 8.0 * t
    ego[:, 1] = 1.2 * np.sin(0.8 * t)  # weaves across the lane line now and then
    ego[:, 2] = np.arctan2(0.96 * np.cos(0.8 * t), 8.0)
    ego[:, 3] = 8.0
    agents = []
    for i in range(12):
        kind = AGENT_STATIC if i % 4 == 3 else AGENT_VEHICLE
        sp = 0.0 if kind == AGENT_STATIC else rng.uniform(0.0, 12.0)
        yaw = rng.uniform(-0.6, 0.6) + (np.pi if i % 3 == 0 else 0.0)
        x0, y0 = rng.uniform(-10, 80), rng.uniform(-3, 6)
        g = agent(t_n, x0 + sp * np.cos(yaw) * t, y0 + sp * np.sin(yaw) * t, yaw, sp, kind=kind)
        g["valid"][rng.integers(0, t_n) :] = i % 5 != 0  # some tracks vanish
        agents.append(g)
    inp = make_input(ego, road, agents=agents)
    ctx = build_context(inp)
    ref = _reference_ttc(inp, ctx)
    got = time_to_collision(inp, ctx)
    assert np.isfinite(ref).any()  # the scene does exercise projected collisions
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_score_dict_is_strict_json():
    road = two_lane_road()
    t_n = 20
    ego = np.zeros((t_n, 6))
    ego[:, 0] = 5.0 * np.arange(t_n) * DT
    ego[:, 3] = 5.0
    inp = make_input(ego, road, agents=[agent(t_n, 14.1, 0.0)])
    json.dumps(evaluate_run(inp).as_dict(), allow_nan=False)
