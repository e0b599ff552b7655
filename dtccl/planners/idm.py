"""Intelligent Driver Model profiles along a path, vectorised over any leading axes.

Pure functions shared by the expert planner and the safety driver:

- ``idm_acceleration``: the IDM law (Treiber et al. 2000) with the free-road braking capped
  at the comfortable deceleration, so a lower desired speed is approached gently.
- ``speed_envelope``: a speed-limit profile along a path turned into the highest speed from
  which every later limit can still be met at a comfortable deceleration (look-ahead).
- ``plan_idm_profile``: forward simulation of an IDM follower along a path with
  time-dependent obstacles (agents, virtual stop points), jerk-limited, never reversing.
- ``braking_profile``: a straight jerk-limited emergency stop (the expert's last resort).
- ``time_to_cover``: time to drive a distance from ``v0`` at full acceleration (gap checks);
  ``fastest_arrival_times`` does the same along a path with a speed envelope.

Units: m, s, m/s, m/s^2, m/s^3. Positions are arc lengths ``sigma`` (m) along the path,
sampled on a uniform grid ``0, ds, 2 ds, ...`` where a profile is given per sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.planners.compiled import kernels as _kernels


@dataclass(frozen=True)
class IDMParams:
    """IDM and actuation parameters sized for a 12 m city bus.

    ``a_max`` and ``b_comf`` are IDM's a and b; ``headway`` is T; ``min_gap`` the standstill
    distance from the front bumper to the obstacle; ``decel_limit`` the hardest braking used
    in normal driving, ``emergency_decel`` when IDM asks for more; ``jerk_up`` /
    ``jerk_down`` limit how fast the acceleration command may rise / fall, ``jerk_emergency``
    replaces ``jerk_down`` when IDM asks for more than ``decel_limit``; ``stop_tau`` makes the
    last metres of a stop an exponential approach (decel <= v / stop_tau + 0.05) so the bus
    comes to rest without a jerk spike. ``kinematic_margin`` caps IDM's over-reaction when it
    brakes harder than ``b_comf`` (see ``idm_acceleration``); ``kinematic_headway`` scales
    the headway that the relief restores; ``kinematic_margin = 0`` disables the relief.
    ``speed_preview`` (s): the desired speed is the lower of the profile here and
    ``speed_preview * v`` metres ahead, so that IDM's sluggish approach from above meets a
    lower limit in time.
    """

    a_max: float = 1.1
    b_comf: float = 2.0
    headway: float = 1.5
    min_gap: float = 2.5
    delta: float = 4.0
    decel_limit: float = 3.5
    emergency_decel: float = 6.0
    jerk_up: float = 1.5
    jerk_down: float = 2.5
    jerk_emergency: float = 12.0
    stop_tau: float = 0.8
    kinematic_margin: float = 1.25
    kinematic_headway: float = 1.0
    speed_preview: float = 2.0

    def __post_init__(self) -> None:
        for name in ("a_max", "b_comf", "headway", "decel_limit", "emergency_decel"):
            if getattr(self, name) <= 0:
                raise ValueError(f"IDMParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("min_gap", "jerk_up", "jerk_down", "jerk_emergency", "stop_tau"):
            if getattr(self, name) < 0:
                raise ValueError(f"IDMParams.{name} must be >= 0, got {getattr(self, name)}")
        if self.emergency_decel < self.decel_limit:
            raise ValueError(
                f"IDMParams.emergency_decel ({self.emergency_decel}) must be >= decel_limit "
                f"({self.decel_limit})"
            )

    def kernel_consts(self) -> FloatArray:
        """The fields ``kernels.idm_advance`` reads, in its order (``root_ab2`` is
        ``2 sqrt(a_max b_comf)``, computed as the reference does)."""
        return np.array(
            [
                self.a_max,
                self.b_comf,
                self.headway,
                self.min_gap,
                self.decel_limit,
                self.emergency_decel,
                self.jerk_up,
                self.jerk_down,
                self.jerk_emergency,
                self.stop_tau,
                self.kinematic_margin,
                self.kinematic_headway,
                self.speed_preview,
                2.0 * np.sqrt(self.a_max * self.b_comf),
            ],
            dtype=np.float64,
        )


def idm_acceleration(
    v: FloatArray,
    v_desired: FloatArray,
    gap: FloatArray,
    v_lead: FloatArray,
    has_lead: np.ndarray,
    params: IDMParams,
) -> FloatArray:
    """IDM acceleration (m/s^2), all arguments broadcast together.

    ``gap`` (m) is front bumper to the leader's rear (virtual stop: to the stop point plus
    ``min_gap``); where ``has_lead`` is False only the free-road term acts. The free-road
    term ``a (1 - (v / v0)^delta)`` is capped below at ``-b_comf``; the result is clipped to
    ``[-emergency_decel, a_max]``.

    IDM brakes harder than needed when a leader appears at a short but sufficient distance
    (a light seen late, a cut-in at similar speed): where it asks for more than ``b_comf``,
    the braking is capped at what is needed, the harder of
    ``a_need = -kinematic_margin (v - v_lead)^2 / (2 (gap - min_gap))`` (reach the leader's
    speed before the standstill gap) and ``a_head = -b_comf (target - gap) / target`` (win
    back the headway ``target = min_gap + kinematic_headway headway v_lead`` gently), unless
    that need is critical itself (beyond ``decel_limit``); in the spirit of Treiber and
    Kesting's ACC model, which blends IDM with a constant-acceleration heuristic.
    """
    p = params
    v0 = np.maximum(v_desired, 0.1)
    ratio = np.maximum(v, 0.0) / v0
    if p.delta == 4.0:  # the usual exponent, without a pow per element
        ratio = ratio * ratio
        power = ratio * ratio
    else:
        power = ratio**p.delta
    free = np.maximum(p.a_max * (1.0 - power), -p.b_comf)
    dv = v - v_lead
    s_star = p.min_gap + np.maximum(
        0.0, v * p.headway + v * dv / (2.0 * np.sqrt(p.a_max * p.b_comf))
    )
    q = s_star / np.maximum(gap, 0.1)
    inter = -p.a_max * (q * q)
    acc = free + np.where(has_lead, inter, 0.0)
    if p.kinematic_margin > 0:
        # What is actually needed: not to hit the leader (constant deceleration to its speed
        # within the gap beyond min_gap, with a margin) and to win back a too short headway
        # gently (up to b_comf); IDM's stronger braking is kept only when that need is
        # critical itself.
        a_req = _needed_acceleration(gap, v_lead, dv, p)
        relief = has_lead & (acc < -p.b_comf) & (gap > p.min_gap) & (a_req > -p.decel_limit)
        # Relief caps the leader's share only: never above the free-road demand.
        acc = np.where(relief, np.maximum(acc, np.minimum(free, a_req)), acc)
    return np.minimum(np.maximum(acc, -p.emergency_decel), p.a_max)


def speed_envelope(v_limit: FloatArray, ds: float, decel: float) -> FloatArray:
    """Look-ahead speed profile ``(..., M)`` from limits ``(..., M)`` on a uniform grid.

    ``env[i] = min_{j >= i} sqrt(v_limit[j]^2 + 2 decel (j - i) ds)``: the fastest speed at
    sample ``i`` from which all later limits are met braking at ``decel`` (m/s^2).
    """
    pos = ds * np.arange(v_limit.shape[-1], dtype=np.float64)
    energy = v_limit**2 + 2.0 * decel * pos
    future_min = np.flip(np.minimum.accumulate(np.flip(energy, -1), axis=-1), -1)
    return np.sqrt(np.maximum(future_min - 2.0 * decel * pos, 0.0))


def time_to_cover(distance: FloatArray, v0: FloatArray, a: float, v_cap: FloatArray) -> FloatArray:
    """Time (s) to drive ``distance`` (m) from ``v0`` accelerating at ``a`` up to ``v_cap``."""
    distance = np.maximum(distance, 0.0)
    v0 = np.maximum(v0, 0.0)
    v_cap = np.maximum(np.maximum(v_cap, v0), 0.1)
    t_acc = (v_cap - v0) / a
    d_acc = v0 * t_acc + 0.5 * a * t_acc**2
    t_in_acc = (np.sqrt(v0**2 + 2.0 * a * distance) - v0) / a
    return np.where(distance <= d_acc, t_in_acc, t_acc + (distance - d_acc) / v_cap)


def fastest_arrival_times(v0: FloatArray, a: float, v_max: FloatArray, ds: float) -> FloatArray:
    """Earliest time (s) to reach each sample of a path ``(..., M)`` on the grid ``ds``.

    The speed at sample ``i`` is ``min(v_max[i], sqrt(v0^2 + 2 a i ds))`` (accelerate at
    ``a`` from ``v0 (...)``, never above the envelope ``v_max (..., M)``); the time is the
    integral of ``1 / v`` (trapezoids). A gap-acceptance check: when can the bus clear a
    conflict zone at the earliest.
    """
    pos = ds * np.arange(v_max.shape[-1], dtype=np.float64)
    v0 = np.maximum(np.asarray(v0, dtype=np.float64), 0.0)[..., None]
    v = np.maximum(np.minimum(v_max, np.sqrt(v0**2 + 2.0 * a * pos)), 0.05)
    inv = 1.0 / v  # (each sample's reciprocal once: the same values)
    dt = ds * 0.5 * (inv[..., 1:] + inv[..., :-1])
    return np.concatenate([np.zeros_like(v[..., :1]), np.cumsum(dt, axis=-1)], axis=-1)


@dataclass(frozen=True)
class IDMProfile:
    """A simulated profile: ``sigma``, ``v``, ``a`` are ``(..., T + 1)`` at ``t = k dt``,
    ``k = 0..T`` (``k = 0`` is the current state); ``gap`` and ``closing`` ``(..., T)`` are the
    gap to the IDM leader (inf if none) and the closing speed at each step's start."""

    sigma: FloatArray
    v: FloatArray
    a: FloatArray
    gap: FloatArray | None
    closing: FloatArray | None


def plan_idm_profile(
    v0: FloatArray,
    a0: FloatArray,
    v_desired: FloatArray,
    ds: float,
    obstacle_s: FloatArray,
    obstacle_ahead_s: FloatArray,
    obstacle_v: FloatArray,
    obstacle_on: np.ndarray,
    obstacle_dt: float,
    params: IDMParams,
    steps: int,
    dt: float,
    front_offset: float,
    stretch: FloatArray | None = None,
) -> IDMProfile:
    """Simulate an IDM follower along a path for ``steps`` steps of ``dt`` seconds.

    Shapes (``...`` = any leading axes, e.g. ``(B, P)`` scenarios x proposals):
    - ``v0, a0 (...)``: current speed and acceleration of the rear axle
    - ``v_desired (..., M)``: desired speed per path sample (grid ``ds``); indexed at the
      current rear-axle position
    - obstacles ``(..., J, Mt)`` at times ``m * obstacle_dt``: ``obstacle_s`` the arc length
      of the leader's rear (a virtual stop point ``p`` enters as ``p + min_gap`` so the front
      bumper comes to rest at ``p``), ``obstacle_ahead_s`` the rear-axle
      arc length beyond which the obstacle no longer counts (it is behind the bus),
      ``obstacle_v`` its speed along the path, ``obstacle_on`` whether it is present
    - ``stretch (..., M)``: optional d(path length)/d(sigma) per sample (lateral offsets on
      curves); positions are ``sigma`` and speeds are along the path

    Each step: nearest present obstacle ahead -> IDM -> clip -> stop smoothing -> jerk limit
    relative to the previous command (starting from ``a0``) -> integrate, never reversing.
    ``IDMRollout`` does the same in parts (simulate all rows a while, then a few further).
    """
    run = IDMRollout(
        v0, a0, v_desired, ds, obstacle_s, obstacle_ahead_s, obstacle_v, obstacle_on,
        obstacle_dt, params, steps, dt, front_offset, stretch,
    )  # fmt: skip
    run.advance(steps)
    return run.profile()


class IDMRollout:
    """``plan_idm_profile`` as a resumable simulation over flattened rows ``R``.

    ``advance(k)`` simulates ``k`` more steps; ``subset(idx)`` continues only the rows
    ``idx`` (e.g. the proposal a planner chose after scoring the first seconds) with their
    state and history; ``profile()`` returns the ``IDMProfile`` simulated so far (rows in
    the leading shape, or flat ``(R', ...)`` after ``subset``).

    ``v_scale (...)``: optional per-row factor on ``v_desired`` (speed fractions of one
    envelope: the desired speed is ``v_scale * v_desired``, exactly as if multiplied out, but
    ``v_desired`` and ``stretch`` stay one copy per group of rows that share them).
    ``record_gaps=False`` skips the ``gap`` / ``closing`` history (``profile`` gives None).
    ``compiled=False`` keeps to the numpy reference (the compiled kernel gives the same
    values; see ``dtccl.planners.kernels``).
    """

    def __init__(
        self,
        v0: FloatArray,
        a0: FloatArray,
        v_desired: FloatArray,
        ds: float,
        obstacle_s: FloatArray,
        obstacle_ahead_s: FloatArray,
        obstacle_v: FloatArray,
        obstacle_on: np.ndarray,
        obstacle_dt: float,
        params: IDMParams,
        steps: int,
        dt: float,
        front_offset: float,
        stretch: FloatArray | None = None,
        v_scale: FloatArray | None = None,
        record_gaps: bool = True,
        compiled: bool = True,
    ) -> None:
        v0 = np.asarray(v0, dtype=np.float64)
        lead = np.broadcast_shapes(v0.shape, np.shape(a0))
        if v_scale is not None:
            lead = np.broadcast_shapes(lead, np.shape(v_scale))
        r = int(np.prod(lead, dtype=np.int64))
        self.lead = lead
        self.params, self.dt, self.ds, self.front = params, dt, ds, front_offset
        self.obstacle_dt, self.steps = obstacle_dt, steps
        self.record_gaps = record_gaps
        self.compiled = compiled
        j_count, mt = obstacle_s.shape[-2:]
        # Rows that share their obstacles (trailing leading axes where every obstacle array
        # has size 1, e.g. the speed fractions of one path) keep one copy: groups G x F.
        ob_lead = np.broadcast_shapes(
            *(np.shape(x)[:-2] for x in (obstacle_s, obstacle_ahead_s, obstacle_v, obstacle_on))
        )
        ob_lead = (1,) * (len(lead) - len(ob_lead)) + tuple(ob_lead)
        inner = 0
        while inner < len(lead) and ob_lead[len(lead) - 1 - inner] == 1:
            inner += 1
        outer = lead[: len(lead) - inner]
        g = int(np.prod(outer, dtype=np.int64))
        self.fan = r // g if g else 1  # rows per group

        def _group(x: np.ndarray) -> np.ndarray:  # (..., J, Mt) -> (G, J, Mt)
            x = np.asarray(x)
            x = x.reshape((1,) * (len(lead) + 2 - x.ndim) + x.shape)
            x = x.reshape(x.shape[: len(outer)] + x.shape[len(lead) :])
            return np.broadcast_to(x, (*outer, j_count, mt)).reshape(g, j_count, mt)

        on = _group(obstacle_on)
        # Obstacles that are never present play no part: keep (in order) only as many
        # columns as the busiest group has present ones.
        present = on.any(-1)
        j_eff = int(present.sum(-1).max(initial=0))
        keep = None
        if j_eff < j_count:
            j_eff = max(j_eff, 1)
            keep = np.argsort(~present, axis=-1, kind="stable")[:, :j_eff]

        def _bins(x: np.ndarray) -> np.ndarray:  # (..., J, Mt) -> (Mt, G, J')
            x = _group(x)
            if keep is not None:
                x = np.take_along_axis(x, keep[..., None], 1)
            return np.ascontiguousarray(np.moveaxis(x, -1, 0))

        self.o_s, self.o_ahead = _bins(obstacle_s), _bins(obstacle_ahead_s)
        self.o_v, self.o_on = _bins(obstacle_v), _bins(obstacle_on)
        self.m_samples = m = v_desired.shape[-1]
        rows = np.arange(r)

        def _per_sample(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """``(..., M)`` -> its rows ``(R_x, M)`` and each row's offset into them: one row
            per group where ``x`` is the same for all rows of a group, else one per row."""
            x = np.asarray(x, dtype=np.float64)
            shape = (1,) * (len(lead) + 1 - x.ndim) + x.shape
            if all(n == 1 for n in shape[len(outer) : len(lead)]):
                x = np.broadcast_to(x.reshape(shape[: len(outer)] + (m,)), (*outer, m))
                return np.ascontiguousarray(x.reshape(g, m)), (rows // self.fan) * m
            return np.ascontiguousarray(np.broadcast_to(x, (*lead, m)).reshape(r, m)), rows * m

        self.v_des, self.v_base = _per_sample(v_desired)
        self.v_scale = None
        if v_scale is not None:
            self.v_scale = np.ascontiguousarray(
                np.broadcast_to(np.asarray(v_scale, dtype=np.float64), lead).reshape(r)
            )
        self.jac = self.j_base = None
        if stretch is not None:
            self.jac, self.j_base = _per_sample(stretch)
        self.k = 0
        self.sigma = np.zeros(r)
        self.v = np.maximum(np.broadcast_to(v0, lead).reshape(r), 0.0)
        self.a = np.broadcast_to(np.asarray(a0, dtype=np.float64), lead).reshape(r).copy()
        self.hist_s, self.hist_v, self.hist_a = [self.sigma], [self.v], [self.a]
        self.gaps: list[np.ndarray] = []
        self.closes: list[np.ndarray] = []

    def subset(self, idx: np.ndarray) -> IDMRollout:
        """A copy that continues only the flat rows ``idx (R',)``."""
        idx = np.asarray(idx)
        new = object.__new__(IDMRollout)
        new.__dict__.update(self.__dict__)
        new.lead = (len(idx),)
        new.fan = 1
        grp = idx // self.fan
        new.o_s, new.o_ahead = self.o_s[:, grp], self.o_ahead[:, grp]
        new.o_v, new.o_on = self.o_v[:, grp], self.o_on[:, grp]
        m = self.m_samples
        rows_m = np.arange(len(idx)) * m
        new.v_des, new.v_base = self.v_des[self.v_base[idx] // m], rows_m
        new.v_scale = None
        if self.v_scale is not None:  # one row each now: scaled once (the same products)
            new.v_des = self.v_scale[idx, None] * new.v_des
        if self.jac is not None:
            assert self.j_base is not None  # set together with jac
            new.jac, new.j_base = self.jac[self.j_base[idx] // m], rows_m

        def _rows(hist: list[np.ndarray]) -> list[np.ndarray]:
            return list(np.stack(hist)[:, idx]) if hist else []

        new.sigma, new.v, new.a = self.sigma[idx], self.v[idx], self.a[idx]
        new.hist_s, new.hist_v, new.hist_a = (
            _rows(h) for h in (self.hist_s, self.hist_v, self.hist_a)
        )
        new.gaps, new.closes = _rows(self.gaps), _rows(self.closes)
        return new

    def advance(self, count: int) -> None:
        """Simulate ``count`` more steps (at most up to ``steps``): the compiled kernel
        where it applies (``compiled``, the usual IDM exponent and relief), else numpy; both
        give the same values."""
        p = self.params
        kernels = _kernels() if self.compiled else None
        if kernels is not None and p.delta == 4.0 and p.kinematic_margin > 0:
            self._advance_compiled(kernels, count)
        else:
            self._advance_numpy(count)

    def _bin_weights(self, k: int) -> tuple[int, float]:
        """The obstacle bin at step ``k`` and the weight toward the next one (0: none)."""
        mt = self.o_s.shape[0]
        u = k * self.dt / self.obstacle_dt
        m = min(int(np.floor(u + 1e-9)), mt - 1)
        m1 = min(m + 1, mt - 1)
        w = min(max(u - m, 0.0), 1.0) if m1 > m else 0.0
        return m, w

    def _advance_compiled(self, kernels: ModuleType, count: int) -> None:
        """``_advance_numpy`` by ``kernels.idm_advance`` (one pass over the rows)."""
        ks = range(self.k, min(self.k + count, self.steps))
        n = len(ks)
        if n == 0:
            return
        bw = [self._bin_weights(k) for k in ks]
        bins = np.array([m for m, _ in bw], dtype=np.int64)
        weights = np.array([w for _, w in bw], dtype=np.float64)
        r = self.sigma.shape[0]
        sigma, v, a = self.sigma.copy(), self.v.copy(), self.a.copy()
        out_s, out_v, out_a = (np.empty((n, r)) for _ in range(3))
        shape_g = (n, r) if self.record_gaps else (0, 0)
        out_gap, out_close = np.empty(shape_g), np.empty(shape_g)
        empty_f, empty_i = np.zeros(0), np.zeros(0, dtype=np.int64)
        kernels.idm_advance(
            sigma, v, a,
            self.v_des.ravel(), np.asarray(self.v_base, dtype=np.int64),
            empty_f if self.v_scale is None else self.v_scale,
            empty_f if self.jac is None else self.jac.ravel(),
            empty_i if self.j_base is None else np.asarray(self.j_base, dtype=np.int64),
            self.o_s, self.o_ahead, self.o_v, self.o_on,
            bins, weights, self.fan, self.m_samples, 1.0 / self.ds, self.dt, self.front,
            self.params.kernel_consts(), self.record_gaps,
            out_s, out_v, out_a, out_gap, out_close,
        )  # fmt: skip
        self.hist_s.extend(out_s)
        self.hist_v.extend(out_v)
        self.hist_a.extend(out_a)
        if self.record_gaps:
            self.gaps.extend(out_gap)
            self.closes.extend(out_close)
        self.k = ks[-1] + 1
        self.sigma, self.v, self.a = sigma, v, a

    def _advance_numpy(self, count: int) -> None:
        """The reference: every row at once, step by step."""
        p, dt = self.params, self.dt
        r = self.sigma.shape[0]
        m_samples = self.m_samples
        inv_ds = 1.0 / self.ds
        base = self.v_base
        scale = self.v_scale
        v_des_f = self.v_des.ravel()
        v_des_f1 = v_des_f[1:]  # [g] = v_des_f[g + 1]
        jac_f = None if self.jac is None else self.jac.ravel()
        same_base = self.j_base is not None and np.array_equal(self.j_base, base)
        sigma, v, a_prev = self.sigma, self.v, self.a
        up = p.jerk_up * dt
        rr = np.arange(r)
        g_count, j_count = self.o_s.shape[1:]
        grp = (rr // self.fan) * j_count
        flat_j = rr * j_count
        # Per bin: the change to the next bin (the obstacles move linearly in between); the
        # look-ahead bound of absent obstacles is -inf (never ahead; -inf + w * step stays
        # -inf or nan, never ahead either).
        o_s_step = self.o_s[1:] - self.o_s[:-1]
        o_a_step = self.o_ahead[1:] - self.o_ahead[:-1]
        o_a_on = np.where(self.o_on, self.o_ahead, -np.inf)
        down_normal, down_emergency = p.jerk_down * dt, p.jerk_emergency * dt
        # Scalar bounds as arrays: numpy's maximum / minimum against a scalar take a slower,
        # buffered path (the same values).
        c = _Consts(r)
        last_i, last_x = c.full(m_samples - 2.0), c.full(m_samples - 1.0)
        zero = c.full(0.0)
        soft_min = c.full(-p.decel_limit)
        for k in range(self.k, min(self.k + count, self.steps)):
            m, w = self._bin_weights(k)
            o_s_m = self.o_s[m]
            o_s = o_s_m + w * o_s_step[m] if w else o_s_m
            o_ahead = o_a_on[m] + w * o_a_step[m] if w else o_a_on[m]
            # Per-sample lookups at the current position (uniform grid; sigma >= 0, so the
            # floor is the integer part).
            x = sigma * inv_ds
            i_f = np.minimum(np.floor(x), last_i)
            f = x - i_f
            i = i_f.astype(np.int64)
            gi = base + i
            lo = v_des_f[gi]
            hi = v_des_f1[gi]
            if scale is not None:
                lo, hi = scale * lo, scale * hi
            v_des = lo + f * (hi - lo)
            if p.speed_preview > 0:  # IDM lags a falling desired speed: aim a little ahead
                xa = np.minimum((sigma + v * p.speed_preview) * inv_ds, last_x)
                ia_f = np.minimum(np.floor(xa), last_i)
                ga = base + ia_f.astype(np.int64)
                lo_a = v_des_f[ga]
                hi_a = v_des_f1[ga]
                if scale is not None:
                    lo_a, hi_a = scale * lo_a, scale * hi_a
                v_des = np.minimum(v_des, lo_a + (xa - ia_f) * (hi_a - lo_a))
            if jac_f is None:
                jac = 1.0
            else:
                gj = gi if same_base else self.j_base + i
                lo_j = jac_f[gj]
                jac = lo_j + f * (jac_f[gj + 1] - lo_j)
            # The nearest present obstacle ahead of the rear axle (the nearest in arc length
            # is the nearest in path length: the stretch is common to all of a row's).
            sig_c = sigma.reshape(g_count, -1, 1)  # (G, F, 1)
            ahead = o_ahead[:, None, :] > sig_c
            cand = np.where(ahead, o_s[:, None, :], np.inf)
            j = np.argmin(cand, axis=-1).reshape(r)
            gap = (cand.reshape(-1)[flat_j + j] - sigma) * jac - self.front
            has = np.isfinite(gap)
            v_lead = np.where(has, self.o_v[m].reshape(-1)[grp + j], 0.0)
            a_idm = _idm_acceleration_rows(v, v_des, gap, v_lead, has, p, c)
            emergency = a_idm < -p.decel_limit
            # Normal braking: no harder than decel_limit, exponential in the last metres of a
            # stop (no jerk spike at standstill); emergencies keep IDM's value.
            soft = np.maximum(a_idm, np.maximum(soft_min, -(v / p.stop_tau) - 0.05))
            a_cmd = np.where(emergency, a_idm, soft)
            down = np.where(emergency, down_emergency, down_normal)
            a_cmd = np.minimum(np.maximum(a_cmd, a_prev - down), a_prev + up)
            v_new = np.maximum(v + a_cmd * dt, zero)
            a_prev = (v_new - v) / dt
            sigma = sigma + 0.5 * (v + v_new) * dt / jac
            if self.record_gaps:
                self.gaps.append(gap)
                self.closes.append(np.where(has, v - v_lead, 0.0))
            v = v_new
            self.hist_s.append(sigma)
            self.hist_v.append(v)
            self.hist_a.append(a_prev)
            self.k = k + 1
        self.sigma, self.v, self.a = sigma, v, a_prev

    def profile(self) -> IDMProfile:
        """``sigma, v, a (..., k + 1)``, ``gap, closing (..., k)`` after ``k`` steps."""
        lead = self.lead

        def _out(xs: list[np.ndarray]) -> np.ndarray:
            r = int(np.prod(lead, dtype=np.int64))
            if not xs:
                return np.zeros((*lead, 0))
            return np.stack(xs, -1).reshape(*lead, len(xs)) if r else np.zeros((*lead, len(xs)))

        return IDMProfile(
            sigma=_out(self.hist_s),
            v=_out(self.hist_v),
            a=_out(self.hist_a),
            gap=_out(self.gaps) if self.record_gaps else None,
            closing=_out(self.closes) if self.record_gaps else None,
        )


def _needed_acceleration(
    gap: FloatArray, v_lead: FloatArray, dv: FloatArray, p: IDMParams
) -> FloatArray:
    """The harder of ``a_need`` and ``a_head`` (see ``idm_acceleration``): what is actually
    needed not to hit the leader and to win back a too short headway gently."""
    closing = np.maximum(dv, 0.0)
    a_need = -p.kinematic_margin * closing**2 / (2.0 * np.maximum(gap - p.min_gap, 1e-3))
    target = p.min_gap + np.maximum(v_lead, 0.0) * p.headway * p.kinematic_headway
    short = (target - gap) / np.maximum(target, 1e-3)
    a_head = -p.b_comf * np.minimum(np.maximum(short, 0.0), 1.0)
    return np.minimum(a_need, a_head)


class _Consts:
    """Constant arrays of one length, made once (``full(value)``)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._made: dict[float, np.ndarray] = {}

    def full(self, value: float) -> np.ndarray:
        out = self._made.get(value)
        if out is None:
            out = self._made[value] = np.full(self.n, value)
        return out


def _idm_acceleration_rows(
    v: FloatArray,
    v_desired: FloatArray,
    gap: FloatArray,
    v_lead: FloatArray,
    has_lead: np.ndarray,
    params: IDMParams,
    consts: _Consts | None = None,
) -> FloatArray:
    """``idm_acceleration`` for 1-D arrays of equal length, the same values: the kinematic
    relief is evaluated only where it can apply (a leader, braking beyond ``b_comf``).
    ``gap`` must be inf where there is no leader (the interaction term is then exactly
    zero), ``v >= 0``. ``consts``: constant arrays of that length (the scalar bounds)."""
    p = params
    if p.kinematic_margin <= 0 or p.delta != 4.0:
        return idm_acceleration(v, v_desired, gap, v_lead, has_lead, p)
    c = consts or _Consts(v.shape[0])
    ratio = v / np.maximum(v_desired, c.full(0.1))  # v >= 0 here
    ratio = ratio * ratio
    power = ratio * ratio
    free = np.maximum(p.a_max * (1.0 - power), c.full(-p.b_comf))
    dv = v - v_lead
    s_star = p.min_gap + np.maximum(
        c.full(0.0), v * p.headway + v * dv / (2.0 * np.sqrt(p.a_max * p.b_comf))
    )
    q = s_star / np.maximum(gap, c.full(0.1))  # 0 without a leader (gap inf)
    acc = free - p.a_max * (q * q)
    idx = np.flatnonzero(has_lead & (acc < -p.b_comf) & (gap > p.min_gap))
    if idx.size:
        acc_i = acc[idx]
        a_req = _needed_acceleration(gap[idx], v_lead[idx], dv[idx], p)
        relief = a_req > -p.decel_limit
        acc[idx] = np.where(relief, np.maximum(acc_i, np.minimum(free[idx], a_req)), acc_i)
    return np.minimum(np.maximum(acc, c.full(-p.emergency_decel)), c.full(p.a_max))


def braking_profile(
    v0: FloatArray,
    a0: FloatArray,
    decel: float,
    jerk: float,
    steps: int,
    dt: float,
) -> IDMProfile:
    """A straight emergency stop: the acceleration falls from ``min(a0, 0)`` at ``jerk``
    (m/s^3) to ``-decel`` and holds until the bus stands. Shapes as in ``plan_idm_profile``;
    positions are path length (no ``stretch``); ``gap`` is inf and ``closing`` 0.
    """
    v0 = np.maximum(np.asarray(v0, dtype=np.float64), 0.0)
    lead = np.broadcast_shapes(v0.shape, np.shape(a0))
    a_start = np.minimum(np.broadcast_to(np.asarray(a0, dtype=np.float64), lead), 0.0)
    k = np.arange(1, steps + 1)
    a_cmd = np.maximum(a_start[..., None] - jerk * dt * k, -decel)  # (..., T)
    v = np.maximum(v0[..., None] + np.cumsum(a_cmd, -1) * dt, 0.0)  # braking only: monotone
    v = np.concatenate([np.broadcast_to(v0, lead)[..., None], v], -1)
    a = np.concatenate([a_start[..., None], np.diff(v, axis=-1) / dt], -1)
    sigma = np.concatenate(
        [np.zeros((*lead, 1)), np.cumsum(0.5 * (v[..., 1:] + v[..., :-1]) * dt, -1)], -1
    )
    gap = np.full((*lead, steps), np.inf)
    return IDMProfile(sigma=sigma, v=v, a=a, gap=gap, closing=np.zeros_like(gap))
