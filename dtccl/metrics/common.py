"""Helpers shared by several metrics: agent boxes, relative angles, Savitzky-Golay filtering."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from dtccl.geometry import FloatArray, box_corners
from dtccl.metrics.inputs import MetricInput


def agent_corners_at(inp: MetricInput, a_idx: np.ndarray, t_idx: np.ndarray) -> FloatArray:
    """Boxes ``(P, 4, 2)`` of agents ``a_idx`` at frames ``t_idx`` (both ``(P,)``, valid)."""
    size = inp.agent_size[a_idx]
    xy = inp.agent_xy[a_idx, t_idx]
    return box_corners(xy[:, 0], xy[:, 1], inp.agent_yaw[a_idx, t_idx], size[:, 0], size[:, 1])


def agent_xy_clean(inp: MetricInput) -> FloatArray:
    """``agent_xy (A, T, 2)`` with invalid frames set to 0 (no NaN downstream)."""
    return np.where(inp.agent_valid[..., None], inp.agent_xy, 0.0)


def relative_angle(ego_pose: FloatArray, points: FloatArray) -> FloatArray:
    """Angle (rad, in [0, pi]) between the ego heading and the vector ego -> point.

    ``ego_pose (..., >=3)`` is (x, y, yaw) of the reference point (the rear axle, as in
    nuPlan); ``points (..., 2)`` broadcasts against it. A point at the reference gives 0.
    """
    dx = points[..., 0] - ego_pose[..., 0]
    dy = points[..., 1] - ego_pose[..., 1]
    c, s = np.cos(ego_pose[..., 2]), np.sin(ego_pose[..., 2])
    return np.abs(np.arctan2(c * dy - s * dx, c * dx + s * dy))


def rect_overlap(
    offset: FloatArray,
    yaw_a: FloatArray,
    half_a: tuple[FloatArray | float, FloatArray | float],
    yaw_b: FloatArray,
    half_b: tuple[FloatArray | float, FloatArray | float],
) -> np.ndarray:
    """Separating-axis test of two rectangles from their centre offset, vectorised.

    ``offset (..., 2)`` = centre of b - centre of a; ``yaw_*`` their headings; ``half_*`` =
    (half length, half width). On each of the four edge normals the rectangles overlap iff
    ``|offset . u| < r_a(u) + r_b(u)``, ``r(u) = hl |u . x_box| + hw |u . y_box|``. Touching is
    not overlap (as ``dtccl.geometry.boxes_overlap``, which this equals without corners).
    """
    ca, sa, cb, sb = np.cos(yaw_a), np.sin(yaw_a), np.cos(yaw_b), np.sin(yaw_b)
    dx, dy = offset[..., 0], offset[..., 1]
    cos_d = np.abs(ca * cb + sa * sb)  # |cos(yaw_b - yaw_a)|
    sin_d = np.abs(ca * sb - sa * cb)
    (la, wa), (lb, wb) = half_a, half_b
    return (
        (np.abs(dx * ca + dy * sa) < la + lb * cos_d + wb * sin_d)
        & (np.abs(dy * ca - dx * sa) < wa + lb * sin_d + wb * cos_d)
        & (np.abs(dx * cb + dy * sb) < lb + la * cos_d + wa * sin_d)
        & (np.abs(dy * cb - dx * sb) < wb + la * sin_d + wa * cos_d)
    )


@lru_cache(maxsize=256)
def _coeff_matrix(window: int, poly: int, deriv: int, delta: float) -> FloatArray:
    """``(window, window)``: row ``p`` evaluates the ``deriv``-th derivative of the window's
    least-squares polynomial of degree ``poly`` at sample ``p`` (sample spacing ``delta``).

    The same coefficients as ``scipy.signal.savgol_coeffs(..., pos=p, use="dot")``, without
    importing ``scipy.signal`` (over a second at import time).
    """
    j = np.arange(window, dtype=np.float64)
    rows = []
    for p in range(window):
        vander = (j - p)[:, None] ** np.arange(poly + 1)[None, :]  # (w, poly + 1)
        rows.append(np.linalg.pinv(vander)[deriv] * math.factorial(deriv) / delta**deriv)
    return np.stack(rows)


@lru_cache(maxsize=256)
def _centre_taps(window: int, poly: int, deriv: int, delta: float) -> FloatArray:
    """Interior filter: ``(w,)`` for odd ``w``; ``(w + 1,)`` for even ``w`` (see ``savgol``)."""
    m = _coeff_matrix(window, poly, deriv, delta)
    h = window // 2
    if window % 2 == 1:
        return m[h]
    return 0.5 * (np.concatenate([m[h], [0.0]]) + np.concatenate([[0.0], m[h - 1]]))


def savgol(x: FloatArray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> FloatArray:
    """Savitzky-Golay smoothing / derivative of ``x (T,)``, centred for any window length.

    The window shrinks to ``T`` on short runs (the largest valid window). Odd windows give
    exactly ``scipy.signal.savgol_filter(mode="interp")``: interior samples use the centred
    fit, the first / last ``w // 2`` samples the polynomial fitted to the first / last ``w``
    samples. Even windows: SciPy accepts them but fits each interior window around its
    midpoint, half a sample away from the output sample, while its ``interp`` edges are fitted
    at the sample itself; a ramp then gets a step of half a sample's rise where edge and
    interior meet, which differentiating turns into spurious jerk. Here an even window ``w``
    is the mean of the two length-``w`` fits that put the sample at positions ``w/2 - 1`` and
    ``w/2`` (a symmetric ``w + 1``-tap filter, exact for polynomials up to ``poly``), with the
    same edge rule.

    Raises ``ValueError`` when ``T <= poly`` (no window can hold the fit).
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    w = min(window, n)
    if w <= poly:
        raise ValueError(f"savgol: {n} samples cannot fit a degree-{poly} polynomial")
    m = _coeff_matrix(w, poly, deriv, float(delta))
    taps = _centre_taps(w, poly, deriv, float(delta))
    if len(taps) > n:  # no interior sample: one window holds the whole run
        return m @ x
    h = len(taps) // 2
    out = np.empty(n)
    out[h : n - h] = np.lib.stride_tricks.sliding_window_view(x, len(taps)) @ taps
    out[:h] = m[:h] @ x[:w]
    out[n - h :] = m[w - h :] @ x[n - w :]
    return out
