"""Planar geometry on numpy arrays: angles, polylines, oriented boxes.

Everything is vectorised over leading axes; shapes are written ``(..., K, 2)`` style.
Units are SI (m, rad); angles are wrapped to (-pi, pi].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    # np.mod maps +pi to -pi; the contract is (-pi, pi], so send -pi back to +pi.
    return np.where(wrapped <= -np.pi, np.pi, wrapped)


def polyline_lengths(points: FloatArray) -> FloatArray:
    """Cumulative arc length of a polyline ``(N, 2)`` -> ``(N,)``, starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def polyline_headings(points: FloatArray) -> FloatArray:
    """Heading of each vertex of a polyline ``(N, 2)`` -> ``(N,)`` (forward difference)."""
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


def resample_polyline(points: FloatArray, step: float) -> FloatArray:
    """Resample a polyline ``(N, 2)`` at a uniform arc-length ``step`` (keeps both ends)."""
    s = polyline_lengths(points)
    if s[-1] <= 0.0:
        return points[:1].copy()
    n = max(int(np.ceil(s[-1] / step)), 1)
    targets = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(targets, s, points[:, 0]), np.interp(targets, s, points[:, 1])], 1)


def densify_polyline(points: FloatArray, max_step: float) -> FloatArray:
    """A polyline ``(N, 2)`` with points inserted so that no segment is longer than
    ``max_step`` m; every original vertex is kept (the shape does not change).

    Code that works on a polyline's *vertices* (projecting them, testing them against a
    window) needs this: SUMO draws a straight lane of 430 m with two vertices."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return points.copy()
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    parts = np.maximum(np.ceil(seg / max_step).astype(int), 1)  # (N-1,) pieces per segment
    out = [points[:1]]
    for k, n in enumerate(parts):
        t = np.arange(1, n + 1)[:, None] / n
        out.append(points[k] + t * (points[k + 1] - points[k]))
    return np.concatenate(out)


def offset_polyline(points: FloatArray, offset: float | FloatArray) -> FloatArray:
    """Shift a polyline ``(N, 2)`` sideways by ``offset`` (m, + = left of travel)."""
    h = polyline_headings(points)
    normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
    return points + normal * np.asarray(offset, dtype=np.float64).reshape(-1, 1)


def project_to_polyline(points: FloatArray, polyline: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Project points ``(M, 2)`` onto a polyline ``(N, 2)``.

    Returns ``(s, d)``, both ``(M,)``: arc length of the foot point and signed lateral
    offset (+ = left of travel). Exact per segment, O(M * N); use a resampled window for speed.
    """
    a = polyline[:-1]  # (N-1, 2)
    ab = polyline[1:] - a
    seg_len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    ap = points[:, None, :] - a[None]  # (M, N-1, 2)
    t = np.clip(np.einsum("mij,ij->mi", ap, ab) / seg_len2, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    dist2 = np.sum((points[:, None, :] - foot) ** 2, axis=-1)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(points.shape[0])
    cum = polyline_lengths(polyline)
    s = cum[best] + t[rows, best] * np.sqrt(seg_len2[best])
    cross = ab[best, 0] * ap[rows, best, 1] - ab[best, 1] * ap[rows, best, 0]
    d = np.sign(cross) * np.sqrt(dist2[rows, best])
    return s, d


def interpolate_polyline(
    polyline: FloatArray, cum_s: FloatArray, s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Point and heading at arc lengths ``s`` (any shape) on ``polyline`` ``(N, 2)``.

    ``cum_s`` is ``polyline_lengths(polyline)``. Returns ``xy (..., 2)`` and ``yaw (...)``;
    ``s`` outside ``[0, L]`` is extrapolated along the end segments.
    """
    s = np.asarray(s, dtype=np.float64)
    idx = np.clip(np.searchsorted(cum_s, s, side="right") - 1, 0, len(cum_s) - 2)
    seg = polyline[idx + 1] - polyline[idx]
    seg_len = np.maximum(cum_s[idx + 1] - cum_s[idx], 1e-9)
    frac = (s - cum_s[idx]) / seg_len
    xy = polyline[idx] + frac[..., None] * seg
    yaw = np.arctan2(seg[..., 1], seg[..., 0])
    return xy, yaw


def box_corners(
    x: FloatArray,
    y: FloatArray,
    yaw: FloatArray,
    length: FloatArray | float,
    width: FloatArray | float,
) -> FloatArray:
    """Corners of oriented boxes centred at ``(x, y)`` -> ``(..., 4, 2)``.

    Order: front-left, rear-left, rear-right, front-right (counter-clockwise from the front).
    """
    c, s_ = np.cos(yaw), np.sin(yaw)
    hl, hw = np.asarray(length) / 2.0, np.asarray(width) / 2.0
    lon = np.stack([hl, -hl, -hl, hl], axis=-1) * np.ones_like(np.asarray(x))[..., None]
    lat = np.stack([hw, hw, -hw, -hw], axis=-1) * np.ones_like(np.asarray(x))[..., None]
    cx = np.asarray(x)[..., None] + lon * c[..., None] - lat * s_[..., None]
    cy = np.asarray(y)[..., None] + lon * s_[..., None] + lat * c[..., None]
    return np.stack([cx, cy], axis=-1)


def boxes_overlap(corners_a: FloatArray, corners_b: FloatArray) -> NDArray[np.bool_]:
    """Separating-axis test for convex quads ``(..., 4, 2)`` vs ``(..., 4, 2)`` (broadcast).

    Touching boxes (zero-area contact) count as not overlapping.
    """
    corners_a, corners_b = np.broadcast_arrays(corners_a, corners_b)
    overlap = np.ones(corners_a.shape[:-2], dtype=bool)
    for poly in (corners_a, corners_b):
        for k in range(2):  # two distinct edge normals per rectangle
            edge = poly[..., k + 1, :] - poly[..., k, :]
            axis = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)[..., None, :]
            pa = np.sum(corners_a * axis, axis=-1)
            pb = np.sum(corners_b * axis, axis=-1)
            sep = (pa.max(-1) <= pb.min(-1)) | (pb.max(-1) <= pa.min(-1))
            overlap &= ~sep
    return overlap
