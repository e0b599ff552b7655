"""A batched Frenet frame of the route reference, for planners that work in arc length.

``RouteFrame`` cleans a padded ``PlannerInput`` route batch once (valid samples sorted by arc
length, padding replaced by a straight extension past the route's end) so that lookups
``s -> (x, y, yaw, speed limit, clearances)`` and projections ``(x, y) -> (s, d)`` are vectorised
over all ``B`` scenarios at once: one flattened ``searchsorted`` serves every row.

Conventions: ``s`` is the route-absolute arc length (m); ``d`` the signed lateral offset (m,
+ = left of travel); rows are scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dtccl.geometry import FloatArray, wrap_angle

_EXTENSION_STEP = 5.0  # m between the synthetic samples that replace the padding
_PRE_SAMPLES = 8  # synthetic samples (40 m) before the first real one
_FALLBACK_CLEARANCE = 2.25  # m, used only for rows without a usable reference
_FALLBACK_SPEED = 8.0  # m/s, idem


def uniform_interp(values: FloatArray, ds: float, sigma: FloatArray) -> FloatArray:
    """Linear interpolation of samples on a uniform grid ``0, ds, 2 ds, ...`` (last axis).

    ``values (..., M)`` or ``(..., M, C)`` is indexed by ``sigma (..., Q)`` (same leading
    axes); returns ``(..., Q)`` or ``(..., Q, C)``. Outside the grid the end segments are
    extrapolated linearly.
    """
    vector = values.ndim == sigma.ndim + 1
    m = values.shape[-2] if vector else values.shape[-1]
    u = sigma / ds
    i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
    frac = u - i
    if vector:
        lo = np.take_along_axis(values, i[..., None], axis=-2)
        hi = np.take_along_axis(values, i[..., None] + 1, axis=-2)
        return lo + frac[..., None] * (hi - lo)
    lo = np.take_along_axis(values, i, axis=-1)
    hi = np.take_along_axis(values, i + 1, axis=-1)
    return lo + frac * (hi - lo)


@dataclass(frozen=True)
class RouteFrame:
    """The route reference of ``B`` scenarios as clean rows ``(B, N)``.

    - ``s (B, N)`` strictly increasing; 8 samples before the real ones and those past them
      are straight extensions of the first / last valid sample (every 5 m), so a bus just
      before the cropped reference or queries past its end stay well defined
    - ``xy (B, N, 2)``, ``yaw (B, N)`` (unwrapped along the row), ``speed_limit``,
      ``left_clearance``, ``right_clearance`` ``(B, N)``
    - ``n_valid (B,)``: real samples per row (rows with < 2 get a synthetic straight road
      along the ego's heading, ``fallback (B,)`` True)
    """

    s: FloatArray
    xy: FloatArray
    yaw: FloatArray
    speed_limit: FloatArray
    left_clearance: FloatArray
    right_clearance: FloatArray
    n_valid: np.ndarray
    fallback: np.ndarray
    extra: tuple[FloatArray, ...] = ()

    @classmethod
    def from_arrays(
        cls,
        ref_xy: FloatArray,
        ref_yaw: FloatArray,
        ref_s: FloatArray,
        speed_limit: FloatArray,
        left_clearance: FloatArray,
        right_clearance: FloatArray,
        valid: np.ndarray,
        ego_pose: FloatArray,
        extra: tuple[FloatArray, ...] | None = None,
    ) -> RouteFrame:
        """Build from padded ``(B, N)`` route arrays; ``ego_pose (B, >=3)`` for fallbacks.

        ``extra``: more per-sample ``(B, N)`` fields (e.g. guardrail flags) to carry along in
        the same order, held at their last valid value past the end (0 on fallback rows).
        """
        extra = tuple(np.asarray(x, dtype=np.float64) for x in (extra or ()))
        b, n = ref_s.shape
        n = max(n, 2)
        valid = np.asarray(valid, dtype=bool)
        if ref_s.shape[1] < 2:  # pad to two columns so every row has a segment
            pad = 2 - ref_s.shape[1]

            def _pad(a: np.ndarray) -> np.ndarray:
                width = [(0, 0), (0, pad)] + [(0, 0)] * (a.ndim - 2)
                return np.pad(a, width)

            ref_xy, ref_yaw, ref_s = _pad(ref_xy), _pad(ref_yaw), _pad(ref_s)
            speed_limit, left_clearance = _pad(speed_limit), _pad(left_clearance)
            right_clearance, valid = _pad(right_clearance), _pad(valid)
            extra = tuple(_pad(x) for x in extra)
        finite = (
            np.isfinite(ref_s)
            & np.all(np.isfinite(ref_xy), axis=-1)
            & np.isfinite(ref_yaw)
            & np.isfinite(speed_limit)
        )
        valid = valid & finite
        key = np.where(valid, ref_s, np.inf)
        order = np.argsort(key, axis=1, kind="stable")
        rows = np.arange(b)[:, None]
        n_valid = valid.sum(axis=1)
        s = np.where(valid, ref_s, 0.0)[rows, order]
        xy = np.where(valid[..., None], ref_xy, 0.0)[rows, order]
        yaw = np.where(valid, ref_yaw, 0.0)[rows, order]
        lim = np.where(valid, speed_limit, 0.0)[rows, order]
        left = np.where(valid & np.isfinite(left_clearance), left_clearance, 0.0)[rows, order]
        right = np.where(valid & np.isfinite(right_clearance), right_clearance, 0.0)[rows, order]
        ext_f = [np.where(valid & np.isfinite(x), x, 0.0)[rows, order] for x in extra]

        fallback = n_valid < 2
        if np.any(fallback):  # synthetic straight road along the ego's heading
            f = np.flatnonzero(fallback)
            s_f = _EXTENSION_STEP * (np.arange(n, dtype=np.float64) - 4.0)
            hd = ego_pose[f, 2]
            s[f] = s_f
            xy[f] = (
                ego_pose[f, None, :2]
                + s_f[None, :, None] * np.stack([np.cos(hd), np.sin(hd)], -1)[:, None, :]
            )
            yaw[f] = hd[:, None]
            one = n_valid[f] == 1
            lim[f] = np.where(one[:, None], lim[f, :1], _FALLBACK_SPEED)
            left[f] = _FALLBACK_CLEARANCE
            right[f] = _FALLBACK_CLEARANCE
            for x in ext_f:
                x[f] = 0.0
            n_valid = np.where(fallback, n, n_valid)

        yaw = np.unwrap(yaw, axis=1)
        # Enforce strictly increasing arc length on the valid part (guards duplicates).
        idx = np.arange(n)[None, :]
        in_valid = idx < n_valid[:, None]
        eps = 1e-6 * idx
        s = np.where(in_valid, np.maximum.accumulate(np.where(in_valid, s - eps, -np.inf), 1), s)
        s = np.where(in_valid, s + eps, s)
        # Replace padding with a straight extension of the last valid sample.
        last = np.clip(n_valid - 1, 0, n - 1)
        pad = ~in_valid
        if np.any(pad):
            k = (idx - last[:, None]).astype(np.float64)
            s_last = s[np.arange(b), last][:, None]
            yaw_last = yaw[np.arange(b), last][:, None]
            xy_last = xy[np.arange(b), last][:, None, :]
            ext = _EXTENSION_STEP * k
            s = np.where(pad, s_last + ext, s)
            dirv = np.stack([np.cos(yaw_last), np.sin(yaw_last)], -1)
            xy = np.where(pad[..., None], xy_last + ext[..., None] * dirv, xy)
            yaw = np.where(pad, yaw_last, yaw)
            for arr in (lim, left, right, *ext_f):
                arr[pad] = np.broadcast_to(arr[np.arange(b), last][:, None], arr.shape)[pad]
        # And a straight extension before the first sample: a bus that starts before the
        # cropped reference projects onto it instead of onto the first point.
        k = np.arange(-_PRE_SAMPLES, 0, dtype=np.float64)[None, :] * _EXTENSION_STEP  # (1, K)
        pre_yaw = yaw[:, :1]
        dirv = np.stack([np.cos(pre_yaw), np.sin(pre_yaw)], -1)  # (B, 1, 2)
        s = np.concatenate([s[:, :1] + k, s], 1)
        xy = np.concatenate([xy[:, :1] + k[..., None] * dirv, xy], 1)
        yaw = np.concatenate([np.repeat(pre_yaw, _PRE_SAMPLES, 1), yaw], 1)
        lim, left, right = (
            np.concatenate([np.repeat(x[:, :1], _PRE_SAMPLES, 1), x], 1) for x in (lim, left, right)
        )
        ext_f = [np.concatenate([np.repeat(x[:, :1], _PRE_SAMPLES, 1), x], 1) for x in ext_f]
        return cls(
            s=s,
            xy=xy,
            yaw=yaw,
            speed_limit=np.maximum(lim, 0.0),
            left_clearance=left,
            right_clearance=right,
            n_valid=n_valid,
            fallback=fallback,
            extra=tuple(ext_f),
        )

    @property
    def batch_size(self) -> int:
        return self.s.shape[0]

    @cached_property
    def _search(self) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Flattened search grid: rows shifted apart by ``span`` so one searchsorted serves all."""
        lo = self.s[:, 0]
        rng = self.s[:, -1] - lo
        span = float(rng.max(initial=0.0)) + 1.0
        flat = (self.s - lo[:, None] + span * np.arange(self.batch_size)[:, None]).ravel()
        return flat, lo, rng, span

    @cached_property
    def _flat_fields(self) -> dict[str, FloatArray]:
        out = {
            name: getattr(self, name).reshape(-1)
            for name in ("s", "yaw", "speed_limit", "left_clearance", "right_clearance")
        }
        out["xy"] = self.xy.reshape(-1, 2)
        for i, x in enumerate(self.extra):
            out[f"extra{i}"] = x.reshape(-1)
        return out

    def _rows(self, s: FloatArray, rows: np.ndarray | None) -> np.ndarray:
        if rows is not None:
            return np.broadcast_to(rows, np.shape(s))
        b = self.batch_size
        return np.broadcast_to(np.arange(b).reshape((b,) + (1,) * (np.ndim(s) - 1)), np.shape(s))

    def locate(
        self, s: FloatArray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, FloatArray]:
        """Flat index of the segment start and fraction for arc lengths ``s``.

        ``s (B, ...)`` with ``rows=None``; otherwise ``s`` and ``rows`` (row of each query)
        broadcast together. The fraction may leave ``[0, 1]`` (extrapolation).
        """
        s = np.asarray(s, dtype=np.float64)
        r = self._rows(s, rows)
        flat, lo, rng, span = self._search
        n = self.s.shape[1]
        q = np.clip(s - lo[r], 0.0, rng[r]) + span * r
        g = np.searchsorted(flat, q, side="right") - 1
        g = np.clip(g, r * n, r * n + n - 2)
        fs = self._flat_fields["s"]
        frac = (s - fs[g]) / (fs[g + 1] - fs[g])
        return g, frac

    def _gather(self, name: str, g: np.ndarray, frac: FloatArray) -> FloatArray:
        f = self._flat_fields[name]
        lo, hi = f[g], f[g + 1]
        if f.ndim == 2:
            return lo + frac[..., None] * (hi - lo)
        return lo + frac * (hi - lo)

    def sample(
        self, s: FloatArray, field: str, clamp: bool = True, rows: np.ndarray | None = None
    ) -> FloatArray:
        """A per-sample field (``"speed_limit"``, ``"left_clearance"``, ``"extra0"``, ...) at
        ``s``; ``clamp`` holds the end values outside the reference instead of extrapolating.
        """
        g, frac = self.locate(s, rows)
        if clamp:
            frac = np.clip(frac, 0.0, 1.0)
        return self._gather(field, g, frac)

    def sample_fields(
        self, s: FloatArray, fields: tuple[str, ...], rows: np.ndarray | None = None
    ) -> tuple[FloatArray, ...]:
        """Several per-sample fields at ``s`` with one search (end values held outside)."""
        g, frac = self.locate(s, rows)
        frac = np.clip(frac, 0.0, 1.0)
        return tuple(self._gather(name, g, frac) for name in fields)

    def pose(self, s: FloatArray, rows: np.ndarray | None = None) -> tuple[FloatArray, FloatArray]:
        """Centerline point ``(..., 2)`` and smooth heading ``(...)`` at ``s``.

        The heading is interpolated between samples (not the chord's), so offsets along the
        normal have no kinks at the vertices.
        """
        g, frac = self.locate(s, rows)
        return self._gather("xy", g, frac), self._gather("yaw", g, np.clip(frac, 0.0, 1.0))

    def to_xy(
        self, s: FloatArray, d: FloatArray, rows: np.ndarray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Frenet ``(s, d)`` -> Cartesian point ``(..., 2)`` and route yaw ``(...)``."""
        xy, yaw = self.pose(s, rows)
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)
        return xy + np.asarray(d)[..., None] * normal, yaw

    def project_ego(self, pose: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Exact projection of one pose per row ``(B, >=3)`` -> ``s (B,)``, ``d (B,)``.

        Segments pointing more than 90 degrees away from the pose's heading are avoided (a
        route passing the same street twice, in opposite directions), unless all do.
        """
        a = self.xy[:, :-1]  # (B, N-1, 2)
        ab = self.xy[:, 1:] - a
        seg_len2 = np.maximum(np.sum(ab * ab, -1), 1e-12)
        ap = pose[:, None, :2] - a
        t = np.clip(np.sum(ap * ab, -1) / seg_len2, 0.0, 1.0)
        foot = a + t[..., None] * ab
        dist2 = np.sum((pose[:, None, :2] - foot) ** 2, -1)
        seg_yaw = np.arctan2(ab[..., 1], ab[..., 0])
        wrong_way = np.abs(wrap_angle(seg_yaw - pose[:, None, 2])) > 0.5 * np.pi
        all_wrong = np.all(wrong_way, axis=1, keepdims=True)
        cost = dist2 + np.where(wrong_way & ~all_wrong, 1e6, 0.0)
        best = np.argmin(cost, axis=1)
        rows = np.arange(self.batch_size)
        s = self.s[rows, best] + t[rows, best] * (self.s[rows, best + 1] - self.s[rows, best])
        cross = ab[rows, best, 0] * ap[rows, best, 1] - ab[rows, best, 1] * ap[rows, best, 0]
        d = np.sign(cross) * np.sqrt(dist2[rows, best])
        return s, d

    def project(
        self,
        points: FloatArray,
        s_guess: FloatArray,
        iterations: int = 3,
        rows: np.ndarray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Project points ``(..., 2)`` near arc lengths ``s_guess (...)`` -> ``(s, d)``.

        ``s_guess (B, ...)`` with ``rows=None``, else ``rows`` gives each query's scenario.
        Local Gauss-Newton steps along the chord of the current segment (each step is the
        exact projection onto that segment's line), so the guess must be within a few
        segments of the answer on curved stretches; exact on straight ones.
        """
        s = np.asarray(s_guess, dtype=np.float64)
        r = self._rows(s, rows)
        fs, fxy = self._flat_fields["s"], self._flat_fields["xy"]
        s_min, s_max = self.s[:, 0][r] - 50.0, self.s[:, -1][r] + 50.0
        d = np.zeros_like(s)
        for _ in range(iterations):
            g, _ = self.locate(s, r)
            a = fxy[g]
            seg = fxy[g + 1] - a
            seg_len = np.maximum(np.sqrt(np.sum(seg * seg, -1)), 1e-9)
            tx, ty = seg[..., 0] / seg_len, seg[..., 1] / seg_len
            ex, ey = points[..., 0] - a[..., 0], points[..., 1] - a[..., 1]
            along = ex * tx + ey * ty
            s = np.clip(fs[g] + along / seg_len * (fs[g + 1] - fs[g]), s_min, s_max)
            d = tx * ey - ty * ex
        return s, d

    def nearest_s(
        self,
        points: FloatArray,
        s_min: FloatArray,
        s_max: FloatArray,
        stride: int = 1,
        rows: np.ndarray | None = None,
    ) -> FloatArray:
        """Arc length of the nearest sample to each point within ``[s_min, s_max]``.

        A coarse search (every ``stride``-th sample) to seed ``project``. Either points
        ``(B, Q, 2)`` with windows ``(B,)``, or, with ``rows (Q,)``, points ``(Q, 2)`` with
        windows ``(Q,)``. The window keeps a looping route from capturing far-away points.
        """
        sub = slice(None, None, max(int(stride), 1))
        grid_s = self.s[:, sub]  # (B, Ns)
        grid_xy = self.xy[:, sub]
        if rows is not None:
            gs, gxy = grid_s[rows], grid_xy[rows]  # (Q, Ns)
            inside = (gs >= s_min[:, None]) & (gs <= s_max[:, None])
            dx = points[:, None, 0] - gxy[..., 0]
            dy = points[:, None, 1] - gxy[..., 1]
            best = np.argmin(dx * dx + dy * dy + np.where(inside, 0.0, 1e12), axis=-1)
            return gs[np.arange(len(rows)), best]
        inside = (grid_s >= s_min[:, None]) & (grid_s <= s_max[:, None])
        dx = points[:, :, None, 0] - grid_xy[:, None, :, 0]
        dy = points[:, :, None, 1] - grid_xy[:, None, :, 1]
        dist2 = dx * dx + dy * dy + np.where(inside, 0.0, 1e12)[:, None, :]
        best = np.argmin(dist2, axis=-1)
        return np.take_along_axis(grid_s, best, 1)
