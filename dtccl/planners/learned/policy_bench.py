"""Speed of the learned policy on synthetic batches: training, latency, throughput.

``synthetic_batch`` builds features AND targets with the ``batch_keys`` shapes and realistic
ranges (bus speeds up to 14 m/s, agents sorted nearest first, straight-ish map pieces, a
curved route with shifted reference lines, a target that follows one valid reference line
with a constant acceleration), so tests and benches need no feature builder.

The measuring functions never change the model handed to them: training runs on a deep copy
(and leaves the global RNG as it was), inference restores the model's train / eval mode;
``torch.set_num_threads`` is restored.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor, nn

from dtccl import DT
from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.model import PlutoModel
from dtccl.planners.learned.optim import adamw, optimizer_step
from dtccl.world.map.types import LIGHT_UNKNOWN
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_STATIC

# Agent (length, width) in m per kind: vehicle, pedestrian, bicycle, static object.
_AGENT_SIZE = ((4.6, 1.9), (0.6, 0.6), (1.8, 0.7), (4.5, 1.9))
_LANE_HALF_WIDTH = 1.75  # m
_SPEED_LIMITS = (8.33, 13.89)  # m/s: 30 and 50 km/h


def synthetic_batch(
    feature_config: FeatureConfig,
    model_config: ModelConfig,
    batch_size: int,
    seed: int = 0,
    *,
    device: str | torch.device = "cpu",
) -> dict[str, Tensor]:
    """Random features and targets (``batch_keys.FEATURE_KEYS`` + ``TARGET_KEYS``).

    Deterministic in ``seed`` (its own generator; the global torch RNG is untouched).
    """
    fc, mc = feature_config, model_config
    g = torch.Generator().manual_seed(seed)
    b, na, nm, r = batch_size, fc.max_agents, fc.max_polylines, fc.num_refs
    h1, p, nr, t = fc.history_steps + 1, fc.polyline_points, fc.ref_points, mc.trajectory_steps

    def uniform(lo: float, hi: float, *shape: int) -> Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=g)

    def randint(lo: int, hi: int, *shape: int) -> Tensor:
        return torch.randint(lo, hi, shape, generator=g)

    # Ego: [v, a, steer].
    v0 = uniform(0.0, 14.0, b)
    ego = torch.stack(
        [v0, (0.8 * torch.randn(b, generator=g)).clamp(-3, 3), 0.05 * torch.randn(b, generator=g)],
        dim=-1,
    )

    # Route: a circular arc through the rear axle, curvature κ; reference lines shifted.
    kappa = (0.006 * torch.randn(b, generator=g)).clamp(-0.02, 0.02)
    kappa = torch.where(kappa.abs() < 1e-6, torch.full_like(kappa, 1e-6), kappa)
    offsets = torch.tensor(fc.ref_offsets)  # (R,)

    def route_pose(s: Tensor, lateral: Tensor) -> Tensor:
        """Pose (..., 4) at arc length ``s`` and lateral offset (+ left), κ broadcast (B, 1...)."""
        k = kappa.view(b, *([1] * (s.dim() - 1)))
        theta = k * s
        x = torch.sin(theta) / k - lateral * torch.sin(theta)
        y = 2.0 * torch.sin(theta / 2) ** 2 / k + lateral * torch.cos(theta)
        return torch.stack([x, y, torch.cos(theta), torch.sin(theta)], dim=-1)

    s_ref = -fc.ref_back + fc.ref_spacing * torch.arange(nr, dtype=torch.float32)  # (NR,)
    ref_pose = route_pose(
        s_ref.expand(b, r, nr).contiguous(), offsets[None, :, None].expand(b, r, nr)
    )  # (B, R, NR, 4)
    speed_limit = torch.tensor(_SPEED_LIMITS)[randint(0, 2, b)]  # (B,)
    flags = (torch.rand(b, 1, nr, 3, generator=g) < torch.tensor([0.02, 0.03, 0.02])).float()
    ref_points = torch.cat(
        [ref_pose, speed_limit.view(b, 1, 1, 1).expand(b, r, nr, 1), flags.expand(b, r, nr, 3)],
        dim=-1,
    )  # (B, R, NR, 8)
    ref_mask = torch.rand(b, r, generator=g) < 0.7
    ref_mask[:, 0] = True

    # Target: constant acceleration along the route, easing onto one valid reference line.
    accel = uniform(-2.0, 1.5, b)
    time_s = DT * torch.arange(1, t + 1, dtype=torch.float32)  # (T,)
    speed = (v0[:, None] + accel[:, None] * time_s).clamp(0.0, 14.0)  # (B, T)
    s_target = torch.cumsum(speed * DT, dim=-1)  # (B, T)
    weights = ref_mask.float() * torch.tensor([2.0] + [1.0] * (r - 1))
    chosen = torch.multinomial(weights, 1, generator=g)[:, 0]  # (B,)
    ease = (time_s / 6.0).clamp(max=1.0)
    ease = ease * ease * (3.0 - 2.0 * ease)  # smoothstep (T,)
    lateral = offsets[chosen][:, None] * ease  # (B, T)
    target_pose = route_pose(s_target, lateral)  # (B, T, 4)
    d_lateral = torch.diff(lateral, dim=-1, prepend=lateral.new_zeros(b, 1)) / DT
    slip = torch.atan(d_lateral / speed.clamp(min=0.5))
    psi = kappa[:, None] * s_target + slip
    target_trajectory = torch.cat(
        [target_pose[..., 0:2], torch.cos(psi)[..., None], torch.sin(psi)[..., None]], dim=-1
    )
    end = target_trajectory[:, -1, None, None, 0:2]  # (B, 1, 1, 2)
    dist = torch.linalg.vector_norm(ref_pose[..., 0:2] - end, dim=-1).amin(dim=-1)  # (B, R)
    target_ref = dist.masked_fill(~ref_mask, math.inf).argmin(dim=-1)
    edges = torch.tensor(mc.lon_bin_edges)
    target_lon = torch.bucketize(s_target[:, -1].contiguous(), edges, right=True)

    # Agents: nearest first, constant-velocity history, some first seen recently.
    agent_mask = torch.arange(na) < randint(0, na + 1, b)[:, None]  # (B, NA)
    kind = randint(0, bk.NUM_AGENT_KINDS, b, na)
    dist_now = torch.sort(uniform(3.0, fc.radius, b, na), dim=-1).values
    bearing = uniform(-math.pi, math.pi, b, na)
    heading = uniform(-math.pi, math.pi, b, na)
    agent_speed = torch.where(
        kind == AGENT_PEDESTRIAN, uniform(0.0, 1.8, b, na), uniform(0.0, 12.0, b, na)
    )
    agent_speed = torch.where(kind == AGENT_STATIC, 0.0, agent_speed)
    direction = torch.stack([torch.cos(heading), torch.sin(heading)], dim=-1)  # (B, NA, 2)
    xy_now = dist_now[..., None] * torch.stack([torch.cos(bearing), torch.sin(bearing)], -1)
    t_hist = DT * (torch.arange(h1, dtype=torch.float32) - (h1 - 1))  # (H1,) ≤ 0
    xy = (
        xy_now[:, :, None]
        + (agent_speed[..., None, None] * t_hist[:, None]) * direction[:, :, None]
    )  # (B, NA, H1, 2)
    first_seen = torch.where(
        torch.rand(b, na, generator=g) < 0.3, randint(0, h1, b, na), 0
    )  # (B, NA)
    frame = torch.arange(h1)
    valid = frame >= first_seen[..., None]  # (B, NA, H1)
    vel_ok = valid & (frame > first_seen[..., None])
    vel = (agent_speed[..., None] * direction)[:, :, None] * vel_ok[..., None]
    size = torch.tensor(_AGENT_SIZE)[kind]  # (B, NA, 2)
    agent_features = torch.cat(
        [
            xy,
            direction[:, :, None].expand(b, na, h1, 2),
            vel,
            size[:, :, None].expand(b, na, h1, 2),
            valid[..., None].float(),
        ],
        dim=-1,
    ) * (valid[..., None] & agent_mask[..., None, None])  # (B, NA, H1, 9)
    kind = torch.where(agent_mask, kind, 0)

    # Map pieces: gently curved, nearest first.
    map_mask = torch.arange(nm) < randint(nm // 2, nm + 1, b)[:, None]  # (B, NM)
    map_type = randint(0, bk.NUM_POLYLINE_TYPES, b, nm)
    start_dist = torch.sort(uniform(0.0, fc.radius, b, nm), dim=-1).values
    start_bearing = uniform(-math.pi, math.pi, b, nm)
    start = start_dist[..., None] * torch.stack(
        [torch.cos(start_bearing), torch.sin(start_bearing)], -1
    )  # (B, NM, 2)
    psi0 = uniform(-math.pi, math.pi, b, nm)
    curv = 0.01 * torch.randn(b, nm, generator=g)
    step = fc.polyline_length / max(p - 1, 1)
    s_pts = step * torch.arange(p, dtype=torch.float32)  # (P,)
    psi_pts = psi0[..., None] + curv[..., None] * s_pts  # (B, NM, P)
    dirs = torch.stack([torch.cos(psi_pts), torch.sin(psi_pts)], dim=-1)  # (B, NM, P, 2)
    centre = start[:, :, None] + torch.cumsum(
        torch.cat([dirs[:, :, :1] * 0.0, dirs[:, :, :-1] * step], dim=2), dim=2
    )
    normal = torch.stack([-dirs[..., 1], dirs[..., 0]], dim=-1)
    has_sides = (map_type < bk.POLYLINE_ROAD_EDGE).float()[..., None, None]
    half = _LANE_HALF_WIDTH * has_sides
    map_points = torch.cat([centre, dirs, centre + half * normal, centre - half * normal], -1)
    map_points = map_points * map_mask[..., None, None]
    is_lane = (map_type == bk.POLYLINE_LANE) | (map_type == bk.POLYLINE_CONNECTOR)
    map_light = torch.where(
        map_type == bk.POLYLINE_CONNECTOR, randint(0, bk.NUM_LIGHT_STATES, b, nm), LIGHT_UNKNOWN
    )
    map_speed = torch.where(is_lane, torch.tensor(_SPEED_LIMITS)[randint(0, 2, b, nm)], 0.0)
    map_on_route = (torch.rand(b, nm, generator=g) < 0.3).long()

    batch = {
        bk.EGO_STATE: ego,
        bk.AGENT_FEATURES: agent_features,
        bk.AGENT_KIND: kind,
        bk.AGENT_MASK: agent_mask,
        bk.MAP_POINTS: map_points,
        bk.MAP_TYPE: torch.where(map_mask, map_type, 0),
        bk.MAP_ON_ROUTE: map_on_route * map_mask,
        bk.MAP_LIGHT: torch.where(map_mask, map_light, LIGHT_UNKNOWN),
        bk.MAP_SPEED_LIMIT: map_speed * map_mask,
        bk.MAP_MASK: map_mask,
        bk.REF_POINTS: ref_points * ref_mask[..., None, None],
        bk.REF_MASK: ref_mask,
        bk.TARGET_TRAJECTORY: target_trajectory,
        bk.TARGET_REF: target_ref,
        bk.TARGET_LON: target_lon,
    }
    return {
        key: (value.float() if value.is_floating_point() else value).to(device)
        for key, value in batch.items()
    }


@contextmanager
def _threads(threads: int | None) -> Iterator[None]:
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _device(model: nn.Module) -> torch.device:
    return next(model.parameters()).device


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[], object], device: torch.device) -> float:
    _sync(device)
    start = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - start


def training_samples_per_second(
    model: PlutoModel,
    batch_size: int = 128,
    steps: int = 10,
    threads: int | None = None,
    *,
    warmup: int = 2,
    seed: int = 0,
) -> float:
    """Samples/s of forward + backward + AdamW step (lr 1e-3, wd 1e-4, fused) on a fixed batch.

    ``batch_size`` over the median time of ``steps`` timed steps (the median keeps a shared,
    noisy machine's stalls out). Runs on a deep copy of ``model`` (the original keeps its
    weights and mode).
    """
    work = copy.deepcopy(model).train()
    device = _device(work)
    batch = synthetic_batch(work.feature_config, work.model_config, batch_size, seed, device=device)
    optimizer = adamw(work, lr=1e-3, weight_decay=1e-4)

    def step() -> None:
        loss, _ = work(batch)
        optimizer_step(work, optimizer, loss, None)

    rng_devices = [device] if device.type == "cuda" else []
    with _threads(threads), torch.random.fork_rng(devices=rng_devices):  # global RNG kept
        for _ in range(warmup):
            step()
        times = [_timed(step, device) for _ in range(steps)]
    return batch_size / float(np.median(times))


@contextmanager
def _eval_mode(model: nn.Module) -> Iterator[None]:
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def inference_latency(
    model: PlutoModel,
    batch_size: int = 1,
    repeats: int = 100,
    threads: int | None = 1,
    *,
    warmup: int = 10,
    seed: int = 0,
) -> dict[str, float]:
    """``plan`` latency in ms (``{"p50_ms", "p95_ms"}``) under ``torch.inference_mode``."""
    device = _device(model)
    batch = synthetic_batch(
        model.feature_config, model.model_config, batch_size, seed, device=device
    )
    times = []
    with _threads(threads), _eval_mode(model), torch.inference_mode():
        for _ in range(warmup):
            model.plan(batch)
        for _ in range(repeats):
            times.append(_timed(lambda: model.plan(batch), device))
    ms = 1000.0 * np.asarray(times)
    return {"p50_ms": float(np.percentile(ms, 50)), "p95_ms": float(np.percentile(ms, 95))}


def inference_throughput(
    model: PlutoModel,
    batch_size: int = 256,
    repeats: int = 5,
    threads: int | None = None,
    *,
    warmup: int = 1,
    seed: int = 0,
) -> float:
    """Samples/s of batched ``plan`` under ``torch.inference_mode`` (median of ``repeats``)."""
    device = _device(model)
    batch = synthetic_batch(
        model.feature_config, model.model_config, batch_size, seed, device=device
    )
    with _threads(threads), _eval_mode(model), torch.inference_mode():
        for _ in range(warmup):
            model.plan(batch)
        times = [_timed(lambda: model.plan(batch), device) for _ in range(repeats)]
    return batch_size / float(np.median(times))
