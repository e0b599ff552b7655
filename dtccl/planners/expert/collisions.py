"""Stage 5, the collision and TTC terms of the scoring: the proposals' footprints at the
scoring steps against the nearest agents' predicted boxes, nuPlan's at-fault rules.

Every (agent, path, sample) pair goes through a bounding-circle test, then per speed
fraction a circle around the rear axle, a box-aligned test and the exact oriented-box test,
on ever fewer pairs (flat lists)."""

from __future__ import annotations

import numpy as np

from dtccl import DT
from dtccl.geometry import FloatArray
from dtccl.planners.compiled import kernels as _kernels
from dtccl.planners.expert.agents import Agents
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.helpers import obb_overlap_parts, travel
from dtccl.planners.expert.paths import Paths, offset_at
from dtccl.planners.route_frame import RouteFrame, cos_sin, uniform_interp_many
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import VehicleParams
from dtccl.world.scenes.types import EGO_V


def collisions(
    frame: RouteFrame,
    s0: FloatArray,
    paths: Paths,
    ag: Agents,
    inputs: PlannerInput,
    sig_h: FloatArray,
    v_h: FloatArray,
    ks: np.ndarray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """At-fault collisions ``(B, P, F)`` (multiplier), the time of the first one (inf if
    none) and the TTC term against the nearest agents, at the scoring steps ``ks``."""
    b, p_count, f_count, _ = sig_h.shape
    ds = cfg.path_ds
    collision_mult = np.ones((b, p_count, f_count))
    first_hit = np.full((b, p_count, f_count), np.inf)
    ttc_ok = np.ones((b, p_count, f_count), dtype=bool)
    sel, sel_ok = _collision_candidates(s0, paths, ag, inputs, vehicle, cfg)
    nk = len(ks)
    t_s = ks * DT  # (Ks,)
    smp_k, smp_tau = _samples(nk, cfg)
    # Only the candidates near enough (a flat list of (row, slot) pairs).
    cb, ck = np.nonzero(sel_ok)
    ca = sel[cb, ck]
    axy, ayaw = _agent_boxes_flat(frame, ag, cb, ca, t_s[smp_k] + smp_tau)  # (Qc, S, .)
    acos, asin = cos_sin(ayaw)
    ahalf = 0.5 * ag.size[cb, ca] + np.array([0.0, cfg.passing_margin])  # (Qc, 2)
    # Ego poses (rear axle) at the scoring steps, flat over (B, P, F, Ks).
    sig_k = sig_h[..., ks]  # (B, P, F, Ks)
    ex0, ey0, eyaw = (
        v.reshape(b, p_count, f_count, nk)
        for v in uniform_interp_many(
            (paths.x, paths.y, paths.yaw), ds, sig_k.reshape(b, p_count, -1)
        )
    )
    ev = v_h[..., ks]  # (B, P, F, Ks)
    ehalf = np.array([0.5 * vehicle.length, 0.5 * vehicle.width])
    r_a = np.hypot(ahalf[:, 0], ahalf[:, 1])  # (Qc,)
    ccx, ccy, reach_c = _step_circles(ex0, ey0, eyaw, ev, smp_k, smp_tau, ehalf, vehicle)
    # The pairs left, every fraction (T, F): first a circle around the rear axle wide
    # enough for the box (centre offset, half diagonal) and its TTC projection; then, on the
    # (sample, fraction) pairs left, a flat list: heading, box centre (at the step, for the
    # fault rules) and its projection (at the sample), the box-aligned test and the exact
    # one.
    reach_ego = abs(vehicle.center_offset) + float(np.hypot(ehalf[0], ehalf[1])) + 1e-6
    n_s = axy.shape[1]
    ax_f, ay_f = axy[..., 0].ravel(), axy[..., 1].ravel()  # (Qc * S,)
    ex0_f, ey0_f = ex0.reshape(-1), ey0.reshape(-1)
    q0, p0, s0_, tt, fi, fk, ev_f = _circle_pairs(
        axy, r_a, cb, ccx, ccy, reach_c, smp_k, smp_tau, ex0, ey0, ev, reach_ego
    )
    tau_t = smp_tau[s0_]
    qs0 = q0 * n_s + s0_
    ax_t, ay_t = ax_f[qs0], ay_f[qs0]
    r_t = r_a[q0]
    yaw_t = eyaw.reshape(-1)[fk]
    hx_f, hy_f = cos_sin(yaw_t)
    cx_f, cy_f, ex_f, ey_f, near = _box_pairs(
        hx_f, hy_f, fk, tt, ex0_f, ey0_f, ev_f, tau_t, ax_t, ay_t, r_t, ehalf, vehicle
    )
    tf = np.flatnonzero(near)  # into the flat pairs
    if not tf.size:
        return collision_mult, first_hit, ttc_ok
    tt, fi = tt[tf], fi[tf]
    qi, pi, si = q0[tt], p0[tt], s0_[tt]
    qs = qs0[tt]
    hit = obb_overlap_parts(
        ex_f[tf], ey_f[tf], hx_f[tf], hy_f[tf], ehalf[0], ehalf[1],
        ax_f[qs], ay_f[qs], acos.reshape(-1)[qs], asin.reshape(-1)[qs],
        ahalf[:, 0][qi], ahalf[:, 1][qi],
    )  # fmt: skip
    keep = np.flatnonzero(hit)
    tf, qi, pi, si, fi = (x[keep] for x in (tf, qi, pi, si, fi))
    bi, ki = cb[qi], ck[qi]
    ti = smp_k[si]
    # nuPlan's rules: no fault while stopped, none for a hit from behind (the agent
    # more than 150 deg off the ego's heading, seen from the ego's centre, now).
    qt = qi * n_s + ti  # sample ti = contact at step ti
    rx = ax_f[qt] - cx_f[tf]
    ry = ay_f[qt] - cy_f[tf]
    along = rx * hx_f[tf] + ry * hy_f[tf]
    behind = along < -np.cos(np.deg2rad(30.0)) * np.hypot(rx, ry)
    fault = (ev_f[tf] > 0.05) & ~behind
    # Each agent's collision is judged at its first contact (as nuPlan counts each
    # track once): a car that rear-ends the bus stays not at fault even once its
    # constant-velocity forecast has driven through the bus.
    contact = si < nk
    key = (bi * p_count + pi) * f_count + fi  # into (B, P, F)
    kc = sel.shape[1]
    key_k = key * kc + ki
    first = np.full(b * p_count * f_count * kc, nk)
    np.minimum.at(first, key_k[contact], ti[contact])
    first_k = first[key_k]
    col = fault & contact & (ti == first_k)
    ttc = fault & ~contact & (ti <= first_k)
    collided = np.zeros(b * p_count * f_count, dtype=bool)
    collided[key[col]] = True
    # nuPlan tolerates one hit static object (x 0.5); the expert tolerates none.
    collision_mult = np.where(collided, 0.0, 1.0).reshape(b, p_count, f_count)
    np.minimum.at(first_hit.reshape(-1), key[col], t_s[ti[col]])
    ttc_ok.reshape(-1)[key[ttc]] = False
    return collision_mult, first_hit, ttc_ok


def _samples(nk: int, cfg: ExpertConfig) -> tuple[np.ndarray, FloatArray]:
    """Samples: contact at every scoring step, then the TTC projections (every
    ``ttc_every``-th step, each ``tau`` ahead): step index and tau per sample ``(S,)``."""
    every = max(cfg.ttc_every, 1)
    sub = np.arange(every - 1, nk, every)
    taus = np.asarray(cfg.ttc_taus, dtype=np.float64)
    smp_k = np.concatenate([np.arange(nk), np.repeat(sub, len(taus))])
    smp_tau = np.concatenate([np.zeros(nk), np.tile(taus, len(sub))])
    return smp_k, smp_tau


def _step_circles(
    ex0: FloatArray,
    ey0: FloatArray,
    eyaw: FloatArray,
    ev: FloatArray,
    smp_k: np.ndarray,
    smp_tau: FloatArray,
    ehalf: FloatArray,
    vehicle: VehicleParams,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centre and radius ``(B, P, S)`` of a circle around the ego's box at every speed
    fraction of a sample (ego rear axle, heading and speed ``(B, P, F, Ks)``).

    The circle of a step: centred between the fractions' rear axles plus the centre offset
    along a reference heading (the middle fraction's), wide enough for the axles' spread, the
    fractions' headings' deviation from it (|h_f - h_ref| <= |yaw_f - yaw_ref|) and the half
    diagonal; a TTC sample moves it by tau * (mean speed) along the reference heading and
    widens it by tau * (the speeds' spread + mean speed * heading deviation).
    """
    f_count = ex0.shape[2]
    fs = range(f_count)
    cmx = 0.5 * (_reduce(np.maximum, ex0, fs) + _reduce(np.minimum, ex0, fs))  # (B, P, Ks)
    cmy = 0.5 * (_reduce(np.maximum, ey0, fs) + _reduce(np.minimum, ey0, fs))
    spread = np.sqrt(
        _reduce(
            np.maximum,
            (ex0 - cmx[:, :, None]) ** 2 + (ey0 - cmy[:, :, None]) ** 2,
            fs,
        )
    )
    yaw_ref = eyaw[:, :, f_count // 2]
    dev = _reduce(np.maximum, np.abs(eyaw - yaw_ref[:, :, None]), fs)  # (B, P, Ks)
    hxr, hyr = cos_sin(yaw_ref)
    v_hi, v_lo = _reduce(np.maximum, ev, fs), _reduce(np.minimum, ev, fs)
    v_mid = 0.5 * (v_hi + v_lo)
    co = vehicle.center_offset
    box_r = spread + abs(co) * dev + float(np.hypot(ehalf[0], ehalf[1])) + 1e-6
    tau_v = v_mid[..., smp_k] * smp_tau  # (B, P, S)
    ccx = (cmx + co * hxr)[..., smp_k] + tau_v * hxr[..., smp_k]
    ccy = (cmy + co * hyr)[..., smp_k] + tau_v * hyr[..., smp_k]
    reach_c = box_r[..., smp_k] + smp_tau * (v_hi - v_mid + v_mid * dev)[..., smp_k]
    reach_c = reach_c * (1.0 + 1e-9) + 1e-6
    return ccx, ccy, reach_c


def _circle_pairs(
    axy: FloatArray,
    r_a: FloatArray,
    cb: np.ndarray,
    ccx: FloatArray,
    ccy: FloatArray,
    reach_c: FloatArray,
    smp_k: np.ndarray,
    smp_tau: FloatArray,
    ex0: FloatArray,
    ey0: FloatArray,
    ev: FloatArray,
    reach_ego: float,
) -> tuple[np.ndarray, ...]:
    """The two circle tests: the agents' bounding circles (centres ``axy (Qc, S, 2)``, radii
    ``r_a (Qc,)``) against the step circles ``(B, P, S)``, then against a circle around the
    rear axle of each fraction. The (candidate, path, sample) triples ``q0, p0, s0_`` left
    after the first; the (triple, fraction) pairs left after the second: their triple
    ``tt``, fraction ``fi``, flat index into ``(B, P, F, Ks)`` ``fk`` and ego speed."""
    _, p_count, f_count, nk = ex0.shape
    kernels = _kernels()
    if kernels is not None:  # the two circle tests compiled: the same pairs, in order
        q0, p0, s0_, tt, fi, fk = kernels.collision_broadphase(
            np.ascontiguousarray(axy), *(np.ascontiguousarray(x) for x in (ccx, ccy, reach_c)),
            cb, r_a, smp_k, smp_tau, *(np.ascontiguousarray(x).reshape(-1) for x in (ev, ex0, ey0)),
            f_count, nk, reach_ego,
        )  # fmt: skip
        return q0, p0, s0_, tt, fi, fk, ev.reshape(-1)[fk]
    n_s = axy.shape[1]
    ax_f, ay_f = axy[..., 0].ravel(), axy[..., 1].ravel()  # (Qc * S,)
    ex0_f, ey0_f = ex0.reshape(-1), ey0.reshape(-1)
    gx = axy[:, None, :, 0] - ccx[cb]  # (Qc, P, S)
    gy = axy[:, None, :, 1] - ccy[cb]
    lim_c = reach_c[cb] + r_a[:, None, None]
    q0, p0, s0_ = np.nonzero(gx * gx + gy * gy < lim_c * lim_c)
    b0, k0 = cb[q0], smp_k[s0_]
    flat_k = ((b0 * p_count + p0)[:, None] * f_count + np.arange(f_count)) * nk + k0[:, None]
    ev_t = ev.reshape(-1)[flat_k]
    qs0 = q0 * n_s + s0_
    reach_t = (r_a[q0] + reach_ego)[:, None] + smp_tau[s0_][:, None] * ev_t
    dx = ax_f[qs0][:, None] - ex0_f[flat_k]
    dy = ay_f[qs0][:, None] - ey0_f[flat_k]
    t_flat = np.flatnonzero(dx * dx + dy * dy < reach_t * reach_t * (1.0 + 1e-9))
    tt, fi = np.divmod(t_flat, f_count)
    fk = flat_k.reshape(-1)[t_flat]
    return q0, p0, s0_, tt, fi, fk, ev_t.reshape(-1)[t_flat]


def _box_pairs(
    hx_f: FloatArray,
    hy_f: FloatArray,
    fk: np.ndarray,
    tt: np.ndarray,
    ex0_f: FloatArray,
    ey0_f: FloatArray,
    ev_f: FloatArray,
    tau_t: FloatArray,
    ax_t: FloatArray,
    ay_t: FloatArray,
    r_t: FloatArray,
    ehalf: FloatArray,
    vehicle: VehicleParams,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, np.ndarray]:
    """The box-aligned test of the (sample, fraction) pairs: the ego's box centre at the step
    ``cx, cy`` (contact, for the fault rules) and at the sample ``ex, ey`` (projected for
    TTC), and whether the agent's bounding circle comes near that box."""
    if (kernels := _kernels()) is not None:  # compiled, the same values
        cx_f, cy_f, ex_f, ey_f = (np.empty(fk.shape) for _ in range(4))
        near = np.empty(fk.shape, dtype=bool)
        kernels.box_broadphase(
            hx_f, hy_f, fk, tt, ex0_f, ey0_f, ev_f, tau_t, ax_t, ay_t, r_t,
            vehicle.center_offset, float(ehalf[0]), float(ehalf[1]), cx_f, cy_f, ex_f, ey_f, near,
        )  # fmt: skip
        return cx_f, cy_f, ex_f, ey_f, near
    cx_f = ex0_f[fk] + vehicle.center_offset * hx_f  # at the step (contact)
    cy_f = ey0_f[fk] + vehicle.center_offset * hy_f
    ahead_f = ev_f * tau_t[tt]
    ex_f = cx_f + ahead_f * hx_f  # at the sample (projected for TTC)
    ey_f = cy_f + ahead_f * hy_f
    dx = ax_t[tt] - ex_f
    dy = ay_t[tt] - ey_f
    r_f = r_t[tt]
    near = np.abs(dx * hx_f + dy * hy_f) < ehalf[0] + r_f
    near &= np.abs(dy * hx_f - dx * hy_f) < ehalf[1] + r_f
    return cx_f, cy_f, ex_f, ey_f, near


def _reduce(op: np.ufunc, x: FloatArray, index: range) -> FloatArray:
    """``op`` over axis 2 of ``x`` slice by slice (faster than a reduction over a short
    middle axis)."""
    out = x[:, :, index[0]]
    for i in index[1:]:
        out = op(out, x[:, :, i])
    return out


def _collision_candidates(
    s0: FloatArray,
    paths: Paths,
    ag: Agents,
    inputs: PlannerInput,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``K`` agents nearest to any path's corridor within the scoring horizon.

    Returns indices ``(B, K)`` and a validity mask ``(B, K)``.
    """
    b, a, mt = ag.s.shape
    n_bins = int(np.ceil((cfg.score_horizon + 1.0) / cfg.agent_dt)) + 1
    n_bins = min(n_bins, mt)
    taus = cfg.agent_dt * np.arange(n_bins)
    s = ag.s[..., :n_bins]
    d = ag.d[..., :n_bins]
    e_d = ag.e_d[..., :n_bins]
    # A lower bound first (every path's offset lies within [d_lo, d_hi]); the exact cost
    # only for the agents it does not rule out.
    d_lo = paths.d.min(axis=(1, 2))[:, None, None]
    d_hi = paths.d.max(axis=(1, 2))[:, None, None]
    kernels = _kernels()
    if kernels is not None:  # compiled, the same values
        lon_gap, bound = np.empty(s.shape), np.empty((b, a))
        kernels.collision_bounds(
            *(np.ascontiguousarray(x) for x in (ag.s, ag.d, ag.e_s, ag.e_d)), n_bins, taus,
            np.maximum(inputs.ego[:, EGO_V], 0.0), s0, d_lo.reshape(b), d_hi.reshape(b),
            0.5 * cfg.idm.a_max, vehicle.rear_overhang, vehicle.front_offset,
            0.5 * vehicle.width, lon_gap, bound,
        )  # fmt: skip
    else:
        v0 = np.maximum(inputs.ego[:, EGO_V], 0.0)[:, None, None]
        reach = v0 * taus + 0.5 * cfg.idm.a_max * taus**2 + 5.0
        lo = s0[:, None, None] - vehicle.rear_overhang - 2.0
        hi = s0[:, None, None] + vehicle.front_offset + reach
        e_s = ag.e_s[..., :n_bins]
        lon_gap = np.maximum(np.maximum(lo - (s + e_s), (s - e_s) - hi), 0.0)
        outside = np.maximum(np.maximum(d_lo - d, d - d_hi), 0.0)
        bound = (np.maximum(outside - e_d - 0.5 * vehicle.width, 0.0) + lon_gap).min(-1)
    cost = np.full((b, a), np.inf)
    qb, qa = np.nonzero(ag.valid & (bound <= cfg.collision_broadphase))
    if qb.size:
        d_p = offset_at(paths, qb, s[qb, qa], s0, cfg)  # (Q, P, n)
        rel_d = np.abs(d[qb, qa][:, None] - d_p).min(1)
        lat_gap = rel_d - e_d[qb, qa] - 0.5 * vehicle.width
        cost[qb, qa] = (np.maximum(lat_gap, 0.0) + lon_gap[qb, qa]).min(-1)
    k = min(cfg.max_collision_agents, a)
    order = np.argsort(cost, axis=1, kind="stable")[:, :k]
    ok = np.take_along_axis(cost, order, 1) <= cfg.collision_broadphase
    return order, ok


def _agent_boxes_flat(
    frame: RouteFrame, ag: Agents, qb: np.ndarray, qa: np.ndarray, times: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Centres ``(Q, T, 2)`` and yaws ``(Q, T)`` of agents ``(qb, qa)`` (row, index) at
    ``times (T,)``: followers in the route frame, the others along their heading."""
    xy = ag.xy[qb, qa]  # (Q, 2)
    yaw, speed, rel = ag.yaw[qb, qa], ag.speed[qb, qa], ag.rel_yaw0[qb, qa]
    fol = ag.follower[qb, qa]
    dist, _ = travel(speed[:, None], ag.accel[qb, qa][:, None], times)  # (Q, T)
    out_xy = np.empty(dist.shape + (2,))
    out_yaw = np.empty(dist.shape)
    c = np.flatnonzero(~fol)  # along their heading
    if c.size:
        yc = yaw[c]
        heading = np.stack([np.cos(yc), np.sin(yc)], -1)[:, None]
        out_xy[c] = xy[c][:, None, :] + dist[c][..., None] * heading
        out_yaw[c] = yc[:, None] + 0.0 * times
    f = np.flatnonzero(fol)  # in the route frame
    if f.size:
        bf, af, rf = qb[f], qa[f], rel[f]
        s_f = ag.s[bf, af, 0][:, None] + dist[f] * np.cos(rf)[:, None]
        d_f = ag.d[bf, af, 0][:, None] + dist[f] * ag.drift[bf, af][:, None]
        fxy, fyaw = frame.to_xy(s_f, d_f, rows=bf[:, None])
        out_xy[f] = fxy
        out_yaw[f] = fyaw + rf[:, None]
    return out_xy, out_yaw
