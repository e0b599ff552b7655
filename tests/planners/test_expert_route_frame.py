"""The route frame's fast paths give the numbers of the plain algorithms, exactly.

The expert's plans must not change with its speed-ups: the early-out projection, the known
segments handed along, the per-row search windows and the forward minimum are checked here
against straightforward reference versions of what they replace (bit for bit).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import minimum_filter1d

from dtccl.planners.expert import forward_min
from dtccl.planners.route_frame import RouteFrame


def _frame() -> RouteFrame:
    """Three rows: a uniform curve, a non-uniformly sampled S-bend (the guess is wrong
    there: the search path) and a short padded row (the straight extension)."""
    rng = np.random.default_rng(3)
    n = 120
    rows = []
    for kind in range(3):
        ds = rng.uniform(0.2, 0.9, n - 1) if kind == 1 else np.full(n - 1, 0.5)
        s = np.concatenate([[10.0 * kind], 10.0 * kind + np.cumsum(ds)])
        curv = (0.02, 0.05 * np.sin(np.linspace(0, 6, n)), -0.01)[kind]
        yaw = np.cumsum(np.concatenate([[0.3 * kind], np.broadcast_to(curv, n)[1:] * ds]))
        xy = np.cumsum(np.stack([np.cos(yaw), np.sin(yaw)], -1) * np.r_[0, ds][:, None], 0)
        rows.append((xy + 50.0 * kind, yaw, s))
    xy = np.stack([r[0] for r in rows])
    yaw = np.stack([r[1] for r in rows])
    s = np.stack([r[2] for r in rows])
    valid = np.ones((3, n), dtype=bool)
    valid[2, 70:] = False  # padding: replaced by the straight extension
    lim = np.full((3, n), 10.0)
    left = rng.uniform(2.0, 4.0, (3, n))
    right = rng.uniform(2.0, 4.0, (3, n))
    ego = np.zeros((3, 6))
    return RouteFrame.from_arrays(xy, yaw, s, lim, left, right, valid, ego)


def _index_reference(frame: RouteFrame, s: np.ndarray, rows: np.ndarray | None):
    """The per-piece guess, checked, and a search where wrong (the former ``_index``)."""
    n = frame.s.shape[1]
    s = np.asarray(s, dtype=np.float64)
    if rows is None:
        r = np.broadcast_to(
            np.arange(frame.batch_size).reshape((-1,) + (1,) * (s.ndim - 1)), s.shape
        )
    else:
        r = np.broadcast_to(rows, np.broadcast_shapes(s.shape, np.shape(rows)))
        s = np.broadcast_to(s, r.shape)
    row = frame._row_table[r]
    x = np.minimum(np.maximum(s, row[..., 0]), row[..., 3])
    pre = (x - row[..., 0]) * row[..., 4] + row[..., 5]
    real = (x - row[..., 1]) * row[..., 6] + row[..., 7]
    post = (x - row[..., 2]) * row[..., 8] + row[..., 9]
    guess = np.where(x < row[..., 1], pre, np.where(x >= row[..., 2], post, real))
    g = np.minimum(guess.astype(np.int64), r * n + n - 2)
    fs = frame.s.reshape(-1)
    wrong = (fs[g] > x) | (x >= fs[g + 1])
    if wrong.any():
        rw = r[wrong]
        flat, lo0, rng_, span = frame._search
        q = np.clip(s[wrong] - lo0[rw], 0.0, rng_[rw]) + span * rw
        g[wrong] = np.clip(np.searchsorted(flat, q, side="right") - 1, rw * n, rw * n + n - 2)
    return g, fs[g], fs[g + 1]


def _project_reference(frame, points, s_guess, iterations, rows):
    """Every point through every Gauss-Newton step (the former ``project``)."""
    s = np.asarray(s_guess, dtype=np.float64)
    shape = np.broadcast_shapes(s.shape, points.shape[:-1])
    r = (
        np.broadcast_to(np.arange(frame.batch_size).reshape((-1,) + (1,) * (s.ndim - 1)), shape)
        if rows is None
        else np.broadcast_to(rows, shape)
    )
    s_min, s_max = frame._row_table[r, 10], frame._row_table[r, 11]
    fx, fy = frame.xy[..., 0].reshape(-1), frame.xy[..., 1].reshape(-1)
    tx_f, ty_f, k_f = frame._segments
    px, py = points[..., 0], points[..., 1]
    d = np.zeros(shape)
    for _ in range(iterations):
        g, lo, _ = _index_reference(frame, s, rows)
        tx, ty = tx_f[g], ty_f[g]
        ex, ey = px - fx[g], py - fy[g]
        s = np.minimum(np.maximum(lo + (ex * tx + ey * ty) * k_f[g], s_min), s_max)
        d = tx * ey - ty * ex
    return s, d


def _points(frame: RouteFrame, rng: np.random.Generator, count: int, spread: float):
    """Points around each row's route (some far off it, some beyond its ends)."""
    s = rng.uniform(frame.s[:, :1] - 20.0, frame.s[:, -1:] + 20.0, (frame.batch_size, count))
    xy, yaw = frame.pose(s)
    off = rng.normal(0.0, spread, s.shape)
    pts = xy + off[..., None] * np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    return pts, s + rng.normal(0.0, 2.0, s.shape)


@pytest.mark.parametrize("iterations", [1, 2, 3, 5])
@pytest.mark.parametrize("spread", [0.5, 10.0, 80.0])
def test_project_segments_is_the_plain_projection(iterations, spread):
    frame = _frame()
    rng = np.random.default_rng(iterations + int(spread))
    pts, guess = _points(frame, rng, 400, spread)
    # Rows implied (B, Q), rows given flat (Q,), and a guess broadcast against the points.
    s_ref, d_ref = _project_reference(frame, pts, guess, iterations, None)
    s, d, seg = frame.project_segments(pts, guess, iterations)
    np.testing.assert_array_equal(s, s_ref)
    np.testing.assert_array_equal(d, d_ref)
    known = seg >= 0
    np.testing.assert_array_equal(seg[known], _index_reference(frame, s, None)[0][known])
    rows = np.repeat(np.arange(frame.batch_size), pts.shape[1])
    s_f, d_f, _ = frame.project_segments(pts.reshape(-1, 2), guess.reshape(-1), iterations, rows)
    np.testing.assert_array_equal(s_f, s_ref.reshape(-1))
    np.testing.assert_array_equal(d_f, d_ref.reshape(-1))
    pts4 = pts.reshape(frame.batch_size, -1, 4, 2)
    g4 = guess.reshape(frame.batch_size, -1, 4)[..., :1]
    s4_ref, d4_ref = _project_reference(frame, pts4, g4, iterations, None)
    s4, d4 = frame.project(pts4, g4, iterations)
    np.testing.assert_array_equal(s4, s4_ref)
    np.testing.assert_array_equal(d4, d4_ref)


def test_index_and_sampling_match_the_reference():
    frame = _frame()
    rng = np.random.default_rng(7)
    s = rng.uniform(frame.s[:, :1] - 60.0, frame.s[:, -1:] + 60.0, (frame.batch_size, 500))
    for rows in (None, np.arange(frame.batch_size)[:, None]):
        g, lo, hi = frame._index(s, rows)
        g_ref, lo_ref, hi_ref = _index_reference(frame, s, rows)
        np.testing.assert_array_equal(g, g_ref)
        np.testing.assert_array_equal(lo, lo_ref)
        np.testing.assert_array_equal(hi, hi_ref)
    fields = ("yaw", "left_clearance", "speed_limit")
    seg = np.where(rng.random(s.shape) < 0.3, -1, g)  # some not known
    for a, b in zip(
        frame.sample_segments(s, seg, fields), frame.sample_fields(s, fields), strict=True
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("row_windows", [False, True])
def test_nearest_segments_is_the_segment_of_the_nearest_sample(row_windows):
    frame = _frame()
    rng = np.random.default_rng(11)
    pts, _ = _points(frame, rng, 50, 30.0)
    s_min = frame.s[:, 0] + 5.0
    s_max = frame.s[:, -1] - 5.0
    rows = np.repeat(np.arange(frame.batch_size), 50)
    flat = pts.reshape(-1, 2)
    windows = (s_min, s_max) if row_windows else (s_min[rows], s_max[rows])
    s, seg = frame.nearest_segments(flat, *windows, stride=3, rows=rows, row_windows=row_windows)
    # The brute-force nearest sample inside each point's window.
    grid_s = frame.s[rows, ::3]
    gxy = frame.xy[rows, ::3]
    dist = np.sum((gxy - flat[:, None]) ** 2, -1)
    dist[(grid_s < s_min[rows, None]) | (grid_s > s_max[rows, None])] = np.inf
    np.testing.assert_array_equal(s, grid_s[np.arange(len(rows)), np.argmin(dist, -1)])
    np.testing.assert_array_equal(seg, _index_reference(frame, s, rows)[0])
    s_b, seg_b = frame.nearest_segments(pts, s_min, s_max, stride=3)
    np.testing.assert_array_equal(s_b.reshape(-1), s)
    np.testing.assert_array_equal(seg_b.reshape(-1), seg)


@pytest.mark.parametrize("w", [1, 2, 3, 5, 11, 21])
@pytest.mark.parametrize("n", [1, 4, 11, 240])
def test_forward_min_is_scipys_minimum_filter(w, n):
    x = np.random.default_rng(n * w).normal(size=(3, 2, n))
    ref = minimum_filter1d(x, size=w, axis=-1, origin=-(w // 2), mode="nearest")
    np.testing.assert_array_equal(forward_min(x, w), ref)
