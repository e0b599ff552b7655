"""Stage 5, scoring (nuPlan style) and the choice: multipliers (at-fault collision with
oriented boxes, drivable area from the route clearances, offset feasibility) x weighted
average (progress, TTC, speed limit, comfort, clearance margin) over the first
``score_horizon`` s. The centre path wins unless an offset path scores ``offset_hysteresis``
better; when every proposal scores 0, the drivable one that collides latest is taken
(usually the emergency stop)."""

from __future__ import annotations

import numpy as np

from dtccl import DT
from dtccl.geometry import FloatArray
from dtccl.planners.expert.agents import Agents
from dtccl.planners.expert.collisions import collisions
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.paths import Paths
from dtccl.planners.route_frame import RouteFrame, uniform_interp
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import VehicleParams


def score_proposals(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    paths: Paths,
    ag: Agents,
    prof_sigma: FloatArray,
    prof_v: FloatArray,
    prof_a: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, dict[str, FloatArray]]:
    """Scores ``(B, P, F)`` of the proposals' profiles ``(B, P, F, T)`` (arc length ``sigma``
    along the path, speed, acceleration): final score, multiplier, progress (m), fallback
    key, and each term by name."""
    b, p_count, f_count, _ = prof_sigma.shape
    n_h = round(cfg.score_horizon / DT)
    every = max(round(cfg.score_dt / DT), 1)
    ks = np.arange(every, n_h + 1, every)  # scoring steps
    sig_h = prof_sigma[..., : n_h + 1]  # (B, P, F, n_h + 1)
    v_h = prof_v[..., : n_h + 1]
    a_h = prof_a[..., : n_h + 1]

    # Progress along the route.
    progress = sig_h[..., -1]
    best = progress.max(axis=(1, 2), keepdims=True)
    prog_score = np.where(
        best > cfg.progress_min, np.maximum(progress, 0.0) / np.maximum(best, 1e-6), 1.0
    )
    drivable, feasible, margin_score = _clearance_terms(paths, sig_h, cfg)
    speed_score, comfortable = _speed_limit_and_comfort(paths, sig_h, v_h, a_h, cfg)

    # Collisions and TTC against the nearest agents: a bounding-circle test on every pair,
    # the exact oriented-box test and the at-fault rules only on the few that pass it.
    a = ag.valid.shape[1]
    collision_mult = np.ones((b, p_count, f_count))
    first_hit = np.full((b, p_count, f_count), np.inf)
    ttc_ok = np.ones((b, p_count, f_count), dtype=bool)
    if a:
        collision_mult, first_hit, ttc_ok = collisions(
            frame, s0, paths, ag, inputs, sig_h, v_h, ks, vehicle, cfg
        )
    ttc_ok &= collision_mult > 0

    multiplier = collision_mult * drivable * feasible
    w = cfg.weights
    weighted = (
        w.progress * prog_score
        + w.ttc * ttc_ok
        + w.speed_limit * speed_score
        + w.comfort * comfortable
        + w.clearance * margin_score
    ) / w.total
    score = multiplier * weighted
    horizon = cfg.score_horizon
    # When every proposal scores 0: stay on the road, collide as late as possible (the
    # emergency stop usually), then the best of the rest.
    fallback = np.minimum(first_hit, horizon) / horizon + drivable + 0.1 * weighted
    terms = {
        "no_collision": collision_mult,
        "drivable": drivable.astype(np.float64),
        "offset_feasible": feasible.astype(np.float64),
        "progress": prog_score,
        "ttc": ttc_ok.astype(np.float64),
        "speed_limit": speed_score,
        "comfort": comfortable.astype(np.float64),
        "clearance": margin_score,
    }
    return score, multiplier, progress, fallback, terms


def _clearance_terms(
    paths: Paths, sig_h: FloatArray, cfg: ExpertConfig
) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """Drivable area (multiplier), offset feasibility (multiplier) and the clearance margin
    score ``(B, P, F)`` along the part of each path a profile ``sig_h`` traverses."""
    ds = cfg.path_ds
    # Drivable area and offset feasibility along the traversed part of each path.
    i_end = np.clip(np.ceil(sig_h[..., -1] / ds).astype(np.int64) + 1, 0, cfg.path_samples - 1)
    # What no path can avoid at an arc length (a 12 m bus in a tight curve of a narrow lane)
    # is not held against any proposal: otherwise the slowest would win by stopping short.
    unavoidable = np.maximum(paths.excess.min(axis=1, keepdims=True), 0.0)
    cum_excess = np.maximum.accumulate(paths.excess - unavoidable, -1)
    # An offset path may not enter the clearance margin beyond what the centre path suffers
    # at the same arc length (it may still take the inside line of a tight curve).
    centre = np.abs(np.asarray(cfg.lateral_offsets)) < 1e-9
    if centre.any():
        short_c = np.maximum(paths.shortfall[:, centre][:, :1], 0.0)
    else:
        short_c = np.zeros_like(paths.shortfall[:, :1])
    rel_short = paths.shortfall - short_c
    cum_short = np.maximum.accumulate(rel_short, -1)
    i_end = np.minimum(i_end // 2, cum_excess.shape[-1] - 1)  # the 2nd samples' column
    ex = np.take_along_axis(cum_excess, i_end, -1)  # (B, P, F)
    sh = np.take_along_axis(cum_short, i_end, -1)
    ex0 = paths.excess[..., :1] - unavoidable[..., :1]
    sh0 = rel_short[..., :1]
    drivable = ex <= np.maximum(np.maximum(ex0, 0.0) + cfg.drivable_slack, cfg.drivable_tolerance)
    offsets = np.asarray(cfg.lateral_offsets)[None, :, None]
    feasible = (offsets == 0.0) | (sh <= np.maximum(sh0, 0.0) + cfg.drivable_slack)
    margin_score = np.clip(-sh / max(cfg.clearance_margin, 1e-6) + 1.0, 0.0, 1.0)
    return drivable, feasible, margin_score


def _speed_limit_and_comfort(
    paths: Paths, sig_h: FloatArray, v_h: FloatArray, a_h: FloatArray, cfg: ExpertConfig
) -> tuple[FloatArray, np.ndarray]:
    """The speed limit score and whether the profile is comfortable ``(B, P, F)``."""
    b, p_count, f_count, _ = sig_h.shape
    ds = cfg.path_ds
    flat = sig_h.reshape(b, p_count, -1)
    # Speed limit (route limit at the rear axle) and comfort on the planned profile. The
    # limit and the curvature are interpolated along each profile only in the rows where a
    # bound over the samples reached (the lowest limit, the largest curvature) does not
    # already settle the term.
    m = cfg.path_samples
    reach_bp = sig_h.max(axis=(2, 3))  # (B, P)
    beyond = reach_bp > ds * (m - 1)  # extrapolated past the grid: no bound
    i_bp = np.minimum(np.floor(reach_bp / ds).astype(np.int64) + 1, m - 1)
    v_bp = v_h.max(axis=(2, 3))
    i_b = i_bp.max(1)
    # The lowest limit / largest curvature up to a reach: reductions over the first
    # columns only (exact: the same minimum and maximum).
    n_in = int(i_b.max(initial=0)) + 1
    upto = np.arange(n_in) <= i_b[:, None]  # (B, n_in)
    low = np.min(paths.v_limit[:, 0, :n_in], axis=-1, where=upto, initial=np.inf)
    exact = np.flatnonzero((v_bp.max(1) > low) | beyond.any(1))
    over = np.zeros((b, p_count, f_count))
    if exact.size:
        lim = uniform_interp(paths.v_limit[exact], ds, flat[exact].reshape(exact.size, 1, -1))
        lim = lim.reshape((exact.size,) + sig_h.shape[1:])
        over[exact] = np.maximum(v_h[exact, ..., 1:] - lim[..., 1:], 0.0).sum(-1) * DT
    speed_score = np.maximum(0.0, 1.0 - over / (2.23 * cfg.score_horizon))

    cl = cfg.comfort
    jerk = np.diff(a_h, axis=-1) / DT
    comfortable = (
        (a_h.min(-1) > cl.min_lon_accel)
        & (a_h.max(-1) < cl.max_lon_accel)
        & (np.abs(jerk).max(-1) < cl.max_abs_lon_jerk)
    )
    upto = np.arange(n_in) <= i_bp[..., None]  # (B, P, n_in)
    k_max = np.max(np.abs(paths.kappa[..., :n_in]), axis=-1, where=upto, initial=0.0)
    settled = ~beyond & (v_bp**2 * k_max < cl.max_abs_lat_accel)
    settled &= v_bp * k_max < cl.max_abs_yaw_rate
    exact = np.flatnonzero(~settled.all(1))
    if exact.size:
        kap = uniform_interp(paths.kappa[exact], ds, flat[exact])
        kap = kap.reshape((exact.size,) + sig_h.shape[1:])
        v_e = v_h[exact]
        comfortable[exact] &= (np.abs(v_e**2 * kap).max(-1) < cl.max_abs_lat_accel) & (
            np.abs(v_e * kap).max(-1) < cl.max_abs_yaw_rate
        )
    return speed_score, comfortable


def choose(flat_score: FloatArray, fallback: FloatArray, cfg: ExpertConfig) -> np.ndarray:
    """The chosen proposal ``(B,)`` of the scores ``(B, Q)`` (path-major; ``fallback`` the
    key when every proposal scores 0)."""
    b = flat_score.shape[0]
    f_count = flat_score.shape[1] // len(cfg.lateral_offsets)
    best = np.argmax(flat_score, axis=1)
    offsets = np.repeat(np.asarray(cfg.lateral_offsets, dtype=np.float64), f_count)
    centre = np.abs(offsets) < 1e-9
    if centre.any():
        centre_scores = np.where(centre[None, :], flat_score, -np.inf)
        best_centre = np.argmax(centre_scores, axis=1)
        rows = np.arange(b)
        keep_centre = flat_score[rows, best] < flat_score[rows, best_centre] + cfg.offset_hysteresis
        best = np.where(keep_centre, best_centre, best)
    none_ok = flat_score.max(axis=1) <= 0.0
    best = np.where(none_ok, np.argmax(fallback.reshape(b, -1), axis=1), best)
    return best
