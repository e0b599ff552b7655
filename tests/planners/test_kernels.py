"""The compiled kernels (``dtccl.planners.kernels``) give the numpy references' numbers, bit
for bit: every fast path is run twice, with the kernels and with ``DTCCL_KERNELS=0``, on
hand-built inputs (curved, non-uniformly sampled and padded references; followers,
crossing agents, pedestrians, stop lines and crosswalks), and the outputs compared exactly.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from planner_scenes import Agent, Scene, stack
from test_expert_route_frame import _frame

import dtccl.planners.compiled as compiled
from dtccl.planners.expert import forward_min, plan_expert, travel
from dtccl.planners.idm import IDMParams, IDMRollout, speed_envelope
from dtccl.planners.route_frame import uniform_interp_many
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW
from dtccl.world.scenes.types import AGENT_PEDESTRIAN

pytest.importorskip("numba")
if os.environ.get("DTCCL_KERNELS") == "0":
    pytest.skip("the kernels are switched off (DTCCL_KERNELS=0)", allow_module_level=True)


def _both(fn: Callable[[], Any], monkeypatch: pytest.MonkeyPatch) -> tuple[Any, Any]:
    """``fn()`` with the kernels, then with the numpy references only."""
    compiled.kernels.cache_clear()
    assert compiled.kernels() is not None
    fast = fn()
    monkeypatch.setenv("DTCCL_KERNELS", "0")
    compiled.kernels.cache_clear()
    try:
        assert compiled.kernels() is None
        ref = fn()
    finally:
        monkeypatch.delenv("DTCCL_KERNELS")
        compiled.kernels.cache_clear()
    return fast, ref


def _same(a: Any, b: Any) -> None:
    if isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_array_equal(a, b)


def test_route_frame_lookups_and_projections_match_numpy(monkeypatch):
    rng = np.random.default_rng(5)

    def run() -> list:
        frame = _frame()  # fresh: no cached tables from the other run
        s = np.stack([frame.s[r, 0] - 60.0 + rng_s[r] for r in range(3)])  # (3, 400)
        rows = np.array([2, 0, 1, 1, 2])
        q = rows_s[: len(rows)]
        pts = frame.pose(s)[0] + noise  # (3, 400, 2) near the reference
        guess = s + 2.0
        out = [
            frame.sample(s, "speed_limit"),
            frame.sample(s, "left_clearance", clamp=False),
            frame.sample_fields(q, ("left_clearance", "right_clearance"), rows=rows[:, None]),
            frame.pose(s),
            frame.pose_fields(s, ("speed_limit", "right_clearance")),
            frame.pose_parts(q, rows=rows[:, None]),
            frame.to_xy(s, np.full(s.shape, 1.5)),
            frame.project_segments(pts, guess, 3),
            frame.project_segments(pts, guess, 1),
            frame.project_segments(pts[1], guess[1], 3, rows=np.ones(400, dtype=np.int64)),
            frame.nearest_segments(pts, s.min(1), s.max(1), stride=3),
            frame.nearest_segments(
                pts[:2].reshape(2, 20, 20, 2), s.min(1), s.max(1), 2, np.array([2, 1]), True
            ),
            frame.project_ego(np.concatenate([pts[:, 7], yaw[:, None]], 1)),
            frame.project_ego(np.concatenate([pts[:, 7], yaw[:, None] + np.pi], 1)),
        ]
        s_c, _, g_c = frame.project_segments(pts, guess, 2)
        out.append(frame.sample_segments(s_c, g_c, ("yaw", "left_clearance")))
        return out

    rng_s = np.sort(rng.uniform(0.0, 200.0, (3, 400)), axis=1)  # beyond both ends too
    rows_s = rng.uniform(0.0, 120.0, (5, 30))
    noise = rng.normal(0.0, 3.0, (3, 400, 2))
    yaw = rng.uniform(-np.pi, np.pi, 3)
    fast, ref = _both(run, monkeypatch)
    _same(fast, ref)


def test_uniform_interp_many_and_travel_match_numpy(monkeypatch):
    rng = np.random.default_rng(6)
    values = tuple(rng.normal(size=(4, 3, 50)) for _ in range(3))
    sigma = rng.uniform(-5.0, 60.0, (4, 3, 33))  # extrapolated at both ends
    v0 = rng.uniform(0.0, 15.0, (6, 9, 1))
    accel = np.where(rng.uniform(size=(6, 9, 1)) < 0.5, rng.uniform(-6.0, 2.0, (6, 9, 1)), 0.0)
    taus = 0.5 * np.arange(21)
    fast, ref = _both(
        lambda: (uniform_interp_many(values, 1.0, sigma), travel(v0, accel, taus)), monkeypatch
    )
    _same(fast, ref)


@pytest.mark.parametrize("m", [1, 5, 11, 22, 240, 241])
@pytest.mark.parametrize("w", [1, 2, 3, 11, 12, 300])
def test_speed_envelope_and_forward_min_match_numpy(m, w):
    """``envelope_rows``'s windowed minimum by blocks against the reference, at window
    widths below, at and above the row length."""
    kernels = compiled.kernels()
    rng = np.random.default_rng(m * 1000 + w)
    v_cap = rng.uniform(0.5, 16.0, (7, m))
    v_cap[2] = v_cap[2, 0]  # constant: ties everywhere
    v_cap[4, m // 2 :] = 0.5  # a floor: the minimum then comes from one side
    out = np.empty_like(v_cap)
    kernels.envelope_rows(v_cap, 1.0, 1.5, w, out)
    env = speed_envelope(v_cap, 1.0, 1.5)
    ref = forward_min(env, w) if w > 1 else env
    _same(out, ref)


@pytest.mark.parametrize("record_gaps", [True, False])
def test_idm_rollout_matches_numpy(monkeypatch, record_gaps):
    rng = np.random.default_rng(7)
    b, p, f, j, mt, m = 5, 3, 4, 6, 21, 120
    obstacle_s = rng.uniform(5.0, 90.0, (b, p, 1, j, mt)) + np.linspace(0, 20, mt)
    on = rng.uniform(size=(b, p, 1, j, mt)) < 0.4
    args = dict(
        v0=np.broadcast_to(rng.uniform(0.0, 14.0, (b, 1, 1)), (b, p, f)),
        a0=np.broadcast_to(rng.uniform(-2.0, 1.0, (b, 1, 1)), (b, p, f)),
        v_desired=rng.uniform(2.0, 14.0, (b, p, 1, m)),
        ds=1.0,
        obstacle_s=np.where(on, obstacle_s, 0.0),
        obstacle_ahead_s=np.where(on, obstacle_s - 3.0, 0.0),
        obstacle_v=np.where(on, rng.uniform(0.0, 10.0, (b, p, 1, j, mt)), 0.0),
        obstacle_on=on,
        obstacle_dt=0.5,
        params=IDMParams(),
        steps=80,
        dt=0.1,
        front_offset=9.0,
        stretch=rng.uniform(0.95, 1.05, (b, p, 1, m)),
        v_scale=np.array([0.25, 0.5, 0.75, 1.0])[:f],
        record_gaps=record_gaps,
    )

    def run() -> list:
        roll = IDMRollout(**args)
        roll.advance(40)
        rest = roll.subset(np.array([0, 7, 13, 59]))
        rest.advance(40)
        out = [roll.profile(), rest.profile()]
        return [
            [x for x in (pr.sigma, pr.v, pr.a, pr.gap, pr.closing) if x is not None] for pr in out
        ]

    fast, ref = _both(run, monkeypatch)
    _same(fast, ref)


def test_expert_plans_match_numpy(monkeypatch):
    """The whole expert (paths, envelope, obstacles, crossing predictions, collisions)."""
    scenes = [
        Scene(ego_v=8.0, agents=[Agent(40.0, 0.0, speed=4.0), Agent(25.0, 3.5, speed=9.0)]),
        Scene(ego_v=10.0, stops=[(30.0, LIGHT_RED), (80.0, LIGHT_GREEN)]),
        Scene(ego_v=12.0, stops=[(25.0, LIGHT_YELLOW)], radius=60.0),
        Scene(
            ego_v=9.0,
            crosswalks=[(40.0, 44.0)],
            agents=[
                Agent(
                    42.0,
                    4.0,
                    yaw=-np.pi / 2,
                    speed=1.3,
                    length=0.6,
                    width=0.6,
                    kind=AGENT_PEDESTRIAN,
                )
            ],
        ),
        Scene(  # crossing and oncoming traffic
            ego_v=7.0,
            agents=[
                Agent(35.0, -15.0, yaw=np.pi / 2, speed=8.0),
                Agent(60.0, 1.0, yaw=np.pi, speed=10.0),
                Agent(12.0, -1.2, speed=0.0),
            ],
        ),
        Scene(ego_x=3.0, ego_y=0.6, ego_yaw=0.04, ego_v=9.0, ego_a=0.4, radius=40.0, ref_pad=7),
    ]
    inp = stack(scenes)
    fields = ("poses", "speed", "accel", "chosen", "scores", "multiplier", "progress",
              "s0", "d0", "stop_light", "stop_crosswalk", "yielding", "yield_agent")  # fmt: skip

    def run() -> list:
        from dtccl.planners import expert

        expert.clear_frame_cache()  # no frame (and its tables) from the other run
        plan = plan_expert(inp)
        return [getattr(plan, name) for name in fields] + [
            plan.terms[k] for k in sorted(plan.terms)
        ]

    fast, ref = _both(run, monkeypatch)
    _same(fast, ref)
