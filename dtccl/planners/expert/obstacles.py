"""Stage 3, the obstacles per path, as time-dependent IDM leaders (``agent_dt`` bins):

a) agents that move along the route (followers, see ``agents``) while in the bus corridor,
   seen ``anticipation`` s before they enter it;
b), c) stop lines and crosswalks (``stops``);
d) crossing / oncoming agents: where their swept box enters a corridor ahead of the bus
   within ``yield_horizon``, a stop before the conflict zone unless the bus clears it with a
   safe gap first, or arrives after they left; released once they are through.

Only the (scenario, agent) pairs that come within reach of some path's corridor are worked
on (a flat list); the nearest ``max_leaders`` obstacles of each path go to the IDM.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray, wrap_angle
from dtccl.planners.compiled import kernels as _kernels
from dtccl.planners.expert.agents import Agents
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.paths import Paths, offset_at
from dtccl.planners.expert.stops import Stops, crosswalk_stops, light_stops, signal_priority
from dtccl.planners.idm import fastest_arrival_times
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import VehicleParams
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, EGO_V, EGO_YAW


@dataclass(frozen=True)
class Obstacles:
    """IDM obstacles ``(B, P, J, Mt)`` in ``sigma`` (see ``plan_idm_profile``)."""

    s: FloatArray
    ahead: FloatArray
    v: FloatArray
    on: np.ndarray
    stop_light: np.ndarray  # (B,)
    stop_crosswalk: np.ndarray  # (B,)
    yielding: np.ndarray  # (B, P)
    yield_agent: np.ndarray  # (B, P), -1 = none


@dataclass(frozen=True)
class _PairObstacles:
    """Obstacles ``(Q, P, Mt)`` of ``Q`` (scenario, agent) pairs on every path; whether a
    pair makes a path yield ``(Q, P)`` and where its conflict zone begins."""

    s: FloatArray
    ahead: FloatArray
    v: FloatArray
    on: np.ndarray
    yld: np.ndarray
    s_lo: FloatArray


def build_obstacles(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    paths: Paths,
    ag: Agents,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> Obstacles:
    """Every path's IDM obstacles: the agents (a, d), the lights (b) and crosswalks (c)."""
    b = s0.shape[0]
    p_count = paths.d.shape[1]
    mt = cfg.agent_bin_times().size
    v0 = np.maximum(inputs.ego[:, EGO_V], 0.0)
    qb, qa = _reachable_pairs(paths, ag, vehicle, cfg)
    pairs = None
    yielding = np.zeros((b, p_count), dtype=bool)
    yield_agent = np.full((b, p_count), -1)
    if qb.size:
        pairs = _pair_obstacles(inputs, frame, s0, v0, paths, ag, qb, qa, vehicle, cfg)
        yielding, yield_agent = _yields(pairs, qb, qa, b, p_count)
    lights = light_stops(inputs, s0, v0, vehicle, cfg)
    crosswalks = crosswalk_stops(inputs, frame, s0, v0, ag, vehicle, cfg)
    stop_light = lights.active if lights is not None else np.zeros(b, dtype=bool)
    stop_cw = crosswalks.active if crosswalks is not None else np.zeros(b, dtype=bool)
    stops = [x for x in (lights, crosswalks) if x is not None]
    if not ag.valid.shape[1] and not sum(x.s.shape[1] for x in stops):
        none = (b, p_count, 1, mt)
        return Obstacles(
            np.zeros(none),
            np.zeros(none),
            np.zeros(none),
            np.zeros(none, dtype=bool),
            stop_light,
            stop_cw,
            yielding,
            yield_agent,
        )
    o_s, o_ahead, o_v, o_on = _nearest_leaders(pairs, qb, stops, ag.valid.shape[1], b, p_count, cfg)
    return Obstacles(o_s, o_ahead, o_v, o_on, stop_light, stop_cw, yielding, yield_agent)


def _reachable_pairs(
    paths: Paths, ag: Agents, vehicle: VehicleParams, cfg: ExpertConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The (row, agent) pairs ``(Q,)`` each that come within reach of some path's corridor
    (only those can be obstacles), in row-major order."""
    if not ag.valid.shape[1]:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    half = 0.5 * vehicle.width + cfg.corridor_margin
    d_lo = paths.d.min(axis=(1, 2))[:, None, None] - half
    d_hi = paths.d.max(axis=(1, 2))[:, None, None] + half
    e_max = np.maximum(ag.e_d[..., :-1], ag.e_d[..., 1:])
    lo = np.minimum(ag.d[..., :-1], ag.d[..., 1:]) - e_max
    hi = np.maximum(ag.d[..., :-1], ag.d[..., 1:]) + e_max
    reach = ((lo < d_hi) & (hi > d_lo)).any(-1)
    qb, qa = np.nonzero(ag.valid & reach)
    return qb, qa


def _pair_obstacles(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    v0: FloatArray,
    paths: Paths,
    ag: Agents,
    qb: np.ndarray,
    qa: np.ndarray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> _PairObstacles:
    """The obstacles of the pairs ``(qb, qa)``: followers (a) and crossing agents (d) apart
    (each needs only its own half of the work)."""
    nq = qb.size
    shape = (nq, paths.d.shape[1], cfg.agent_bin_times().size)
    ag_s, ag_ahead, ag_v = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    ag_on = np.zeros(shape, dtype=bool)
    yld = np.zeros(shape[:2], dtype=bool)
    s_lo = np.zeros(shape[:2])
    fol_q = ag.follower[qb, qa]
    for follow in (True, False):
        sel = np.flatnonzero(fol_q == follow)
        if not sel.size:
            continue
        q_b, q_a = qb[sel], qa[sel]
        # Each agent's offset from every path, per bin (Q, P, Mt).
        rel_d = ag.d[q_b, q_a][:, None] - offset_at(paths, q_b, ag.s[q_b, q_a], s0, cfg)
        if follow:
            out = _follower_obstacles(ag, q_b, q_a, s0, rel_d, vehicle, cfg)
        else:
            out = _crossing_obstacles(
                inputs, frame, s0, v0, paths, ag, q_b, q_a, rel_d, vehicle, cfg
            )
        for arr, val in zip((ag_s, ag_ahead, ag_v, ag_on, yld, s_lo), out, strict=True):
            arr[sel] = val
    return _PairObstacles(ag_s, ag_ahead, ag_v, ag_on, yld, s_lo)


def _follower_obstacles(
    ag: Agents,
    qb: np.ndarray,
    qa: np.ndarray,
    s0: FloatArray,
    rel_d: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[FloatArray, ...]:
    """(a) Followers ``(qb, qa)``, ``rel_d (Q, P, Mt)`` off each path: leaders while in the
    corridor, seen ``anticipation`` s early. Obstacles ``(Q, P, Mt)`` (s, ahead, v, on); they
    never make a path yield."""
    half = 0.5 * vehicle.width + cfg.corridor_margin
    s_q, es_q, ed_q = ag.s[qb, qa], ag.e_s[qb, qa], ag.e_d[qb, qa]  # (Q, Mt)
    s0q = s0[qb][:, None]  # (Q, 1)
    shape = rel_d.shape
    inside = np.abs(rel_d) < ed_q[:, None] + half
    n_ant = round(cfg.anticipation / cfg.agent_dt)
    seen = inside.copy()
    for j in range(1, n_ant + 1):
        seen[..., :-j] |= inside[..., j:]
    f_s = np.broadcast_to((s_q - es_q - s0q)[:, None], shape)
    f_ahead = np.broadcast_to((s_q - s0q - vehicle.center_offset)[:, None], shape)
    f_v = np.broadcast_to(ag.v_s[qb, qa][:, None], shape)
    f_on = seen & np.isfinite(f_s) & np.isfinite(f_ahead)
    none = np.zeros(shape[:2])
    return f_s, f_ahead, f_v, f_on, none.astype(bool), none


def _crossing_obstacles(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    v0: FloatArray,
    paths: Paths,
    ag: Agents,
    qb: np.ndarray,
    qa: np.ndarray,
    rel_d: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[FloatArray, ...]:
    """(d) Crossing / oncoming agents ``(qb, qa)``, ``rel_d (Q, P, Mt)`` off each path: a
    stop before the conflict zone of each path they make yield, until they are through.
    Obstacles ``(Q, P, Mt)`` (s, ahead, v, on), whether they make a path yield ``(Q, P)``
    and where its zone begins."""
    taus = cfg.agent_bin_times()
    front = vehicle.front_offset
    s0q = s0[qb][:, None]  # (Q, 1)
    shape = rel_d.shape
    has, t_in, t_out, s_lo, s_hi, s_entry, e_entry = _conflict_zones(
        ag, qb, qa, rel_d, vehicle, cfg
    )
    # Only agents that enter the corridor ahead of the bus front count (one catching up
    # from behind or merging into the bus's side is not a reason to stop). A zone that
    # then reaches back alongside the bus (an oncoming agent in the corridor) starts right
    # in front of it: the path is blocked.
    s_front = (s0 + front)[qb][:, None]  # (Q, 1)
    has &= s_entry - e_entry > s_front
    s_lo = np.maximum(s_lo, s_front + cfg.yield_stop_buffer + 0.5)
    has &= _counts_despite_priority(inputs, s0, v0, ag, qb, qa, t_in, vehicle, cfg)
    yld = has & _must_yield(frame, s0, v0, paths, qb, s_lo, s_hi, t_in, t_out, vehicle, cfg)
    stop_pt = s_lo - s0q - cfg.yield_stop_buffer - front  # rear-axle sigma
    y_s = (stop_pt + front + cfg.idm.min_gap)[..., None]
    y_ahead = (stop_pt + 1.0)[..., None]
    y_on = yld[..., None] & (taus < (t_out + cfg.yield_gap_after)[..., None])
    y_s, y_ahead = np.broadcast_to(y_s, shape), np.broadcast_to(y_ahead, shape)
    y_on = y_on & np.isfinite(y_s) & np.isfinite(y_ahead)
    return y_s, y_ahead, np.zeros(shape), y_on, yld, s_lo


def _conflict_zones(
    ag: Agents,
    qb: np.ndarray,
    qa: np.ndarray,
    rel_d: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Where (and when) the box of each crossing agent ``(qb, qa)``, moving linearly between
    bins, is inside each path's corridor (the part of each bin interval with
    ``|rel_d| < L``): per pair and path ``(Q, P)`` whether it enters within
    ``yield_horizon``, the times it enters and leaves, the zone's extent ``[s_lo, s_hi]``
    (route arc lengths; the whole crossing) and the agent's centre and half extent along the
    route where it first enters."""
    taus = cfg.agent_bin_times()
    half = 0.5 * vehicle.width + cfg.corridor_margin
    s_q, es_q, ed_q = ag.s[qb, qa], ag.e_s[qb, qa], ag.e_d[qb, qa]  # (Q, Mt)
    shape = rel_d.shape
    kernels = _kernels()
    if kernels is not None:  # compiled, the same values (the numpy code below)
        has, t_in, t_out, s_lo, s_hi, s_entry, e_entry = (
            np.empty(shape[:2], dtype=bool if i == 0 else np.float64) for i in range(7)
        )
        kernels.crossing_zones(
            np.ascontiguousarray(rel_d), *(np.ascontiguousarray(x) for x in (ed_q, s_q, es_q)),
            taus, half, cfg.agent_dt, cfg.yield_horizon,
            has, t_in, t_out, s_lo, s_hi, s_entry, e_entry,
        )  # fmt: skip
        return has, t_in, t_out, s_lo, s_hi, s_entry, e_entry
    e_d = ed_q[:, None]  # (Q, 1, Mt)
    r0, r1 = rel_d[..., :-1], rel_d[..., 1:]
    l0, l1 = e_d[..., :-1] + half, e_d[..., 1:] + half
    # |r0 + f (r1 - r0)| < l0 + f (l1 - l0) for f in [0, 1]: two linear conditions.
    a_lo, a_hi = _linear_positive(l0 - r0, (l1 - l0) - (r1 - r0))
    b_lo, b_hi = _linear_positive(l0 + r0, (l1 - l0) + (r1 - r0))
    f_in, f_out = np.maximum(a_lo, b_lo), np.minimum(a_hi, b_hi)
    swept = f_in < f_out
    # The zone is the whole crossing; it counts if it begins within the yield horizon.
    s_a0, s_a1 = s_q[:, None, :-1], s_q[:, None, 1:]
    es = np.maximum(es_q[..., :-1], es_q[..., 1:])[:, None]
    s_at_in = s_a0 + f_in * (s_a1 - s_a0)
    s_at_out = s_a0 + f_out * (s_a1 - s_a0)
    s_lo_bin = np.minimum(s_at_in, s_at_out) - es
    s_hi_bin = np.maximum(s_at_in, s_at_out) + es
    t_enter = np.where(swept, taus[:-1] + f_in * cfg.agent_dt, np.inf)
    t_in = t_enter.min(-1)
    has = swept.any(-1) & (t_in < cfg.yield_horizon)  # (Q, P)
    t_out = np.where(swept, taus[:-1] + f_out * cfg.agent_dt, -np.inf).max(-1)
    t_in = np.where(has, t_in, 0.0)
    t_out = np.where(has, t_out, 0.0)
    s_lo = np.where(swept, s_lo_bin, np.inf).min(-1)
    s_hi = np.where(swept, s_hi_bin, -np.inf).max(-1)
    s_lo = np.where(has, s_lo, 0.0)
    s_hi = np.where(has, s_hi, 0.0)
    first = np.argmin(t_enter, -1)[..., None]
    s_entry = np.take_along_axis(s_at_in, first, -1)[..., 0]
    e_entry = np.take_along_axis(np.broadcast_to(es, s_at_in.shape), first, -1)[..., 0]
    return has, t_in, t_out, s_lo, s_hi, s_entry, e_entry


def _counts_despite_priority(
    inputs: PlannerInput,
    s0: FloatArray,
    v0: FloatArray,
    ag: Agents,
    qb: np.ndarray,
    qa: np.ndarray,
    t_in: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> np.ndarray:
    """Right of way ``(Q, P)``: with a green (or a yellow the bus goes through) at this
    junction, vehicles crossing from the sides are expected to wait at their red; only those
    about to enter within ``cross_commit_time`` count. Oncoming traffic (an unprotected
    left) and pedestrians always count."""
    priority = signal_priority(inputs, s0 + vehicle.front_offset, v0, cfg)  # (B,)
    ego_yaw = np.asarray(inputs.ego, dtype=np.float64)[qb, EGO_YAW]
    rel_ego = np.abs(wrap_angle(ag.yaw[qb, qa] - ego_yaw - np.pi))  # (Q,)
    oncoming = rel_ego < cfg.oncoming_heading
    vehicle_like = ag.kind[qb, qa] != AGENT_PEDESTRIAN
    cross_ok = ((vehicle_like & ~oncoming) & priority[qb])[:, None]
    return ~cross_ok | (t_in <= cfg.cross_commit_time)


def _must_yield(
    frame: RouteFrame,
    s0: FloatArray,
    v0: FloatArray,
    paths: Paths,
    qb: np.ndarray,
    s_lo: FloatArray,
    s_hi: FloatArray,
    t_in: FloatArray,
    t_out: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> np.ndarray:
    """``(Q, P)``: the bus must wait for the agent's zone ``[s_lo, s_hi]`` (occupied over
    ``[t_in, t_out]``): it cannot go first with a safe gap, nor arrive after the agent left,
    and has not reached the zone yet."""
    front = vehicle.front_offset
    s0q = s0[qb][:, None]  # (Q, 1)
    v_cap0 = np.maximum(frame.sample(s0, "speed_limit"), 1.0)
    d_arrive = s_lo - s0q - front
    d_clear = s_hi - s0q + vehicle.rear_overhang
    # Earliest arrival along each path under its speed envelope (curves included), for
    # the scenarios with a crossing agent only.
    rows_u, q_u = np.unique(qb, return_inverse=True)
    t_fast = fastest_arrival_times(
        v0[rows_u, None], cfg.idm.a_max, paths.envelope[rows_u], cfg.path_ds
    )
    t_clear = _time_at_rows(t_fast, q_u, d_clear, v_cap0[rows_u], cfg.path_ds)
    t_arrive = _time_at_rows(t_fast, q_u, d_arrive, v_cap0[rows_u], cfg.path_ds)
    # Commit to going first when the gap is ample, or when it is still acceptable and
    # stopping before the zone would take more than comfortable braking.
    hard_stop = v0[qb][:, None] ** 2 > 2.0 * cfg.yield_decel * np.maximum(
        d_arrive - cfg.yield_stop_buffer, 1e-3
    )
    go_first = (t_clear + cfg.yield_gap_before <= t_in) | (
        hard_stop & (t_clear + cfg.yield_gap_min <= t_in)
    )
    gone = t_arrive >= t_out + cfg.yield_gap_after
    return ~go_first & ~gone & (d_arrive > 0.0)


def _yields(
    pairs: _PairObstacles, qb: np.ndarray, qa: np.ndarray, b: int, p_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """``yielding (B, P)``: some pair makes the path yield; ``yield_agent (B, P)``: the agent
    with the nearest zone (the first on a tie), -1 if none."""
    yld, s_lo = pairs.yld, pairs.s_lo
    yielding = np.zeros((b, p_count), dtype=bool)
    yield_agent = np.full((b, p_count), -1)
    np.logical_or.at(yielding, qb, yld)
    if yielding.any():
        near = np.where(yld, s_lo, np.inf)
        best = np.full((b, p_count), np.inf)
        np.minimum.at(best, qb, near)
        for pp in range(p_count):
            hit = np.flatnonzero(yld[:, pp] & (near[:, pp] == best[qb, pp]))
            rows_hit, first_hit = np.unique(qb[hit], return_index=True)
            yield_agent[rows_hit, pp] = qa[hit[first_hit]]
    return yielding, yield_agent


def _nearest_leaders(
    pairs: _PairObstacles | None,
    qb: np.ndarray,
    stops: list[Stops],
    a: int,
    b: int,
    p_count: int,
    cfg: ExpertConfig,
) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray]:
    """The obstacles ``(B, P, J, Mt)`` (s, ahead, v, on) handed to the IDM. Columns: the
    relevant agents of each row (in agent order; empty slots are off), then the stop lines
    and crosswalks; the nearest ``max_leaders`` of each path are kept."""
    mt = cfg.agent_bin_times().size
    nq = qb.size
    n_static = sum(x.s.shape[1] for x in stops)
    if n_static:
        sv_s, sv_ahead, sv_on = (
            np.concatenate([getattr(x, name) for x in stops], 1) for name in ("s", "ahead", "on")
        )
        sv_on = sv_on & np.isfinite(sv_s) & np.isfinite(sv_ahead)
    else:
        sv_s = sv_ahead = np.zeros((b, 0))
        sv_on = np.zeros((b, 0), dtype=bool)
    slots = 0
    if pairs is not None:
        starts = np.searchsorted(qb, np.arange(b))
        slot = np.arange(nq) - starts[qb]
        slots = int(slot.max()) + 1
        pair = np.full((b, slots), -1)
        pair[qb, slot] = np.arange(nq)
        ag_key = np.where(pairs.on, pairs.s, np.inf).min(-1)  # (Q, P)
        key_ag = np.full((b, slots, p_count), np.inf)
        key_ag[qb, slot] = ag_key
        key_ag = key_ag.transpose(0, 2, 1)
    else:
        key_ag = np.zeros((b, p_count, 0))
    key_st = np.broadcast_to(np.where(sv_on, sv_s, np.inf)[:, None], (b, p_count, n_static))
    keys = np.concatenate([key_ag, key_st], -1)  # (B, P, slots + static)
    total = slots + n_static
    if a + n_static > cfg.max_leaders:  # keep the nearest ones (they decide the IDM leader)
        order = np.argsort(keys, axis=-1, kind="stable")[..., : min(cfg.max_leaders, total)]
    else:
        order = np.broadcast_to(np.arange(total), (b, p_count, total))
    is_ag = order < slots
    si = np.clip(order - slots, 0, max(n_static - 1, 0))
    # Each slot gathers one row (its Mt values, 0 where absent) of a table: the agent pairs
    # per path, then the stop lines and crosswalks (constant in time), then an empty row.
    n_ag = nq * p_count
    tables = []
    ag_rows = (
        (pairs.s, pairs.ahead, pairs.v, pairs.on)
        if pairs is not None
        else tuple(np.zeros((0, p_count, mt), dtype=t) for t in (float, float, float, bool))
    )
    static_on = sv_on.reshape(-1, 1)
    for ag_x, st_x in zip(ag_rows[:3], (sv_s, sv_ahead, None), strict=True):
        st = np.zeros((b * n_static, mt)) if st_x is None else st_x.reshape(-1, 1)
        tables.append(
            np.concatenate(
                [
                    np.where(ag_rows[3], ag_x, 0.0).reshape(n_ag, mt),
                    np.broadcast_to(np.where(static_on, st, 0.0), (b * n_static, mt)),
                    np.zeros((1, mt)),
                ]
            )
        )
    tables.append(
        np.concatenate(
            [
                ag_rows[3].reshape(n_ag, mt),
                np.broadcast_to(static_on, (b * n_static, mt)),
                np.zeros((1, mt), dtype=bool),
            ]
        )
    )
    row = n_ag + np.arange(b)[:, None, None] * n_static + si  # the stop line / crosswalk
    if pairs is not None:
        pid = pair[np.arange(b)[:, None, None], np.minimum(order, slots - 1)]
        pid_row = np.where(
            pid >= 0, pid * p_count + np.arange(p_count)[:, None], len(tables[0]) - 1
        )
        row = np.where(is_ag, pid_row, row)
    o_s, o_ahead, o_v, o_on = (t[row] for t in tables)
    return o_s, o_ahead, o_v, o_on


def _time_at_rows(
    t_fast: FloatArray, qb: np.ndarray, dist: FloatArray, v_end: FloatArray, ds: float
) -> FloatArray:
    """``t_fast (B, P, M)`` of rows ``qb (Q,)`` looked up at distances ``dist (Q, P)``; past
    the grid's end the last time plus the remainder at ``v_end (B,)``."""
    _, p_count, m = t_fast.shape
    x = np.clip(dist, 0.0, None) / ds
    i = np.minimum(x.astype(np.int64), m - 2)
    f = np.minimum(x - i, 1.0)
    flat = t_fast.reshape(-1)
    g = (qb[:, None] * p_count + np.arange(p_count)) * m + i
    lo = flat[g]
    hi = flat[g + 1]
    beyond = np.maximum(dist - ds * (m - 1), 0.0) / np.maximum(v_end[qb], 1.0)[:, None]
    return lo + f * (hi - lo) + beyond


def _linear_positive(c: FloatArray, k: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The sub-interval ``[lo, hi]`` of ``f in [0, 1]`` where ``c + k f > 0`` (empty: lo >= hi)."""
    safe = np.where(np.abs(k) < 1e-12, 1.0, k)
    root = -c / safe
    flat = np.abs(k) < 1e-12
    lo = np.where(flat, np.where(c > 0, 0.0, 1.0), np.where(k > 0, np.clip(root, 0.0, 1.0), 0.0))
    hi = np.where(flat, np.where(c > 0, 1.0, 0.0), np.where(k > 0, 1.0, np.clip(root, 0.0, 1.0)))
    return lo, hi
