"""Compiled (numba) kernels for the planners' hot loops, each the scalar form of a numpy
reference that stays in the calling module (and that the tests compare it with).

Every kernel performs the reference's floating-point operations in the reference's order,
element by element (no ``fastmath``: no reassociation, no fused multiply-add), so its
results are bit-identical to the numpy code's; only the loop structure differs (a row at a
time, in registers, instead of one temporary array per operation).

Compiled on first use and cached on disk (``cache=True``, next to this file in
``__pycache__``: about 7 s of CPU once, then about 0.4 s per process to import numba and
load them); use them through ``dtccl.planners.compiled.kernels()``, which imports this
module on first use and returns None without numba or with ``DTCCL_KERNELS=0`` (the numpy
references then run).

Why the loops look as they do: the kernels call no other kernel with array arguments in
their inner loops (numba reference-counts arrays passed to a call, which cost more than a
segment lookup; the common lookup is written out, the rare one is out of line), and loops
over independent rows are innermost where a row's step is a long dependency chain (the IDM
step), so that the processor overlaps the rows.

Where each is used (the numpy reference is the code next to the call):

- ``idm_advance``: ``idm.IDMRollout.advance``
- ``project_points``, ``sample_fields``, ``nearest_columns``, ``project_poses``,
  ``uniform_interp_rows``: ``route_frame.RouteFrame`` projections, lookups, the nearest
  sample search, ``project_ego``; ``route_frame.uniform_interp_many``
- ``lateral_blend_grid``, ``envelope_rows``, ``corner_margins``: ``expert.paths.build_paths``
- ``travel_rows``: ``expert.helpers.travel``; ``crossing_zones``:
  ``expert.obstacles.build_obstacles``
- ``collision_bounds``, ``collision_broadphase``, ``box_broadphase``:
  the candidates and the box test of ``expert.collisions``
"""

from __future__ import annotations

import numpy as np
from numba import njit

_INF = np.inf


@njit(cache=True, nogil=True)
def idm_advance(
    sigma: np.ndarray,
    v: np.ndarray,
    a_prev: np.ndarray,
    v_des: np.ndarray,
    v_base: np.ndarray,
    v_scale: np.ndarray,
    jac: np.ndarray,
    j_base: np.ndarray,
    o_s: np.ndarray,
    o_ahead: np.ndarray,
    o_v: np.ndarray,
    o_on: np.ndarray,
    bins: np.ndarray,
    weights: np.ndarray,
    fan: int,
    m_samples: int,
    inv_ds: float,
    dt: float,
    front: float,
    consts: np.ndarray,
    record_gaps: bool,
    out_s: np.ndarray,
    out_v: np.ndarray,
    out_a: np.ndarray,
    out_gap: np.ndarray,
    out_close: np.ndarray,
) -> None:
    """``IDMRollout.advance`` for ``K`` steps of ``R`` rows (see it for the method).

    - state ``sigma, v, a_prev (R,)``, updated in place to the state after ``K`` steps
    - ``v_des (Rv * M,)`` flat desired speeds, row ``r``'s at ``v_base[r]``; ``v_scale
      (R,)`` its factor or empty (none); ``jac (Rj * M,)`` the stretch at ``j_base[r]`` or
      empty (1)
    - obstacles ``o_s, o_ahead, o_v (Mt, G, J)``, ``o_on`` bool; row ``r`` is in group
      ``r // fan``
    - per step ``k`` (``K``): the bin ``bins[k]`` and the weight toward the next bin
      ``weights[k]`` (0: the bin's values as they are)
    - ``consts``: the ``IDMParams`` in the order of ``IDMParams.kernel_consts``
    - outputs ``out_s, out_v, out_a (K, R)`` each step's new state, ``out_gap, out_close
      (K, R)`` the gap and closing speed (written where ``record_gaps``)
    """
    (
        a_max,
        b_comf,
        headway,
        min_gap,
        decel_limit,
        emergency_decel,
        jerk_up,
        jerk_down,
        jerk_emergency,
        stop_tau,
        kinematic_margin,
        kinematic_headway,
        speed_preview,
        root_ab2,
    ) = consts
    r_count = sigma.shape[0]
    j_count = o_s.shape[2]
    steps = bins.shape[0]
    last_i = m_samples - 2.0
    last_x = m_samples - 1.0
    up = jerk_up * dt
    down_normal = jerk_down * dt
    down_emergency = jerk_emergency * dt
    scaled = v_scale.shape[0] > 0
    stretched = jac.shape[0] > 0
    g_count = o_s.shape[1]
    # Each step's obstacles, interpolated once per group: a group's ``fan`` rows share them.
    step_ahead = np.empty((g_count, j_count))
    step_s = np.empty((g_count, j_count))
    # Steps outer, rows inner: the rows are independent, so the processor overlaps their
    # long dependency chains (a row's step is one chain of divisions and lookups).
    for k in range(steps):
        m = bins[k]
        w = weights[k]
        for g in range(g_count):
            for j in range(j_count):
                if w != 0.0:
                    step_ahead[g, j] = (o_ahead[m, g, j] if o_on[m, g, j] else -_INF) + w * (
                        o_ahead[m + 1, g, j] - o_ahead[m, g, j]
                    )
                    step_s[g, j] = o_s[m, g, j] + w * (o_s[m + 1, g, j] - o_s[m, g, j])
                else:
                    step_ahead[g, j] = o_ahead[m, g, j] if o_on[m, g, j] else -_INF
                    step_s[g, j] = o_s[m, g, j]
        for r in range(r_count):
            grp = r // fan
            base = v_base[r]
            scale = v_scale[r] if scaled else 1.0
            jb = j_base[r] if stretched else 0
            sg = sigma[r]
            vv = v[r]
            ap = a_prev[r]
            # Per-sample lookups at the current position (sigma >= 0: floor = integer part).
            x = sg * inv_ds
            i_f = min(np.floor(x), last_i)
            f = x - i_f
            i = int(i_f)
            gi = base + i
            lo = v_des[gi]
            hi = v_des[gi + 1]
            if scaled:
                lo = scale * lo
                hi = scale * hi
            vd = lo + f * (hi - lo)
            if speed_preview > 0:
                xa = min((sg + vv * speed_preview) * inv_ds, last_x)
                ia_f = min(np.floor(xa), last_i)
                ga = base + int(ia_f)
                lo_a = v_des[ga]
                hi_a = v_des[ga + 1]
                if scaled:
                    lo_a = scale * lo_a
                    hi_a = scale * hi_a
                vd = min(vd, lo_a + (xa - ia_f) * (hi_a - lo_a))
            jc = 1.0
            if stretched:
                gj = jb + i
                lo_j = jac[gj]
                jc = lo_j + f * (jac[gj + 1] - lo_j)
            # The nearest present obstacle ahead of the rear axle (the first on a tie, as
            # argmin; inf when none).
            best = _INF
            jbest = 0
            for j in range(j_count):
                cand = step_s[grp, j] if step_ahead[grp, j] > sg else _INF
                if cand < best:
                    best = cand
                    jbest = j
            gap = (best - sg) * jc - front
            has = np.isfinite(gap)
            v_lead = o_v[m, grp, jbest] if has else 0.0
            # _idm_acceleration_rows (delta = 4, with the kinematic relief).
            ratio = vv / max(vd, 0.1)
            ratio = ratio * ratio
            power = ratio * ratio
            free = max(a_max * (1.0 - power), -b_comf)
            dv = vv - v_lead
            s_star = min_gap + max(0.0, vv * headway + vv * dv / root_ab2)
            q = s_star / max(gap, 0.1)
            acc = free - a_max * (q * q)
            if has and acc < -b_comf and gap > min_gap:
                closing = max(dv, 0.0)
                a_need = -kinematic_margin * (closing * closing) / (2.0 * max(gap - min_gap, 1e-3))
                target = min_gap + max(v_lead, 0.0) * headway * kinematic_headway
                short = (target - gap) / max(target, 1e-3)
                a_head = -b_comf * min(max(short, 0.0), 1.0)
                a_req = min(a_need, a_head)
                if a_req > -decel_limit:
                    acc = max(acc, min(free, a_req))
            a_idm = min(max(acc, -emergency_decel), a_max)
            # Normal braking no harder than decel_limit, exponential in a stop's last metres;
            # emergencies keep IDM's value; then the jerk limit.
            if a_idm < -decel_limit:
                a_cmd = a_idm
                down = down_emergency
            else:
                a_cmd = max(a_idm, max(-decel_limit, -(vv / stop_tau) - 0.05))
                down = down_normal
            a_cmd = min(max(a_cmd, ap - down), ap + up)
            v_new = max(vv + a_cmd * dt, 0.0)
            ap = (v_new - vv) / dt
            sg = sg + 0.5 * (vv + v_new) * dt / jc
            if record_gaps:
                out_gap[k, r] = gap
                out_close[k, r] = vv - v_lead if has else 0.0
            vv = v_new
            out_s[k, r] = sg
            out_v[k, r] = vv
            out_a[k, r] = ap
            sigma[r] = sg
            v[r] = vv
            a_prev[r] = ap


@njit(cache=True, nogil=True)
def _segment_index_rare(
    s: float,
    x: float,
    r: int,
    fs: np.ndarray,
    table: np.ndarray,
    search: np.ndarray,
    search_rows: np.ndarray,
    n: int,
) -> int:
    """``RouteFrame._index_flat`` of an arc length ``s`` of row ``r`` (clamped: ``x``)
    where the first guess, from the real samples' spacing, is wrong (the kernels check that
    guess themselves, written out: a call with arrays costs more than the lookup); then
    ``_index_pieces``: the per-piece guess, checked, and a search where that is wrong too.
    ``fs (B * N,)`` the flat arc lengths, ``table (B, 10)`` the first ten ``_row_table``
    columns, ``search`` the flat search grid and ``search_rows (B, 3)`` its ``lo, rng,
    span``."""
    # The per-piece guess (straight extensions, the real samples).
    if x < table[r, 1]:
        guess = (x - table[r, 0]) * table[r, 4] + table[r, 5]
    elif x >= table[r, 2]:
        guess = (x - table[r, 2]) * table[r, 8] + table[r, 9]
    else:
        guess = (x - table[r, 1]) * table[r, 6] + table[r, 7]
    g = min(int(guess), r * n + (n - 2))
    if not (fs[g] > x or x >= fs[g + 1]):
        return g
    # Not (piecewise) uniform here: search (the reference searches the whole flat grid;
    # rows are apart by ``span`` there, so the answer is within the row's own samples).
    q = min(max(s - search_rows[r, 0], 0.0), search_rows[r, 1]) + search_rows[r, 2] * r
    gw = r * n + np.searchsorted(search[r * n : (r + 1) * n], q, side="right") - 1
    return min(max(gw, r * n), r * n + n - 2)


@njit(cache=True, nogil=True)
def project_points(
    px: np.ndarray,
    py: np.ndarray,
    g0: np.ndarray,
    rows: np.ndarray,
    iterations: int,
    fs: np.ndarray,
    seg: np.ndarray,
    row_params: np.ndarray,
    s_lo: np.ndarray,
    s_hi: np.ndarray,
    table: np.ndarray,
    search: np.ndarray,
    search_rows: np.ndarray,
    n: int,
    out_s: np.ndarray,
    out_d: np.ndarray,
    out_g: np.ndarray,
) -> None:
    """``RouteFrame.project_segments`` of ``Q`` flat points ``px, py (Q,)`` of rows
    ``rows (Q,)`` from the segments ``g0 (Q,)`` of their guesses: up to ``iterations``
    exact projections onto the current segment's line, each point until its step ends in
    the segment it started from (a fixed point: the reference's further steps give the
    same). Writes ``out_s, out_d (Q,)``, and ``out_g``
    the segment (-1 for a point still moving after the last step).

    ``seg (B * N, 8)``: per flat segment start ``s, s_next, x, y`` and the unit chord ``tx,
    ty`` and ``ds / chord`` (one record per segment: a step reads one cache line); a row's
    first segment is open below and its last (``N - 2``) above, as ``_segment_bounds``.
    ``s_lo, s_hi (B,)`` the projection's bounds; ``row_params (B, 6)`` the first six
    ``_row_params``; the rest as in ``_segment_index_rare``."""
    for q in range(px.shape[0]):
        r = rows[q]
        first, last = r * n, r * n + n - 2
        g = g0[q]
        x0, y0 = px[q], py[q]
        lo_r, hi_r = s_lo[r], s_hi[r]
        s = 0.0
        d = 0.0
        moving = True
        for it in range(iterations):
            if it > 0:  # RouteFrame._index_flat (see _segment_index_rare)
                x = min(max(s, row_params[r, 0]), row_params[r, 1])
                g = max(int(x * row_params[r, 2] + row_params[r, 3]), int(row_params[r, 4]))
                g = min(g, int(row_params[r, 5]))
                if fs[g] > x or x >= fs[g + 1]:
                    g = _segment_index_rare(s, x, r, fs, table, search, search_rows, n)
            tx, ty = seg[g, 4], seg[g, 5]
            ex, ey = x0 - seg[g, 2], y0 - seg[g, 3]
            s = min(max(seg[g, 0] + (ex * tx + ey * ty) * seg[g, 6], lo_r), hi_r)
            d = tx * ey - ty * ex
            moving = (g != first and seg[g, 0] > s) or (g < last and s >= seg[g, 1])
            if not moving:
                break
        out_s[q] = s
        out_d[q] = d
        out_g[q] = -1 if moving else g


@njit(cache=True, nogil=True)
def uniform_interp_rows(
    values: tuple[np.ndarray, ...], ds: float, sigma: np.ndarray, out: tuple[np.ndarray, ...]
) -> None:
    """``route_frame.uniform_interp_many``: each of ``values`` (``(L, M)`` each) at
    ``sigma (L, Q)`` into ``out`` (``(L, Q)`` each); end segments extrapolated."""
    m = values[0].shape[1]
    for row in range(sigma.shape[0]):
        for q in range(sigma.shape[1]):
            u = sigma[row, q] / ds
            i = min(max(int(np.floor(u)), 0), m - 2)
            frac = u - i
            for c in range(len(values)):
                lo = values[c][row, i]
                out[c][row, q] = lo + frac * (values[c][row, i + 1] - lo)


@njit(cache=True, nogil=True)
def lateral_blend_grid(
    d0: np.ndarray,
    slope0: np.ndarray,
    d_target: np.ndarray,
    sigma: np.ndarray,
    length: np.ndarray,
    out: np.ndarray,
) -> None:
    """``expert.lateral_blend`` on the grid ``(B, P, M)``: ``d0, slope0 (B,)``, targets
    ``(P,)``, ``sigma (M,)``, blend lengths ``(B, P)`` -> ``out (B, P, M)``."""
    for b in range(out.shape[0]):
        for p in range(out.shape[1]):
            ln = length[b, p]
            ls = ln * slope0[b]
            for k in range(out.shape[2]):
                u = min(max(sigma[k] / ln, 0.0), 1.0)
                u2 = u * u
                u3 = u * u * u
                h00 = 2.0 * u3 - 3.0 * u2 + 1.0
                h10 = u3 - 2.0 * u2 + u
                h01 = -2.0 * u3 + 3.0 * u2
                out[b, p, k] = d0[b] * h00 + ls * h10 + d_target[p] * h01


@njit(cache=True, nogil=True)
def project_poses(
    px: np.ndarray,
    py: np.ndarray,
    hx: np.ndarray,
    hy: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    s: np.ndarray,
    out_s: np.ndarray,
    out_d: np.ndarray,
) -> None:
    """``RouteFrame.project_ego``: the nearest point of each row's polyline ``x, y, s (B,
    N)`` to the pose ``px, py (B,)`` heading ``(hx, hy) = (cos, sin)`` (numpy's), avoiding
    segments more than 90 degrees off the heading unless all are."""
    n = x.shape[1]
    for b in range(x.shape[0]):
        all_wrong = True
        for j in range(n - 1):
            abx, aby = x[b, j + 1] - x[b, j], y[b, j + 1] - y[b, j]
            if not abx * hx[b] + aby * hy[b] < 0.0:
                all_wrong = False
                break
        best = _INF
        jb = 0
        tb = 0.0
        crossb = 0.0
        for j in range(n - 1):
            ax, ay = x[b, j], y[b, j]
            abx, aby = x[b, j + 1] - ax, y[b, j + 1] - ay
            apx, apy = px[b] - ax, py[b] - ay
            t = min(max((apx * abx + apy * aby) / max(abx * abx + aby * aby, 1e-12), 0.0), 1.0)
            rx, ry = apx - t * abx, apy - t * aby
            cost = rx * rx + ry * ry
            if abx * hx[b] + aby * hy[b] < 0.0 and not all_wrong:
                cost = cost + 1e6
            if cost < best or j == 0:
                best = cost
                jb = j
                tb = t
                crossb = abx * apy - aby * apx
        ax, ay = x[b, jb], y[b, jb]
        abx, aby = x[b, jb + 1] - ax, y[b, jb + 1] - ay
        apx, apy = px[b] - ax, py[b] - ay
        rx, ry = apx - tb * abx, apy - tb * aby
        out_s[b] = s[b, jb] + tb * (s[b, jb + 1] - s[b, jb])
        out_d[b] = np.sign(crossb) * np.sqrt(rx * rx + ry * ry)


@njit(cache=True, nogil=True)
def sample_fields(
    s: np.ndarray,
    rows: np.ndarray,
    g_known: np.ndarray,
    fields: np.ndarray,
    clamp: np.ndarray,
    fs: np.ndarray,
    row_params: np.ndarray,
    table: np.ndarray,
    search: np.ndarray,
    search_rows: np.ndarray,
    n: int,
    out: np.ndarray,
) -> None:
    """``RouteFrame`` lookups (``locate`` and ``_gather``; ``sample_segments``): the fields
    ``fields (F, B * N)`` at arc lengths ``s (Q,)`` of rows ``rows (Q,)`` into ``out (F,
    Q)``, linearly between the samples of the segment (``g_known (Q,)``, -1 or an empty
    array: looked up as ``RouteFrame._index_flat``); field ``f``'s fraction held in ``[0, 1]``
    where ``clamp[f]`` (end values outside the reference), else extrapolated."""
    known = g_known.shape[0] > 0
    for q in range(s.shape[0]):
        sq = s[q]
        g = g_known[q] if known else -1
        if g < 0:  # RouteFrame._index_flat (see _segment_index_rare)
            r = rows[q]
            x = min(max(sq, row_params[r, 0]), row_params[r, 1])
            g = max(int(x * row_params[r, 2] + row_params[r, 3]), int(row_params[r, 4]))
            g = min(g, int(row_params[r, 5]))
            if fs[g] > x or x >= fs[g + 1]:
                g = _segment_index_rare(sq, x, r, fs, table, search, search_rows, n)
        lo = fs[g]
        frac = (sq - lo) / (fs[g + 1] - lo)
        held = min(max(frac, 0.0), 1.0)
        for f in range(fields.shape[0]):
            w = held if clamp[f] else frac
            v0 = fields[f, g]
            out[f, q] = v0 + w * (fields[f, g + 1] - v0)


@njit(cache=True, nogil=True)
def nearest_columns(
    base: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    best: np.ndarray,
) -> None:
    """``RouteFrame.nearest_segments``'s search: for the points ``px, py (R, I)`` of grid
    row ``r`` the column ``w`` of the least ``base[r, w] + px gx[r, w] + py gy[r, w]``
    (``base, gx, gy (R, W)``: ``|g|^2`` (+ 1e12 outside the window), ``-2 g``), the first on
    a tie, into ``best (R, I)``."""
    for r in range(px.shape[0]):
        for i in range(px.shape[1]):
            x, y = px[r, i], py[r, i]
            low = _INF
            arg = 0
            for w in range(base.shape[1]):
                key = (base[r, w] + x * gx[r, w]) + y * gy[r, w]
                if key < low:
                    low = key
                    arg = w
            best[r, i] = arg


@njit(cache=True, nogil=True)
def collision_broadphase(
    axy: np.ndarray,
    ccx: np.ndarray,
    ccy: np.ndarray,
    reach_c: np.ndarray,
    cb: np.ndarray,
    r_a: np.ndarray,
    smp_k: np.ndarray,
    smp_tau: np.ndarray,
    ev: np.ndarray,
    ex0: np.ndarray,
    ey0: np.ndarray,
    f_count: int,
    nk: int,
    reach_ego: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first two broadphase tests of ``expert.collisions.collisions``, as its numpy code does
    them: candidate ``q`` (row ``cb[q]``, centres ``axy (Qc, S, 2)``, radius ``r_a[q]``)
    against the circle of every path and sample (``ccx, ccy, reach_c (B, P, S)``) ->
    the pairs ``q0, p0, s0 (T,)`` (C order); then against a circle of radius ``reach_ego +
    tau ev`` around each fraction's rear axle (``ev, ex0, ey0`` flat ``(B, P, F, Ks)``,
    sample ``s`` at step ``smp_k[s]``, ``tau = smp_tau[s]``) -> the pairs ``tt`` (into
    ``T``), ``fi`` (fraction) and ``fk`` (flat index into ``(B, P, F, Ks)``), in order."""
    qc, n_s = axy.shape[0], axy.shape[1]
    p_count = ccx.shape[1]
    q0 = np.empty(qc * p_count * n_s, dtype=np.int64)
    p0 = np.empty_like(q0)
    s0 = np.empty_like(q0)
    t = 0
    for q in range(qc):
        b = cb[q]
        for p in range(p_count):
            for s in range(n_s):
                gx = axy[q, s, 0] - ccx[b, p, s]
                gy = axy[q, s, 1] - ccy[b, p, s]
                lim = reach_c[b, p, s] + r_a[q]
                if gx * gx + gy * gy < lim * lim:
                    q0[t], p0[t], s0[t] = q, p, s
                    t += 1
    tt = np.empty(t * f_count, dtype=np.int64)
    fi = np.empty_like(tt)
    fk = np.empty_like(tt)
    u = 0
    for i in range(t):
        q, p, s = q0[i], p0[i], s0[i]
        b, k = cb[q], smp_k[s]
        ax, ay = axy[q, s, 0], axy[q, s, 1]
        r_t = r_a[q] + reach_ego
        tau = smp_tau[s]
        for f in range(f_count):
            g = ((b * p_count + p) * f_count + f) * nk + k
            reach = r_t + tau * ev[g]
            dx = ax - ex0[g]
            dy = ay - ey0[g]
            if dx * dx + dy * dy < reach * reach * (1.0 + 1e-9):
                tt[u], fi[u], fk[u] = i, f, g
                u += 1
    return q0[:t].copy(), p0[:t].copy(), s0[:t].copy(), tt[:u].copy(), fi[:u].copy(), fk[:u].copy()


@njit(cache=True, nogil=True)
def travel_rows(
    v0: np.ndarray, accel: np.ndarray, tau: np.ndarray, dist: np.ndarray, speed: np.ndarray
) -> None:
    """``expert.helpers.travel`` of ``N`` movers ``v0, accel (N,)`` at the times ``tau (T,)`` into
    ``dist, speed (N, T)``."""
    for i in range(v0.shape[0]):
        v = v0[i]
        a = min(accel[i], 0.0)
        t_stop = v / -a if a < 0.0 else _INF
        for k in range(tau.shape[0]):
            t = min(tau[k], t_stop)
            dist[i, k] = v * t + 0.5 * a * t * t
            speed[i, k] = max(v + a * t, 0.0)


@njit(cache=True, nogil=True)
def envelope_rows(v_cap: np.ndarray, ds: float, decel: float, w: int, out: np.ndarray) -> None:
    """``idm.speed_envelope`` of each row of ``v_cap (R, M)`` (grid ``ds``, braking
    ``decel``), then ``expert.helpers.forward_min`` over ``w`` samples (``w`` = 1: none) -> ``out
    (R, M)``. For finite limits only: with a NaN the kernel's comparisons and the
    reference's give different values (as they did before the minimum by blocks)."""
    r_count, m = v_cap.shape
    two_d = 2.0 * decel
    env = np.empty(m)
    # Running minima from the start of each block of ``w`` samples (``head``) and to its
    # end (``tail``): the window [i, i + w - 1] spans at most two blocks, so its minimum is
    # min(tail[i], head[i + w - 1]) (van Herk / Gil-Werman: 3 comparisons per sample
    # instead of w - 1). A minimum is exact whatever the order, so the result is the same.
    head = np.empty(m)
    tail = np.empty(m)
    for r in range(r_count):
        low = _INF
        for i in range(m - 1, -1, -1):
            v = v_cap[r, i]
            low = min(low, v * v + two_d * (ds * i))
            env[i] = np.sqrt(max(low - two_d * (ds * i), 0.0))
        for i in range(m):
            head[i] = env[i] if i % w == 0 else min(head[i - 1], env[i])
        for i in range(m - 1, -1, -1):
            tail[i] = env[i] if (i % w == w - 1 or i == m - 1) else min(tail[i + 1], env[i])
        for i in range(m):
            j = min(i + w - 1, m - 1)
            out[r, i] = tail[i] if i // w == j // w else min(tail[i], head[j])


@njit(cache=True, nogil=True)
def corner_margins(
    d: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    need_l: np.ndarray,
    need_r: np.ndarray,
    excess: np.ndarray,
    shortfall: np.ndarray,
) -> None:
    """``expert.paths.build_paths``'s clearances of the footprint corners: offsets ``d (N, C)``
    against the room ``left, right (N, C)`` -> the largest overreach ``excess (N,)`` and the
    largest shortfall ``shortfall (N,)`` of the margins ``need_l, need_r (N, C)``
    (finite values, as the reference's)."""
    for n in range(d.shape[0]):
        ex = -_INF
        sh = -_INF
        for c in range(d.shape[1]):
            dc = d[n, c]
            lo, ro = dc - left[n, c], -dc - right[n, c]
            ex = max(ex, lo if lo >= ro else ro)
            ls, rs = dc + need_l[n, c] - left[n, c], -dc + need_r[n, c] - right[n, c]
            sh = max(sh, ls if ls >= rs else rs)
        excess[n] = ex
        shortfall[n] = sh


@njit(cache=True, nogil=True)
def collision_bounds(
    s: np.ndarray,
    d: np.ndarray,
    e_s: np.ndarray,
    e_d: np.ndarray,
    n_bins: int,
    taus: np.ndarray,
    v0: np.ndarray,
    s0: np.ndarray,
    d_lo: np.ndarray,
    d_hi: np.ndarray,
    half_accel: float,
    rear: float,
    front: float,
    half_width: float,
    lon_gap: np.ndarray,
    bound: np.ndarray,
) -> None:
    """The collision candidates' gaps (``expert.collisions``): the agents' ``s, d, e_s,
    e_d (B, A, Mt)`` in their first ``n_bins`` bins (times ``taus``) against the ego's reach
    ``[s0 - rear - 2, s0 + front + v0 tau + half_accel tau^2 + 5]`` and the paths' offsets
    ``[d_lo, d_hi]`` (all ``(B,)``) -> ``lon_gap (B, A, n_bins)`` and the lower bound of the
    cost ``bound (B, A)``."""
    hi = np.empty(n_bins)
    for b in range(s.shape[0]):
        lo = s0[b] - rear - 2.0
        for t in range(n_bins):
            tau = taus[t]
            hi[t] = s0[b] + front + (v0[b] * tau + half_accel * (tau * tau) + 5.0)
        for a in range(s.shape[1]):
            low = _INF
            for t in range(n_bins):
                sc, es = s[b, a, t], e_s[b, a, t]
                gap = max(max(lo - (sc + es), (sc - es) - hi[t]), 0.0)
                lon_gap[b, a, t] = gap
                dc = d[b, a, t]
                outside = max(max(d_lo[b] - dc, dc - d_hi[b]), 0.0)
                low = min(low, max(outside - e_d[b, a, t] - half_width, 0.0) + gap)
            bound[b, a] = low


@njit(cache=True, nogil=True, inline="always")
def _linear_positive(c: float, k: float) -> tuple[float, float]:
    """The ``_linear_positive`` of ``expert.obstacles`` for one pair: ``[lo, hi]`` in
    ``[0, 1]`` where ``c + k f > 0`` (scalars only: no arrays, so inlining costs no
    reference counting)."""
    if abs(k) < 1e-12:
        return (0.0, 1.0) if c > 0 else (1.0, 0.0)
    root = min(max(-c / k, 0.0), 1.0)
    return (root, 1.0) if k > 0 else (0.0, root)


@njit(cache=True, nogil=True)
def crossing_zones(
    rel_d: np.ndarray,
    e_d: np.ndarray,
    s_q: np.ndarray,
    es_q: np.ndarray,
    taus: np.ndarray,
    half: float,
    agent_dt: float,
    yield_horizon: float,
    has: np.ndarray,
    t_in: np.ndarray,
    t_out: np.ndarray,
    s_lo: np.ndarray,
    s_hi: np.ndarray,
    s_entry: np.ndarray,
    e_entry: np.ndarray,
) -> None:
    """``expert.obstacles.build_obstacles``'s conflict zones of crossing agents (its numpy
    code, (d)):
    agent ``q``'s offset from path ``p`` ``rel_d (Q, P, Mt)``, its half extents across and
    along ``e_d, es_q (Q, Mt)`` and arc length ``s_q (Q, Mt)`` at the bins ``taus``, moving
    linearly in between; inside the corridor where ``|rel_d| < e_d + half``. Writes per
    ``(Q, P)``: ``has`` (swept, entering within ``yield_horizon``), the first entry and last
    exit times ``t_in, t_out`` and the zone ``s_lo, s_hi`` (0 where not ``has``), the arc
    length and half extent at the first entry ``s_entry, e_entry``."""
    for q in range(rel_d.shape[0]):
        for p in range(rel_d.shape[1]):
            t_first = _INF
            t_last = -_INF
            lo_z = _INF
            hi_z = -_INF
            any_swept = False
            s_ent = 0.0
            e_ent = 0.0
            for t in range(rel_d.shape[2] - 1):
                r0, r1 = rel_d[q, p, t], rel_d[q, p, t + 1]
                l0, l1 = e_d[q, t] + half, e_d[q, t + 1] + half
                a_lo, a_hi = _linear_positive(l0 - r0, (l1 - l0) - (r1 - r0))
                b_lo, b_hi = _linear_positive(l0 + r0, (l1 - l0) + (r1 - r0))
                f_in, f_out = max(a_lo, b_lo), min(a_hi, b_hi)
                es = max(es_q[q, t], es_q[q, t + 1])
                s_a0, s_a1 = s_q[q, t], s_q[q, t + 1]
                s_at_in = s_a0 + f_in * (s_a1 - s_a0)
                if t == 0:  # argmin's answer where no bin is swept
                    s_ent, e_ent = s_at_in, es
                if not f_in < f_out:
                    continue
                any_swept = True
                s_at_out = s_a0 + f_out * (s_a1 - s_a0)
                t_enter = taus[t] + f_in * agent_dt
                if t_enter < t_first:
                    t_first = t_enter
                    s_ent, e_ent = s_at_in, es
                t_last = max(t_last, taus[t] + f_out * agent_dt)
                lo_z = min(lo_z, min(s_at_in, s_at_out) - es)
                hi_z = max(hi_z, max(s_at_in, s_at_out) + es)
            ok = any_swept and t_first < yield_horizon
            has[q, p] = ok
            t_in[q, p] = t_first if ok else 0.0
            t_out[q, p] = t_last if ok else 0.0
            s_lo[q, p] = lo_z if ok else 0.0
            s_hi[q, p] = hi_z if ok else 0.0
            s_entry[q, p] = s_ent
            e_entry[q, p] = e_ent


@njit(cache=True, nogil=True)
def box_broadphase(
    hx: np.ndarray,
    hy: np.ndarray,
    fk: np.ndarray,
    tt: np.ndarray,
    ex0: np.ndarray,
    ey0: np.ndarray,
    ev: np.ndarray,
    tau_t: np.ndarray,
    ax_t: np.ndarray,
    ay_t: np.ndarray,
    r_t: np.ndarray,
    center_offset: float,
    half_length: float,
    half_width: float,
    cx: np.ndarray,
    cy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    near: np.ndarray,
) -> None:
    """``expert.collisions.collisions``'s box-aligned test of ``U`` (sample, fraction) pairs: the
    ego's heading ``hx, hy (U,)`` and rear axle ``ex0, ey0`` (flat, at ``fk (U,)``), its box
    centre ``cx, cy`` at the step and, ``ev[u] tau_t[tt[u]]`` ahead, ``ex, ey`` at the
    sample; ``near (U,)``: the agent's centre ``ax_t, ay_t`` (at ``tt``) is within its
    radius ``r_t`` of the box, along and across it."""
    for u in range(hx.shape[0]):
        h_x, h_y = hx[u], hy[u]
        g = fk[u]
        t = tt[u]
        c_x = ex0[g] + center_offset * h_x
        c_y = ey0[g] + center_offset * h_y
        ahead = ev[u] * tau_t[t]
        e_x = c_x + ahead * h_x
        e_y = c_y + ahead * h_y
        dx = ax_t[t] - e_x
        dy = ay_t[t] - e_y
        r = r_t[t]
        cx[u], cy[u], ex[u], ey[u] = c_x, c_y, e_x, e_y
        near[u] = (
            abs(dx * h_x + dy * h_y) < half_length + r and abs(dy * h_x - dx * h_y) < half_width + r
        )
