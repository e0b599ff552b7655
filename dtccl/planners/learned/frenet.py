"""A mode's plan in the Frenet frame of its reference line, converted to the ego frame: the
line's per-segment table (``reference_geometry``) and the piecewise-linear map of ``(s, l)``
and a heading residual onto it (``frenet_to_ego``). Pure tensor functions, no parameters:
differentiable in s, l and the residual, no gradient into the line."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

# Reference-line segments shorter than this (m) are degenerate (padding repeats the last
# point): never interpolated along, never projected on.
MIN_SEGMENT = 1e-3


def reference_geometry(ref_points: Tensor) -> tuple[Tensor, Tensor]:
    """Per-segment table ``(..., NR - 1, 11)`` of a reference line and the rear axle's arc
    length ``(...)`` on it (the ego-frame origin projected on the nearest segment).

    Table columns: segment start point (x, y), its arc length S, its length L (1 where
    degenerate), its unit direction u, the line's heading (cos, sin) at both ends, and a
    0/1 flag "non-degenerate" (L ≥ ``MIN_SEGMENT``). Degenerate segments (padding repeats
    the last point; zeroed invalid lines) get the headings of the samples as direction;
    samples with no heading (zeros) get the heading (1, 0). Depends on the inputs only (no
    parameters), so it carries no gradient into the model.
    """
    xy = ref_points[..., 0:2]  # (..., NR, 2)
    direction = ref_points[..., 2:4]
    unit_x = torch.zeros_like(direction)
    unit_x[..., 0] = 1.0
    has_dir = torch.linalg.vector_norm(direction, dim=-1, keepdim=True) > 0.5
    direction = torch.where(has_dir, F.normalize(direction, dim=-1, eps=1e-6), unit_x)
    seg = xy[..., 1:, :] - xy[..., :-1, :]  # (..., NR - 1, 2)
    length = torch.linalg.vector_norm(seg, dim=-1, keepdim=True)  # (..., NR - 1, 1)
    valid = length >= MIN_SEGMENT
    safe_len = torch.where(valid, length, 1.0)
    u = torch.where(valid, seg / safe_len, direction[..., :-1, :])  # (..., NR - 1, 2)
    start_s = F.pad(torch.cumsum(length, dim=-2)[..., :-1, :], (0, 0, 1, 0))  # (..., NR - 1, 1)
    # Projection of the origin on each segment, clamped to it; the nearest valid one wins.
    start = xy[..., :-1, :]
    tau = torch.minimum((-start * u).sum(-1, keepdim=True).clamp_min(0.0), length)
    dist2 = (start + tau * u).square().sum(-1, keepdim=True)
    dist2 = torch.where(valid, dist2, torch.inf)  # all degenerate: argmin → segment 0
    nearest = dist2.argmin(dim=-2, keepdim=True)  # (..., 1, 1)
    s0 = (start_s + tau).gather(-2, nearest)[..., 0, 0]  # (...)
    table = torch.cat(
        [
            start,
            start_s,
            safe_len,
            u,
            direction[..., :-1, :],
            direction[..., 1:, :],
            valid.to(xy.dtype),
        ],
        dim=-1,
    )
    return table, s0


def frenet_to_ego(table: Tensor, s: Tensor, lateral: Tensor, residual: Tensor) -> Tensor:
    """Frenet ``(s, l)`` on a reference line → ego-frame ``(..., T, 4)`` [x, y, cos, sin].

    ``table (..., NR - 1, 11)`` from ``reference_geometry``; ``s``, ``lateral (..., T)``;
    ``residual (..., T, 2)`` unit heading relative to the line's heading at ``s``. The segment
    of s is the last non-degenerate one starting at or before s (the first one before the
    line); beyond either end the point extrapolates along that segment. Differentiable in
    s, l and the residual (one-hot segment selection by a matmul: no gather, broadcasts).
    """
    n_seg = table.shape[-2]
    start_s, valid = table[..., None, :, 2], table[..., None, :, 10] > 0.5  # (..., 1, NR - 1)
    before = valid & (start_s <= s[..., None])  # (..., T, NR - 1)
    index = torch.arange(n_seg, device=s.device)
    last = torch.where(before, index, 0).amax(dim=-1, keepdim=True)  # (..., T, 1)
    first_valid = torch.where(valid, index, n_seg).amin(dim=-1, keepdim=True) % n_seg
    seg_index = torch.where(before.any(dim=-1, keepdim=True), last, first_valid)
    select = (index == seg_index).to(table.dtype)  # (..., T, NR - 1) one-hot
    row = select @ table  # (..., T, 11)
    along = s - row[..., 2]  # (..., T) distance from the segment start (< 0 before the line)
    point = row[..., 0:2] + along[..., None] * row[..., 4:6]
    frac = (along / row[..., 3]).clamp(0.0, 1.0)[..., None]
    ref_heading = F.normalize(
        (1.0 - frac) * row[..., 6:8] + frac * row[..., 8:10], dim=-1, eps=1e-6
    )  # (..., T, 2)
    normal = torch.stack([-ref_heading[..., 1], ref_heading[..., 0]], dim=-1)
    xy = point + lateral[..., None] * normal
    c, sn = residual[..., 0], residual[..., 1]
    cos = ref_heading[..., 0] * c - ref_heading[..., 1] * sn
    sin = ref_heading[..., 1] * c + ref_heading[..., 0] * sn
    heading = F.normalize(torch.stack([cos, sin], dim=-1), dim=-1, eps=1e-6)
    return torch.cat([xy, heading], dim=-1)  # (..., T, 4)
