"""Pure helpers of the expert, reusable elsewhere (the safety driver): the lateral blend of
a path, oriented-box overlap, a box's extents in the route frame, the stop decision for a
light, constant-deceleration travel and the forward window minimum."""

from __future__ import annotations

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.planners.compiled import kernels as _kernels
from dtccl.world.map.types import LIGHT_RED, LIGHT_YELLOW


def lateral_blend(
    d0: FloatArray, slope0: FloatArray, d_target: FloatArray, sigma: FloatArray, length: FloatArray
) -> FloatArray:
    """Cubic Hermite lateral profile ``d(sigma)`` from ``(d0, d'(0) = slope0)`` to
    ``(d_target, d' = 0)`` at ``sigma = length``, constant beyond; all arguments broadcast."""
    u = np.clip(sigma / length, 0.0, 1.0)
    u2, u3 = u * u, u * u * u
    h00 = 2 * u3 - 3 * u2 + 1
    h10 = u3 - 2 * u2 + u
    h01 = -2 * u3 + 3 * u2
    return d0 * h00 + length * slope0 * h10 + d_target * h01


def obb_overlap(
    ca: FloatArray,
    yaw_a: FloatArray,
    half_a: FloatArray,
    cb: FloatArray,
    yaw_b: FloatArray,
    half_b: FloatArray,
) -> np.ndarray:
    """Separating-axis test of oriented boxes given by centre ``(..., 2)``, yaw ``(...)`` and
    half extents ``(..., 2)`` [half length, half width]; all broadcast. Touching = no overlap.

    Same answer as ``dtccl.geometry.boxes_overlap`` on the corners, at a fraction of the cost.
    """
    return _obb_overlap_dirs(
        ca, np.cos(yaw_a), np.sin(yaw_a), half_a, cb, np.cos(yaw_b), np.sin(yaw_b), half_b
    )


def _obb_overlap_dirs(
    ca: FloatArray,
    ax: FloatArray,
    ay: FloatArray,
    half_a: FloatArray,
    cb: FloatArray,
    bx: FloatArray,
    by: FloatArray,
    half_b: FloatArray,
) -> np.ndarray:
    """``obb_overlap`` with each box's heading given as a unit vector ``(x, y)``."""
    return obb_overlap_parts(
        ca[..., 0], ca[..., 1], ax, ay, half_a[..., 0], half_a[..., 1],
        cb[..., 0], cb[..., 1], bx, by, half_b[..., 0], half_b[..., 1],
    )  # fmt: skip


def obb_overlap_parts(
    ax: FloatArray,
    ay: FloatArray,
    ux: FloatArray,
    uy: FloatArray,
    la: FloatArray,
    wa: FloatArray,
    bx: FloatArray,
    by: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    lb: FloatArray,
    wb: FloatArray,
) -> np.ndarray:
    """Separating-axis overlap test with every quantity apart: box a at ``(ax, ay)`` heading
    ``(ux, uy)``, half length / width ``la, wa``; box b likewise. Box a's axes are
    u = (ux, uy), (-uy, ux); box b's likewise."""
    dx, dy = bx - ax, by - ay
    cuu = np.abs(ux * vx + uy * vy)
    cuv = np.abs(uy * vx - ux * vy)
    sep = np.abs(dx * ux + dy * uy) >= la + lb * cuu + wb * cuv
    sep |= np.abs(ux * dy - uy * dx) >= wa + lb * cuv + wb * cuu
    sep |= np.abs(dx * vx + dy * vy) >= lb + la * cuu + wa * cuv
    sep |= np.abs(vx * dy - vy * dx) >= wb + la * cuv + wa * cuu
    return ~sep


def box_extents_frenet(
    length: FloatArray, width: FloatArray, rel_yaw: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Half extents of a box along / across a reference whose heading differs by ``rel_yaw``."""
    c, s = np.abs(np.cos(rel_yaw)), np.abs(np.sin(rel_yaw))
    return 0.5 * (length * c + width * s), 0.5 * (length * s + width * c)


def stop_decision(
    distance: FloatArray, v0: FloatArray, state: np.ndarray, yellow_decel: float, red_decel: float
) -> np.ndarray:
    """Whether to stop for a light: ``distance`` (m) from the front bumper to the stop point,
    ``state`` ``LIGHT_*``. Red: stop if the bus can stop within 1.5 m past the point braking
    at ``red_decel``; yellow: if it can within 1 m at ``yellow_decel``; otherwise go."""
    v2 = np.maximum(v0, 0.0) ** 2
    red = (state == LIGHT_RED) & (distance > -1.5)
    red &= v2 <= 2.0 * red_decel * np.maximum(distance + 1.5, 1e-3)
    yellow = (state == LIGHT_YELLOW) & (distance > -1.0)
    yellow &= v2 <= 2.0 * yellow_decel * np.maximum(distance + 1.0, 1e-3)
    return red | yellow


def travel(v0: FloatArray, accel: FloatArray, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Distance and speed after ``tau`` s from ``v0`` at constant ``accel`` (<= 0 brakes to
    a standstill and stays there); all arguments broadcast."""
    kernels = _kernels()
    v0, accel, tau = (np.asarray(x, dtype=np.float64) for x in (v0, accel, tau))
    if kernels is not None and tau.ndim == 1 and v0.shape == accel.shape and v0.shape[-1:] == (1,):
        # Movers (..., 1) at times (T,): compiled, the same values.
        dist, spd = np.empty(v0.shape[:-1] + tau.shape), np.empty(v0.shape[:-1] + tau.shape)
        kernels.travel_rows(
            np.ascontiguousarray(v0).reshape(-1), np.ascontiguousarray(accel).reshape(-1), tau,
            dist.reshape(-1, tau.size), spd.reshape(-1, tau.size),
        )  # fmt: skip
        return dist, spd
    a = np.minimum(accel, 0.0)
    t_stop = np.where(a < 0.0, v0 / np.where(a < 0.0, -a, 1.0), np.inf)
    t = np.minimum(tau, t_stop)
    return v0 * t + 0.5 * a * t * t, np.maximum(v0 + a * t, 0.0)


def forward_min(x: FloatArray, w: int) -> FloatArray:
    """Minimum over the window ``[i, i + w - 1]`` along the last axis, the last value held
    beyond the end (``minimum_filter1d(x, w, origin=-(w // 2), mode="nearest")``), by
    doubling windows (a minimum is exact: the same values)."""
    n = x.shape[-1]
    out = np.concatenate([x, np.repeat(x[..., -1:], w - 1, -1)], -1)
    span = 1
    while 2 * span <= w:
        out = np.minimum(out[..., :-span], out[..., span:])
        span *= 2
    if w > span:
        out = np.minimum(out[..., : -(w - span)], out[..., w - span :])
    return out[..., :n]
