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
from typing import TYPE_CHECKING

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.planners.compiled import kernels as _kernels

if TYPE_CHECKING:
    from dtccl.sim.planner_interface import PlannerInput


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
    lead = values.shape[:-2] if vector else values.shape[:-1]
    if lead == sigma.shape[:-1]:  # flat gathers (faster than take_along_axis)
        c = values.shape[-1] if vector else 1
        n_lead = int(np.prod(lead, dtype=np.int64))
        base = (np.arange(n_lead, dtype=np.int64) * m).reshape(*lead, 1)
        flat = np.ascontiguousarray(values).reshape(-1)
        g = (base + i) * c
        if not vector:
            lo = flat[g]
            return lo + frac * (flat[g + 1] - lo)
        out = np.empty(sigma.shape + (c,))
        for ch in range(c):
            lo = flat[g + ch]
            out[..., ch] = lo + frac * (flat[g + c + ch] - lo)
        return out
    if vector:
        lo = np.take_along_axis(values, i[..., None], axis=-2)
        hi = np.take_along_axis(values, i[..., None] + 1, axis=-2)
        return lo + frac[..., None] * (hi - lo)
    lo = np.take_along_axis(values, i, axis=-1)
    hi = np.take_along_axis(values, i + 1, axis=-1)
    return lo + frac * (hi - lo)


def cos_sin(angle: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``cos`` and ``sin`` (float64) of float64 angles to within about 1e-7, several times
    faster than numpy's float64 ones on large arrays: evaluated in float32 at the angle
    rounded to float32, then corrected to first order for that rounding (so large unwrapped
    angles keep the same absolute accuracy)."""
    angle = np.asarray(angle, dtype=np.float64)
    a32 = angle.astype(np.float32)
    rest = angle - a32
    c = np.cos(a32).astype(np.float64)
    s = np.sin(a32).astype(np.float64)
    return c - s * rest, s + c * rest


def uniform_interp_many(
    values: tuple[FloatArray, ...], ds: float, sigma: FloatArray
) -> tuple[FloatArray, ...]:
    """``uniform_interp`` of several scalar sample arrays ``(..., M)`` of one shape at the
    same ``sigma (..., Q)`` (same leading axes), the index computed once."""
    m = values[0].shape[-1]
    kernels = _kernels()
    lead = values[0].shape[:-1]
    if kernels is not None and sigma.shape[:-1] == lead and m >= 2:  # compiled, the same values
        rows = int(np.prod(lead, dtype=np.int64))
        vals = tuple(np.ascontiguousarray(v, dtype=np.float64).reshape(rows, m) for v in values)
        sig = np.ascontiguousarray(sigma, dtype=np.float64).reshape(rows, -1)
        out = tuple(np.empty(sig.shape) for _ in values)
        kernels.uniform_interp_rows(vals, float(ds), sig, out)
        return tuple(o.reshape(sigma.shape) for o in out)
    u = sigma / ds
    i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
    frac = u - i
    n_lead = int(np.prod(lead, dtype=np.int64))
    g = (np.arange(n_lead, dtype=np.int64) * m).reshape(*lead, 1) + i
    g1 = g + 1
    interpolated = []
    for v in values:
        flat = np.ascontiguousarray(v).reshape(-1)
        lo = flat[g]
        interpolated.append(lo + frac * (flat[g1] - lo))
    return tuple(interpolated)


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
    def from_input(cls, inputs: PlannerInput, ego_pose: FloatArray | None = None) -> RouteFrame:
        """The frame of a ``PlannerInput``'s route reference, with the guardrail flags carried
        as ``extra0`` (left) and ``extra1`` (right); ``ego_pose`` (default: ``inputs.ego``)
        places the synthetic road of rows without a usable reference."""
        return cls.from_arrays(
            np.asarray(inputs.ref_xy, dtype=np.float64),
            np.asarray(inputs.ref_yaw, dtype=np.float64),
            np.asarray(inputs.ref_s, dtype=np.float64),
            np.asarray(inputs.ref_speed_limit, dtype=np.float64),
            np.asarray(inputs.ref_left_clearance, dtype=np.float64),
            np.asarray(inputs.ref_right_clearance, dtype=np.float64),
            np.asarray(inputs.ref_valid, dtype=bool),
            inputs.ego if ego_pose is None else ego_pose,
            extra=(
                np.asarray(inputs.ref_guardrail_left, dtype=np.float64),
                np.asarray(inputs.ref_guardrail_right, dtype=np.float64),
            ),
        )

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
            & np.isfinite(ref_xy[..., 0])
            & np.isfinite(ref_xy[..., 1])
            & np.isfinite(ref_yaw)
            & np.isfinite(speed_limit)
        )
        valid = valid & finite
        key = np.where(valid, ref_s, np.inf)
        n_valid = valid.sum(axis=1)
        if np.all(key[:, 1:] >= key[:, :-1]):  # already sorted (the usual case)

            def arrange(x: np.ndarray) -> np.ndarray:
                return x

        else:
            order = np.argsort(key, axis=1, kind="stable")
            rows = np.arange(b)[:, None]

            def arrange(x: np.ndarray) -> np.ndarray:
                return x[rows, order]

        s = arrange(np.where(valid, ref_s, 0.0))
        xy = arrange(np.where(valid[..., None], ref_xy, 0.0))
        yaw = arrange(np.where(valid, ref_yaw, 0.0))
        lim = arrange(np.where(valid, speed_limit, 0.0))
        left = arrange(np.where(valid & np.isfinite(left_clearance), left_clearance, 0.0))
        right = arrange(np.where(valid & np.isfinite(right_clearance), right_clearance, 0.0))
        ext_f = [arrange(np.where(valid & np.isfinite(x), x, 0.0)) for x in extra]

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

        # Enforce strictly increasing arc length on the valid part (guards duplicates).
        idx = np.arange(n)[None, :]
        in_valid = idx < n_valid[:, None]
        # Unwrap (a no-op without jumps of pi or more between valid samples; the padding's
        # yaw is replaced below).
        jump = np.any((np.abs(np.diff(yaw, axis=1)) >= np.pi) & in_valid[:, 1:], axis=1)
        if jump.any():
            yaw[jump] = np.unwrap(yaw[jump], axis=1)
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
            xy = np.stack(
                [
                    np.where(pad, xy_last[..., 0] + ext * np.cos(yaw_last), xy[..., 0]),
                    np.where(pad, xy_last[..., 1] + ext * np.sin(yaw_last), xy[..., 1]),
                ],
                -1,
            )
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
        out["x"] = np.ascontiguousarray(self.xy[..., 0]).reshape(-1)
        out["y"] = np.ascontiguousarray(self.xy[..., 1]).reshape(-1)
        for i, x in enumerate(self.extra):
            out[f"extra{i}"] = x.reshape(-1)
        return out

    @cached_property
    def _segments(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per flat segment start: unit chord ``(tx, ty)`` and ``ds / chord length``."""
        dx = np.diff(self.xy[..., 0], axis=1, append=self.xy[:, -1:, 0])
        dy = np.diff(self.xy[..., 1], axis=1, append=self.xy[:, -1:, 1])
        dsr = np.diff(self.s, axis=1, append=self.s[:, -1:])
        length = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-9)
        return (dx / length).ravel(), (dy / length).ravel(), (dsr / length).ravel()

    @cached_property
    def _chords(self) -> tuple[FloatArray, ...]:
        """Per segment ``(B, N - 1)``: start ``x, y``, chord ``dx, dy`` and its length²."""
        x, y = self.xy[..., 0], self.xy[..., 1]
        ax, ay = x[:, :-1], y[:, :-1]
        abx, aby = x[:, 1:] - ax, y[:, 1:] - ay
        return ax, ay, abx, aby, np.maximum(abx * abx + aby * aby, 1e-12)

    def _rows(self, s: FloatArray, rows: np.ndarray | None) -> np.ndarray:
        if rows is not None:
            return np.broadcast_to(rows, np.shape(s))
        b = self.batch_size
        return np.broadcast_to(np.arange(b).reshape((b,) + (1,) * (np.ndim(s) - 1)), np.shape(s))

    @cached_property
    def _row_table(self) -> FloatArray:
        """Per row ``(B, 12)``, to guess a segment index from an arc length: the three
        uniformly spaced pieces of a row as ``from_arrays`` lays it out (straight extension
        before, the real samples, extension after) by their bounds ``s_first, s_a, s_b`` and
        ``s_cap`` (inside the last segment); per piece its samples per metre and the flat
        index where it starts; the projection's bounds ``s_first - 50, s_last + 50``.
        ``_index`` checks every guess (and searches where it is wrong)."""
        b, n = self.s.shape
        rows = np.arange(b)
        ia = np.full(b, min(_PRE_SAMPLES, n - 2))
        ib = np.clip(ia + np.asarray(self.n_valid) - 1, ia + 1, n - 1)
        s = self.s
        s_first, s_a, s_b, s_last = s[:, 0], s[rows, ia], s[rows, ib], s[:, -1]

        def rate(count: np.ndarray, width: FloatArray) -> FloatArray:
            return np.where(width > 0, count / np.where(width > 0, width, 1.0), 0.0)

        base = (rows * n).astype(np.float64)
        cols = (
            s_first,
            s_a,
            s_b,
            s[:, -2] + 0.5 * (s[:, -1] - s[:, -2]),  # 3: s_cap
            rate(ia, s_a - s_first),  # 4: before the real samples
            base,
            rate(ib - ia, s_b - s_a),  # 6: the real samples
            base + ia,
            rate(n - 1 - ib, s_last - s_b),  # 8: past them
            base + ib,
            s_first - 50.0,  # 10, 11: the projection's bounds
            s_last + 50.0,
        )
        return np.stack(cols, 1)

    def locate(
        self, s: FloatArray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, FloatArray]:
        """Flat index of the segment start and fraction for arc lengths ``s``.

        ``s (B, ...)`` with ``rows=None``; otherwise ``s`` and ``rows`` (row of each query)
        broadcast together. The fraction may leave ``[0, 1]`` (extrapolation).

        The index is guessed from the row's (piecewise) uniform spacing, checked against the
        samples and searched for only where the guess is wrong (a non-uniform reference).
        """
        g, lo, hi = self._index(s, rows)
        return g, (s - lo) / (hi - lo)

    @cached_property
    def _row_params(self) -> tuple[np.ndarray, ...]:
        """Per row ``(B,)``, contiguous (cheap to gather per query): ``s_first``, ``s_cap``
        (the clamp of ``_index``), the real samples' guess ``index ~ s * rate + offset``,
        the row's first and last flat segment, and the projection's bounds."""
        t = self._row_table
        b, n = self.s.shape
        start = np.arange(b, dtype=np.int64) * n
        return (
            np.ascontiguousarray(t[:, 0]),
            np.ascontiguousarray(t[:, 3]),
            np.ascontiguousarray(t[:, 6]),
            t[:, 7] - t[:, 1] * t[:, 6],
            start,
            start + (n - 2),
            np.ascontiguousarray(t[:, 10]),
            np.ascontiguousarray(t[:, 11]),
        )

    def _flat_rows(self, shape: tuple[int, ...], rows: np.ndarray | None) -> np.ndarray:
        """The row of every query of ``shape`` (flat, C order): ``rows`` broadcast, or the
        leading axis where ``rows`` is None."""
        if rows is None:
            inner = int(np.prod(shape[1:], dtype=np.int64))
            return np.repeat(np.arange(self.batch_size, dtype=np.int64), inner)
        return np.broadcast_to(np.asarray(rows), shape).reshape(-1)

    def _index(
        self, s: FloatArray, rows: np.ndarray | None
    ) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """``locate``'s flat segment index and the arc lengths at its two ends."""
        s = np.asarray(s, dtype=np.float64)
        pr = self._row_params
        if rows is None:  # the row's values broadcast along the query axes
            shape = s.shape
            lead = (self.batch_size,) + (1,) * (s.ndim - 1)
            par = tuple(x.reshape(lead) for x in pr[:6])
            s_f = s
        else:
            shape = np.broadcast_shapes(s.shape, np.shape(rows))
            r = self._flat_rows(shape, rows)
            s_f = np.broadcast_to(s, shape).reshape(-1)
            par = tuple(x[r] for x in pr[:6])
        g, lo, hi = self._index_flat(s_f, None if rows is None else r, par)
        return g.reshape(shape), lo.reshape(shape), hi.reshape(shape)

    def _index_flat(
        self, s: FloatArray, r: np.ndarray | None, par: tuple[np.ndarray, ...]
    ) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """``_index`` of queries ``s``: flat ``(Q,)`` of rows ``r (Q,)``, or ``(B, ...)``
        with ``r`` None; ``par`` the first six ``_row_params`` of each query (broadcast).
        The guess from the real samples' spacing, checked; where wrong (the straight
        extensions, a non-uniform reference) the per-piece guess, checked, and a search
        where that is wrong too."""
        s_first, s_cap, rate, offset, start, last = par
        fs = self._flat_fields["s"]
        x = np.minimum(np.maximum(s, s_first), s_cap)
        g = np.maximum((x * rate + offset).astype(np.int64), start)
        np.minimum(g, last, out=g)
        lo, hi = fs[g], fs[g + 1]
        wrong = np.flatnonzero((lo > x) | (x >= hi))
        if wrong.size:
            # The row of each (flat) wrong query.
            r_w = wrong // max(s.size // self.batch_size, 1) if r is None else r[wrong]
            g_f, lo_f, hi_f = g.reshape(-1), lo.reshape(-1), hi.reshape(-1)
            g_w, lo_w, hi_w = self._index_pieces(s.reshape(-1)[wrong], x.reshape(-1)[wrong], r_w)
            g_f[wrong], lo_f[wrong], hi_f[wrong] = g_w, lo_w, hi_w
        return g, lo, hi

    def _index_pieces(
        self, s: FloatArray, x: FloatArray, r: np.ndarray
    ) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """``_index_flat`` for its wrong guesses: ``s``, its clamp ``x`` and rows ``r``
        (all ``(Q,)``)."""
        n = self.s.shape[1]
        t = self._row_table
        c = [t[:, i][r] for i in range(10)]
        pre = (x - c[0]) * c[4] + c[5]
        real = (x - c[1]) * c[6] + c[7]
        post = (x - c[2]) * c[8] + c[9]
        guess = np.where(x < c[1], pre, np.where(x >= c[2], post, real))
        g = np.minimum(guess.astype(np.int64), r * n + (n - 2))
        fs = self._flat_fields["s"]
        lo, hi = fs[g], fs[g + 1]
        wrong = (lo > x) | (x >= hi)
        if wrong.any():  # not (piecewise) uniform here: search
            rw = r[wrong]
            flat, lo0, rng, span = self._search
            q = np.clip(s[wrong] - lo0[rw], 0.0, rng[rw]) + span * rw
            gw = np.searchsorted(flat, q, side="right") - 1
            g[wrong] = np.clip(gw, rw * n, rw * n + n - 2)
            lo, hi = fs[g], fs[g + 1]
        return g, lo, hi

    @cached_property
    def _stacks(self) -> dict[tuple[str, ...], FloatArray]:
        """Flat fields stacked ``(F, B * N)`` for ``kernels.sample_fields``, by names."""
        return {}

    def _lookup(
        self,
        s: FloatArray,
        rows: np.ndarray | None,
        names: tuple[str, ...],
        clamp: tuple[bool, ...],
        segments: np.ndarray | None = None,
    ) -> tuple[FloatArray, ...] | None:
        """``locate`` (or the known ``segments``, -1: looked up) and ``_gather`` of the flat
        fields ``names`` (fractions held in [0, 1] where ``clamp``), compiled; the same
        values. None where the kernels are not available."""
        kernels = _kernels()
        if kernels is None:
            return None
        s = np.asarray(s, dtype=np.float64)
        shape = s.shape if rows is None else np.broadcast_shapes(s.shape, np.shape(rows))
        if segments is not None:
            shape = s.shape
        r = np.asarray(self._flat_rows(shape, rows), dtype=np.int64)
        sf = np.ascontiguousarray(np.broadcast_to(s, shape)).reshape(-1)
        g = np.zeros(0, dtype=np.int64)
        if segments is not None:
            g = np.array(np.broadcast_to(segments, shape), dtype=np.int64).reshape(-1)
        stack = self._stacks.get(names)
        if stack is None:
            stack = self._stacks[names] = np.stack([self._flat_fields[n] for n in names])
        out = np.empty((len(names), sf.size))
        fs, _, row_params, _, _, table, search, search_rows, n = self._kernel_tables
        kernels.sample_fields(
            sf, r, g, stack, np.asarray(clamp, dtype=np.bool_), fs, row_params, table,
            search, search_rows, n, out,
        )  # fmt: skip
        return tuple(o.reshape(shape) for o in out)

    def _gather(self, name: str, g: np.ndarray, frac: FloatArray) -> FloatArray:
        f = self._flat_fields[name]
        if f.ndim == 2:  # per channel: gathers of single values are much faster than of pairs
            g1 = g + 1
            out = np.empty(np.shape(frac) + (f.shape[1],))
            for ch, name_ch in enumerate(("x", "y")):
                fc = self._flat_fields[name_ch]
                lo = fc[g]
                out[..., ch] = lo + frac * (fc[g1] - lo)
            return out
        lo, hi = f[g], f[g + 1]
        return lo + frac * (hi - lo)

    def sample(
        self, s: FloatArray, field: str, clamp: bool = True, rows: np.ndarray | None = None
    ) -> FloatArray:
        """A per-sample field (``"speed_limit"``, ``"left_clearance"``, ``"extra0"``, ...) at
        ``s``; ``clamp`` holds the end values outside the reference instead of extrapolating.
        """
        out = self._lookup(s, rows, (field,), (clamp,))
        if out is not None:
            return out[0]
        g, frac = self.locate(s, rows)
        if clamp:
            frac = np.clip(frac, 0.0, 1.0)
        return self._gather(field, g, frac)

    def sample_fields(
        self, s: FloatArray, fields: tuple[str, ...], rows: np.ndarray | None = None
    ) -> tuple[FloatArray, ...]:
        """Several per-sample fields at ``s`` with one search (end values held outside)."""
        out = self._lookup(s, rows, tuple(fields), (True,) * len(fields))
        if out is not None:
            return out
        g, frac = self.locate(s, rows)
        frac = np.clip(frac, 0.0, 1.0)
        return tuple(self._gather(name, g, frac) for name in fields)

    def pose(self, s: FloatArray, rows: np.ndarray | None = None) -> tuple[FloatArray, FloatArray]:
        """Centerline point ``(..., 2)`` and smooth heading ``(...)`` at ``s``.

        The heading is interpolated between samples (not the chord's), so offsets along the
        normal have no kinks at the vertices.
        """
        out = self._lookup(s, rows, ("x", "y", "yaw"), (False, False, True))
        if out is not None:
            return np.stack(out[:2], -1), out[2]
        g, frac = self.locate(s, rows)
        return self._gather("xy", g, frac), self._gather("yaw", g, np.clip(frac, 0.0, 1.0))

    def pose_fields(
        self, s: FloatArray, fields: tuple[str, ...], rows: np.ndarray | None = None
    ) -> tuple[FloatArray, ...]:
        """``pose`` and ``sample_fields`` at the same ``s`` with one search:
        ``(x, y, yaw, *fields)``."""
        names = ("x", "y", "yaw", *fields)
        out = self._lookup(s, rows, names, (False, False) + (True,) * (len(names) - 2))
        if out is not None:
            return out
        g, frac = self.locate(s, rows)
        held = np.clip(frac, 0.0, 1.0)
        return (
            self._gather("x", g, frac),
            self._gather("y", g, frac),
            self._gather("yaw", g, held),
            *(self._gather(name, g, held) for name in fields),
        )

    def pose_parts(
        self, s: FloatArray, rows: np.ndarray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``pose`` as ``x, y, yaw, cos(yaw), sin(yaw)``, each ``(...)`` (``cos_sin``'s)."""
        out = self._lookup(s, rows, ("x", "y", "yaw"), (False, False, True))
        if out is not None:
            x, y, yaw = out
            return x, y, yaw, *cos_sin(yaw)
        g, frac = self.locate(s, rows)
        x = self._gather("x", g, frac)
        y = self._gather("y", g, frac)
        yaw = self._gather("yaw", g, np.clip(frac, 0.0, 1.0))
        return x, y, yaw, *cos_sin(yaw)

    def to_xy(
        self, s: FloatArray, d: FloatArray, rows: np.ndarray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Frenet ``(s, d)`` -> Cartesian point ``(..., 2)`` and route yaw ``(...)``."""
        x, y, yaw, c, sn = self.pose_parts(s, rows)
        d = np.asarray(d)
        return np.stack([x - d * sn, y + d * c], axis=-1), yaw

    def project_ego(self, pose: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Exact projection of one pose per row ``(B, >=3)`` -> ``s (B,)``, ``d (B,)``.

        Segments pointing more than 90 degrees away from the pose's heading are avoided (a
        route passing the same street twice, in opposite directions), unless all do.
        """
        kernels = _kernels()
        if kernels is not None:  # compiled, the same values
            b, n = self.s.shape
            s, d = np.empty(b), np.empty(b)
            kernels.project_poses(
                np.ascontiguousarray(pose[:, 0], dtype=np.float64),
                np.ascontiguousarray(pose[:, 1], dtype=np.float64),
                np.cos(pose[:, 2]),
                np.sin(pose[:, 2]),
                self._flat_fields["x"].reshape(b, n),
                self._flat_fields["y"].reshape(b, n),
                self.s,
                s,
                d,
            )
            return s, d
        ax, ay, abx, aby, seg_len2 = self._chords
        px, py = pose[:, 0:1], pose[:, 1:2]
        apx, apy = px - ax, py - ay
        t = np.clip((apx * abx + apy * aby) / seg_len2, 0.0, 1.0)
        rx, ry = apx - t * abx, apy - t * aby
        dist2 = rx * rx + ry * ry
        # More than 90 degrees off the heading <=> negative dot product with it.
        wrong_way = abx * np.cos(pose[:, 2:3]) + aby * np.sin(pose[:, 2:3]) < 0.0
        all_wrong = np.all(wrong_way, axis=1, keepdims=True)
        cost = dist2 + np.where(wrong_way & ~all_wrong, 1e6, 0.0)
        best = np.argmin(cost, axis=1)
        rows = np.arange(self.batch_size)
        s = self.s[rows, best] + t[rows, best] * (self.s[rows, best + 1] - self.s[rows, best])
        cross = abx[rows, best] * apy[rows, best] - aby[rows, best] * apx[rows, best]
        d = np.sign(cross) * np.sqrt(dist2[rows, best])
        return s, d

    @cached_property
    def _kernel_tables(self) -> tuple[FloatArray | int, ...]:
        """What ``kernels.project_points`` reads: the segment records, the first six
        ``_row_params`` as columns ``(B, 6)``, the projection's bounds ``(B,)`` each, the
        first ten ``_row_table`` columns, the search grid and its ``lo, rng, span`` per row
        ``(B, 3)``, and ``N``."""
        pr = self._row_params
        flat, lo, rng, span = self._search
        fs, f = self._flat_fields["s"], self._flat_fields
        seg = np.zeros((fs.size, 8))
        seg[:, 0] = fs
        seg[:-1, 1] = fs[1:]
        seg[:, 2], seg[:, 3] = f["x"], f["y"]
        seg[:, 4], seg[:, 5], seg[:, 6] = self._segments
        return (
            fs,
            seg,
            np.ascontiguousarray(np.stack([np.asarray(x, dtype=np.float64) for x in pr[:6]], 1)),
            pr[6],
            pr[7],
            np.ascontiguousarray(self._row_table[:, :10]),
            flat,
            np.ascontiguousarray(np.stack([lo, rng, np.full_like(lo, span)], 1)),
            self.s.shape[1],
        )

    @cached_property
    def _segment_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Per flat segment start ``g``: the arc lengths ``[lo, hi)`` that ``_index`` puts in
        segment ``g``: ``[s_g, s_g+1)``, open below for a row's first segment and above for
        its last (``_index`` clamps into the reference)."""
        lo = self.s.copy()
        hi = np.empty_like(lo)
        hi[:, :-1] = self.s[:, 1:]
        hi[:, -1] = np.inf
        lo[:, 0] = -np.inf
        hi[:, -2] = np.inf
        return lo.reshape(-1), hi.reshape(-1)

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
        s, d, _ = self.project_segments(points, s_guess, iterations, rows)
        return s, d

    def project_segments(
        self,
        points: FloatArray,
        s_guess: FloatArray,
        iterations: int = 3,
        rows: np.ndarray | None = None,
        guess_segment: np.ndarray | None = None,
    ) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """``project``, plus the flat segment index of each answer's arc length (what
        ``locate`` finds for it; -1 where not known: a point still moving at the last step).
        ``guess_segment``: the segment of ``s_guess`` when known (``nearest_segments``'s),
        which saves the first search.

        The same numbers as ``project`` step by step, on flat copies of the queries; a step
        that ends in the segment it started from is a fixed point (the next step would
        compute the same), so such points leave the iteration early.
        """
        s0 = np.asarray(s_guess, dtype=np.float64)
        px, py = points[..., 0], points[..., 1]
        shape = np.broadcast_shapes(s0.shape, px.shape)
        if iterations <= 0:
            return np.array(np.broadcast_to(s0, shape)), np.zeros(shape), np.full(shape, -1)
        f = self._flat_fields
        fs, fx, fy = f["s"], f["x"], f["y"]
        tx_f, ty_f, k_f = self._segments
        lo_b, hi_b = self._segment_bounds
        pr = self._row_params
        if guess_segment is None:  # the first step's segments, on the guesses' own shape
            r0 = self._flat_rows(s0.shape, rows)
            g0 = self._index_flat(s0.reshape(-1), r0, tuple(x[r0] for x in pr[:6]))[0]
            g0 = g0.reshape(s0.shape)
        else:
            g0 = guess_segment
        r = self._flat_rows(shape, rows)
        kernels = _kernels()
        if kernels is not None:  # the same steps point by point, compiled
            flat = (
                np.array(np.broadcast_to(x, shape), dtype=dt).reshape(-1)
                for x, dt in ((px, np.float64), (py, np.float64), (g0, np.int64))
            )
            s, d = np.empty(r.shape), np.empty(r.shape)
            g: np.ndarray = np.empty(r.shape, dtype=np.int64)
            kernels.project_points(
                *flat, np.asarray(r, dtype=np.int64), iterations, *self._kernel_tables, s, d, g
            )
            return s.reshape(shape), d.reshape(shape), g.reshape(shape)
        g = np.array(np.broadcast_to(g0, shape)).reshape(-1)
        px = np.array(np.broadcast_to(px, shape)).reshape(-1)
        py = np.array(np.broadcast_to(py, shape)).reshape(-1)
        s_lo, s_hi = pr[6][r], pr[7][r]
        tx, ty = tx_f[g], ty_f[g]
        ex, ey = px - fx[g], py - fy[g]
        s = np.minimum(np.maximum(fs[g] + (ex * tx + ey * ty) * k_f[g], s_lo), s_hi)
        d = tx * ey - ty * ex
        # The points whose step left its segment go on (flat indices).
        active = np.flatnonzero((lo_b[g] > s) | (s >= hi_b[g]))
        par = None
        for _ in range(iterations - 1):
            if not active.size:
                break
            if 2 * active.size > s.size:  # most still move: a step for all
                if par is None:
                    par = tuple(x[r] for x in pr[:6])
                g, lo, _ = self._index_flat(s, r, par)
                tx, ty = tx_f[g], ty_f[g]
                ex, ey = px - fx[g], py - fy[g]
                s = np.minimum(np.maximum(lo + (ex * tx + ey * ty) * k_f[g], s_lo), s_hi)
                d = tx * ey - ty * ex
                active = np.flatnonzero((lo_b[g] > s) | (s >= hi_b[g]))
                continue
            r_a = r[active]
            par_a = tuple(x[r_a] for x in pr[:6]) if par is None else tuple(x[active] for x in par)
            g_a, lo, _ = self._index_flat(s[active], r_a, par_a)
            tx, ty = tx_f[g_a], ty_f[g_a]
            ex, ey = px[active] - fx[g_a], py[active] - fy[g_a]
            s_a = lo + (ex * tx + ey * ty) * k_f[g_a]
            s_a = np.minimum(np.maximum(s_a, s_lo[active]), s_hi[active])
            s[active] = s_a
            d[active] = tx * ey - ty * ex
            g[active] = g_a
            active = active[(lo_b[g_a] > s_a) | (s_a >= hi_b[g_a])]
        g[active] = -1
        return s.reshape(shape), d.reshape(shape), g.reshape(shape)

    def sample_segments(
        self,
        s: FloatArray,
        segments: np.ndarray,
        fields: tuple[str, ...],
        rows: np.ndarray | None = None,
    ) -> tuple[FloatArray, ...]:
        """``sample_fields`` at ``s`` whose flat segment index is known (``segments``, as
        ``project_segments`` gives them; -1 where not: those are searched)."""
        s = np.asarray(s, dtype=np.float64)
        out = self._lookup(s, rows, tuple(fields), (True,) * len(fields), segments=segments)
        if out is not None:
            return out
        g = np.array(np.broadcast_to(segments, s.shape))
        unknown = g < 0
        if unknown.any():
            g[unknown] = self._index(s[unknown], self._rows(s, rows)[unknown])[0]
        fs = self._flat_fields["s"]
        lo = fs[g]
        frac = np.clip((s - lo) / (fs[g + 1] - lo), 0.0, 1.0)
        return tuple(self._gather(name, g, frac) for name in fields)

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
        ``(B, Q, 2)`` with windows ``(B,)``, or, with ``rows (Q,)``, points ``(Q, ..., 2)``
        with windows ``(Q,)``. The window keeps a looping route from capturing far-away points.
        """
        return self.nearest_segments(points, s_min, s_max, stride, rows)[0]

    def nearest_segments(
        self,
        points: FloatArray,
        s_min: FloatArray,
        s_max: FloatArray,
        stride: int = 1,
        rows: np.ndarray | None = None,
        row_windows: bool = False,
    ) -> tuple[FloatArray, np.ndarray]:
        """``nearest_s`` and the flat segment index of each answer (what ``locate`` finds
        for it), for ``project_segments``'s ``guess_segment``. ``row_windows``: with
        ``rows``, the windows are given per frame row ``(B,)`` instead of per point (the
        same answer; the window is found once per row)."""
        stride = max(int(stride), 1)
        sub = slice(None, None, stride)
        n = self.s.shape[1]
        grid_s = self.s[:, sub]  # (B, Ns)
        gx, gy = self.xy[:, sub, 0], self.xy[:, sub, 1]
        # argmin |p - g|^2 = argmin (|g|^2 - 2 p.g): two products per pair instead of four ops.
        per_row = rows is not None and row_windows
        if rows is not None and not per_row:
            grid_s, gx, gy = grid_s[rows], gx[rows], gy[rows]  # (Q, Ns)
        inside = (grid_s >= s_min[:, None]) & (grid_s <= s_max[:, None])
        count = inside.sum(-1)
        if per_row and rows is not None:  # the windows of the rows that are queried
            count = count[np.unique(rows)]
        cols = None
        if count.size and count.min() > 0:  # only the window's (contiguous) columns
            width = int(count.max())
            if width < grid_s.shape[1]:
                cols = np.minimum(
                    np.argmax(inside, -1)[:, None] + np.arange(width), grid_s.shape[1] - 1
                )
                grid_s = np.take_along_axis(grid_s, cols, -1)
                gx = np.take_along_axis(gx, cols, -1)
                gy = np.take_along_axis(gy, cols, -1)
                inside = np.take_along_axis(inside, cols, -1)
        base = gx * gx + gy * gy + np.where(inside, 0.0, 1e12)
        gx, gy = -2.0 * gx, -2.0 * gy  # (R, W)
        if per_row:  # per point now
            grid_s, gx, gy, base = grid_s[rows], gx[rows], gy[rows], base[rows]
            if cols is not None:
                cols = cols[rows]
        extra = points.ndim - 2  # points (Q, ..., 2) or (B, Q, ..., 2)
        if rows is None:
            extra -= 1
        shape = grid_s.shape[:1] + (1,) * (extra + (rows is None)) + grid_s.shape[1:]
        base = base.reshape(shape)
        px, py = points[..., 0], points[..., 1]  # (R, ...)
        best = np.empty(px.shape, dtype=np.int64)
        kernels = _kernels()
        if kernels is not None:  # compiled: the same sums and the same argmin
            rr, ww = gx.shape
            kernels.nearest_columns(
                np.ascontiguousarray(base).reshape(rr, ww),
                np.ascontiguousarray(gx),
                np.ascontiguousarray(gy),
                np.ascontiguousarray(px, dtype=np.float64).reshape(rr, -1),
                np.ascontiguousarray(py, dtype=np.float64).reshape(rr, -1),
                best.reshape(rr, -1),
            )
        else:
            # In chunks of rows whose temporaries stay in the cache. The outer products by
            # einsum (the same single products, without broadcasting's buffered copies).
            row_cells = max(int(np.prod(px.shape[1:], dtype=np.int64)) * gx.shape[-1], 1)
            chunk = max(1, 65536 // row_cells)
            for i in range(0, px.shape[0], chunk):
                sl = slice(i, i + chunk)
                key = np.einsum("r...,rw->r...w", px[sl], gx[sl])
                np.add(base[sl], key, out=key)
                key += np.einsum("r...,rw->r...w", py[sl], gy[sl])
                best[sl] = np.argmin(key, axis=-1)
        s = np.take_along_axis(grid_s.reshape(shape), best[..., None], -1)[..., 0]
        # The sample's flat index; the last sample of a row is in its last segment.
        col = (
            best
            if cols is None
            else np.take_along_axis(cols.reshape(shape), best[..., None], -1)[..., 0]
        )
        row = np.arange(self.batch_size) if rows is None else np.asarray(rows)
        row = row.reshape(row.shape + (1,) * (col.ndim - row.ndim)) * n
        return s, np.minimum(row + stride * col, row + (n - 2))
