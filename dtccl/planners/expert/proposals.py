"""Stage 4, the proposals: IDM speed profiles at ``speed_fractions`` x the envelope along
every path, simulated at 0.1 s, jerk-limited from the ego's current acceleration, plus a
straight emergency stop per path (the last resort). All are simulated over the scoring
horizon; only the chosen one goes on to 8 s (IDM is causal, so this is the same as
simulating every proposal for 8 s)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.geometry import FloatArray
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.obstacles import Obstacles
from dtccl.planners.expert.paths import Paths
from dtccl.planners.idm import IDMProfile, IDMRollout, braking_profile
from dtccl.vehicle import VehicleParams
from dtccl.world.scenes.types import EGO_A, EGO_V


@dataclass(frozen=True)
class Proposals:
    """The proposals over the scoring horizon: ``sigma``, ``v``, ``a (B, P, F, n_h + 1)``
    (the IDM ones, then the emergency stop when ``cfg.emergency_stop``) and their speed
    fractions ``(F,)`` (0 = the emergency stop); ``run`` the IDM rollout and ``stop`` the
    emergency stops ``(B, P, 1, 81)``, to continue the chosen one."""

    sigma: FloatArray
    v: FloatArray
    a: FloatArray
    fractions: FloatArray
    run: IDMRollout
    stop: IDMProfile | None


def simulate_proposals(
    ego: FloatArray, paths: Paths, obs: Obstacles, vehicle: VehicleParams, cfg: ExpertConfig
) -> Proposals:
    """Every path's proposals, simulated over the scoring horizon."""
    b = ego.shape[0]
    p_count = len(cfg.lateral_offsets)
    fr = np.asarray(cfg.speed_fractions, dtype=np.float64)
    f_count = len(fr)
    v0 = np.maximum(ego[:, EGO_V], 0.0)
    a0 = np.clip(ego[:, EGO_A], -vehicle.max_decel, vehicle.max_accel)
    shape = (b, p_count, f_count)
    # The proposals are simulated only over the scoring horizon; the chosen one (see
    # ``chosen_profile``) is then continued to the full 8 s.
    n_h = round(cfg.score_horizon / DT)
    run = IDMRollout(
        v0=np.broadcast_to(v0[:, None, None], shape),
        a0=np.broadcast_to(a0[:, None, None], shape),
        v_desired=paths.envelope[:, :, None, :],  # x the speed fraction of each row
        ds=cfg.path_ds,
        obstacle_s=obs.s[:, :, None],
        obstacle_ahead_s=obs.ahead[:, :, None],
        obstacle_v=obs.v[:, :, None],
        obstacle_on=obs.on[:, :, None],
        obstacle_dt=cfg.agent_dt,
        params=cfg.idm,
        steps=TRAJECTORY_STEPS,
        dt=DT,
        front_offset=vehicle.front_offset,
        stretch=paths.stretch[:, :, None, :],
        v_scale=fr[None, None, :],
        record_gaps=False,
    )
    run.advance(n_h)
    prof = run.profile()
    sig_all, v_all, a_all = prof.sigma, prof.v, prof.a
    stop = None
    if cfg.emergency_stop:
        # One more proposal per path: brake straight away at the emergency deceleration. It
        # scores poorly on progress and comfort and so only wins when everything else hits.
        stop = braking_profile(
            v0[:, None, None] + np.zeros((b, p_count, 1)),
            a0[:, None, None],
            cfg.idm.emergency_decel,
            cfg.idm.jerk_emergency,
            TRAJECTORY_STEPS,
            DT,
        )
        sig_all = np.concatenate([sig_all, stop.sigma[..., : n_h + 1]], 2)
        v_all = np.concatenate([v_all, stop.v[..., : n_h + 1]], 2)
        a_all = np.concatenate([a_all, stop.a[..., : n_h + 1]], 2)
        fr = np.concatenate([fr, [0.0]])
    return Proposals(sig_all, v_all, a_all, fr, run, stop)


def chosen_profile(
    props: Proposals, best: np.ndarray, cfg: ExpertConfig
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The chosen proposals ``best (B,)`` over the full 8 s: ``sigma``, ``v``, ``a (B, 81)``
    (the IDM ones simulated on from the scoring horizon)."""
    b = best.shape[0]
    p_count = len(cfg.lateral_offsets)
    f_count = len(props.fractions)
    n_h = round(cfg.score_horizon / DT)
    p_idx = best // f_count
    f_idx = best % f_count
    n_idm = len(cfg.speed_fractions)
    is_idm = f_idx < n_idm
    sig = np.empty((b, TRAJECTORY_STEPS + 1))
    spd, acc = np.empty_like(sig), np.empty_like(sig)
    if is_idm.any():
        sel = np.flatnonzero(is_idm)
        rest = props.run.subset((sel * p_count + p_idx[sel]) * n_idm + f_idx[sel])
        rest.advance(TRAJECTORY_STEPS - n_h)
        full = rest.profile()
        sig[sel], spd[sel], acc[sel] = full.sigma, full.v, full.a
    stop = props.stop
    if stop is not None and not is_idm.all():
        sel = np.flatnonzero(~is_idm)
        sig[sel] = stop.sigma[sel, p_idx[sel], 0]
        spd[sel] = stop.v[sel, p_idx[sel], 0]
        acc[sel] = stop.a[sel, p_idx[sel], 0]
    return sig, spd, acc
