"""Stage 2, the proposal paths: for each lateral offset a path in the route's Frenet frame
that blends from the ego's current offset and heading error to the target offset, with its
curvature, speed envelope and the clearance of the bus's footprint corners along it."""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np
from scipy.ndimage import uniform_filter1d

from dtccl.geometry import FloatArray, wrap_angle
from dtccl.planners.compiled import kernels as _kernels
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.helpers import forward_min, lateral_blend
from dtccl.planners.idm import speed_envelope
from dtccl.planners.route_frame import RouteFrame, cos_sin
from dtccl.vehicle import VehicleParams
from dtccl.world.scenes.types import EGO_V, EGO_YAW


@dataclass(frozen=True)
class Paths:
    """Proposal paths: ``(B, P, M)`` per sample on the uniform grid ``sigma = i ds``."""

    d: FloatArray  # lateral offset from the route
    x: FloatArray  # rear-axle positions
    y: FloatArray
    yaw: FloatArray
    kappa: FloatArray
    stretch: FloatArray  # d(path length) / d(sigma)
    v_limit: FloatArray  # route speed limit (B, 1, M)
    envelope: FloatArray  # look-ahead speed envelope incl. curvature cap
    # On every 2nd sample (B, P, Mc), sample i at column min(i // 2, Mc - 1):
    excess: FloatArray  # worst corner beyond the hard limit (m, > 0 = outside)
    shortfall: FloatArray  # worst corner inside the required margin (m, > 0)


def build_paths(
    frame: RouteFrame,
    ego: FloatArray,
    s0: FloatArray,
    d0: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
    guardrails: bool,
) -> Paths:
    """The ``P`` proposal paths of every scenario (one per ``cfg.lateral_offsets``) from the
    ego's route position ``s0, d0 (B,)``; ``guardrails``: the route flags its guardrails."""
    kernels = _kernels()
    sigma = cfg.path_ds * np.arange(cfg.path_samples, dtype=np.float64)
    v0 = np.maximum(ego[:, EGO_V], 0.0)
    d = _lateral_offsets(frame, ego, s0, d0, sigma, v0, cfg, kernels)
    s_path = s0[:, None] + sigma[None, :]  # (B, M)
    x, y, v_limit = _positions(frame, ego, s_path, sigma, d)
    yaw, stretch, kappa = _heading_and_curvature(x, y, cfg)
    envelope = _speed_cap_envelope(v_limit, kappa, vehicle, cfg, kernels)
    excess, shortfall = _corner_margins(
        frame, x, y, yaw, s_path, v0, vehicle, cfg, guardrails, kernels
    )
    return Paths(
        d=d,
        x=x,
        y=y,
        yaw=yaw,
        kappa=kappa,
        stretch=stretch,
        v_limit=v_limit,
        envelope=envelope,
        excess=excess,
        shortfall=shortfall,
    )


def _lateral_offsets(
    frame: RouteFrame,
    ego: FloatArray,
    s0: FloatArray,
    d0: FloatArray,
    sigma: FloatArray,
    v0: FloatArray,
    cfg: ExpertConfig,
    kernels: ModuleType | None,
) -> FloatArray:
    """Each path's offset from the route ``d (B, P, M)``: a cubic Hermite blend from the
    ego's offset and heading error to the path's target offset."""
    m = cfg.path_samples
    offsets = np.asarray(cfg.lateral_offsets, dtype=np.float64)
    _, ref_yaw0 = frame.pose(s0[:, None])
    heading_err = wrap_angle(ego[:, EGO_YAW] - ref_yaw0[:, 0])
    slope0 = np.tan(np.clip(heading_err, -cfg.max_heading_error, cfg.max_heading_error))
    # Blend length ~ v sqrt(|shift|): the same peak lateral acceleration (about
    # 6 / blend_time^2) for any shift, and a replanned blend that keeps converging instead of
    # receding ahead of the bus.
    shift = np.abs(offsets[None, :] - d0[:, None])  # (B, P)
    length = np.clip(v0[:, None] * cfg.blend_time * np.sqrt(shift), cfg.blend_min, cfg.blend_max)
    if kernels is not None:  # lateral_blend compiled: the same values
        d = np.empty((len(d0), len(offsets), m))
        kernels.lateral_blend_grid(
            np.ascontiguousarray(d0, dtype=np.float64), slope0, offsets, sigma, length, d
        )
        return d
    return lateral_blend(
        d0[:, None, None],
        slope0[:, None, None],
        offsets[None, :, None],
        sigma[None, None, :],
        length[:, :, None],
    )  # (B, P, M)


def _positions(
    frame: RouteFrame, ego: FloatArray, s_path: FloatArray, sigma: FloatArray, d: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Rear-axle positions ``x, y (B, P, M)`` of the paths (starting exactly at the ego) and
    the route's speed limit ``(B, 1, M)`` along them."""
    c_x, c_y, c_yaw, v_limit = frame.pose_fields(s_path, ("speed_limit",))
    v_limit = v_limit[:, None, :]
    # x and y apart (B, P, M): cheaper than pairs on a last axis of 2.
    cos_c, sin_c = cos_sin(c_yaw)
    x = c_x[:, None] + d * (-sin_c)[:, None]
    y = c_y[:, None] + d * cos_c[:, None]
    # Remove the tiny start error of the Frenet round trip so the path starts at the ego.
    fade = 1.0 - _smoothstep(sigma / 8.0)
    n_fade = int(np.count_nonzero(fade))  # the first metres only (0 beyond)
    for ch, pos in enumerate((x, y)):
        pos[:, :, :n_fade] += (ego[:, None, None, ch] - pos[:, :, :1]) * fade[None, None, :n_fade]
    return x, y, v_limit


def _heading_and_curvature(
    x: FloatArray, y: FloatArray, cfg: ExpertConfig
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Heading (unwrapped), stretch ``d(path length) / d(sigma)`` and smoothed curvature of
    the paths ``(B, P, M)``."""
    ds = cfg.path_ds
    yaw = np.arctan2(np.gradient(y, axis=2, edge_order=2), np.gradient(x, axis=2, edge_order=2))
    jump = np.any(np.abs(np.diff(yaw, axis=-1)) >= np.pi, axis=(1, 2))
    if jump.any():  # unwrap is a no-op on the other rows
        yaw[jump] = np.unwrap(yaw[jump], axis=-1)
    step = np.sqrt(np.diff(x, axis=2) ** 2 + np.diff(y, axis=2) ** 2)
    stretch = np.concatenate([step, step[..., -1:]], -1) / ds
    stretch = np.maximum(stretch, 0.05)
    kappa = np.gradient(yaw, axis=-1, edge_order=2) / (ds * stretch)
    kappa = uniform_filter1d(kappa, size=max(cfg.curvature_window, 1), axis=-1, mode="nearest")
    return yaw, stretch, kappa


def _speed_cap_envelope(
    v_limit: FloatArray,
    kappa: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
    kernels: ModuleType | None,
) -> FloatArray:
    """The look-ahead speed envelope ``(B, P, M)``: the speed limit capped by the curvature
    (``v^2 kappa <= lat_accel_max``) and the bus's top speed, braked toward at
    ``envelope_decel`` and held at the lowest value over ``speed_lookahead``."""
    m = cfg.path_samples
    ds = cfg.path_ds
    v_curve = np.sqrt(cfg.lat_accel_max / np.maximum(np.abs(kappa), 1e-4))
    v_cap = np.minimum(np.minimum(v_limit, v_curve), vehicle.max_speed)
    # IDM closes on a lower desired speed only asymptotically: look a little ahead.
    w = 2 * round(cfg.speed_lookahead / (2 * ds)) + 1
    if kernels is not None:  # both compiled, the same values
        envelope = np.empty(v_cap.shape)
        kernels.envelope_rows(
            np.ascontiguousarray(v_cap).reshape(-1, m), ds, cfg.envelope_decel, max(w, 1),
            envelope.reshape(-1, m),
        )  # fmt: skip
        return envelope
    envelope = speed_envelope(v_cap, ds, cfg.envelope_decel)
    if w > 1:
        envelope = forward_min(envelope, w)
    return envelope


def _corner_margins(
    frame: RouteFrame,
    x: FloatArray,
    y: FloatArray,
    yaw: FloatArray,
    s_path: FloatArray,
    v0: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
    guardrails: bool,
    kernels: ModuleType | None,
) -> tuple[FloatArray, FloatArray]:
    """Footprint corners against the route clearances: the worst corner's excess beyond the
    hard limits and its shortfall inside the required margin, ``(B, P, Mc)`` each (see
    ``Paths``)."""
    m = cfg.path_samples
    ds = cfg.path_ds
    # On every 2nd sample as far as the fastest proposal of each scenario can get within the
    # scoring horizon (values beyond are held): a flat list of (scenario, sample) pairs.
    h = cfg.score_horizon
    reach = v0 * h + 0.5 * cfg.idm.a_max * h * h + 20.0
    n_check = np.minimum(m, np.ceil(reach / ds).astype(np.int64) + 2)
    n_sub = (n_check + 1) // 2  # samples 0, 2, 4, ... below n_check
    mc = int(n_sub.max(initial=1))
    qb, qj = np.nonzero(np.arange(mc) < n_sub[:, None])
    qi = 2 * qj
    # The footprint's corners (front-left, rear-left, rear-right, front-right), (Q, P, 4).
    yaw_q = yaw[qb, :, qi]
    hdx, hdy = cos_sin(yaw_q)
    cxf = x[qb, :, qi] + vehicle.center_offset * hdx
    cyf = y[qb, :, qi] + vehicle.center_offset * hdy
    hl, hw = 0.5 * vehicle.length, 0.5 * vehicle.width
    c_lon = np.array([hl, -hl, -hl, hl])
    c_lat = np.array([hw, hw, -hw, -hw])
    # (Q, P, 4, 2), x and y each contiguous (a view of (2, Q, P, 4)): faster to project.
    corners = np.empty((2, *cxf.shape, 4))
    for c in range(4):
        corners[0, ..., c] = cxf + c_lon[c] * hdx - c_lat[c] * hdy
        corners[1, ..., c] = cyf + c_lon[c] * hdy + c_lat[c] * hdx
    corners = np.moveaxis(corners, 0, -1)
    lon = np.array([vehicle.front_offset, -vehicle.rear_overhang] * 2)[[0, 1, 1, 0]]
    s_guess = s_path[qb, qi][:, None, None] + lon
    q_rows = qb[:, None, None]
    s_c, d_c, g_c = frame.project_segments(corners, s_guess, 2, rows=q_rows)
    if guardrails:
        left, right, gl, gr = frame.sample_segments(
            s_c, g_c, ("left_clearance", "right_clearance", "extra0", "extra1"), rows=q_rows
        )
        need_l = np.where(gl > 0.5, cfg.guardrail_margin, cfg.clearance_margin)
        need_r = np.where(gr > 0.5, cfg.guardrail_margin, cfg.clearance_margin)
    else:
        left, right = frame.sample_segments(
            s_c, g_c, ("left_clearance", "right_clearance"), rows=q_rows
        )
        need_l = need_r = np.array(cfg.clearance_margin)

    # (Q, P) -> (B, P, Mc), held per scenario beyond its last sample: the pairs are each
    # scenario's first n_sub samples, in order.
    held_at = (np.cumsum(n_sub) - n_sub)[:, None] + np.minimum(np.arange(mc), n_sub[:, None] - 1)

    def _held(x_q: FloatArray) -> FloatArray:
        return x_q[held_at].transpose(0, 2, 1)

    if kernels is not None:  # compiled, the same values
        corner = tuple(
            np.ascontiguousarray(np.broadcast_to(v, d_c.shape)).reshape(-1, d_c.shape[-1])
            for v in (d_c, left, right, need_l, need_r)
        )
        ex_q, short_q = np.empty(d_c.shape[:-1]), np.empty(d_c.shape[:-1])
        kernels.corner_margins(*corner, ex_q.reshape(-1), short_q.reshape(-1))
    else:
        ex_q = np.maximum(d_c - left, -d_c - right).max(-1)
        short_q = np.maximum(d_c + need_l - left, -d_c + need_r - right).max(-1)
    return _held(ex_q), _held(short_q)


def _smoothstep(u: FloatArray) -> FloatArray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def offset_at(
    paths: Paths, rows: np.ndarray, s: FloatArray, s0: FloatArray, cfg: ExpertConfig
) -> FloatArray:
    """Every path's lateral offset ``(Q, P, T)`` at route arc lengths ``s (Q, T)`` of the
    scenario rows ``rows (Q,)``, linear between samples and clamped to the grid; ``s0 (B,)``
    the ego's arc length (the grid's start)."""
    m = cfg.path_samples
    p_count = paths.d.shape[1]
    sigma_max = cfg.path_ds * (m - 1)
    u = np.clip(s - s0[rows][:, None], 0.0, sigma_max) / cfg.path_ds
    i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
    frac = (u - i)[:, None]
    idx = ((rows[:, None] * p_count + np.arange(p_count)) * m)[..., None] + i[:, None]
    flat_d = paths.d.reshape(-1)
    lo_d = flat_d[idx]
    return lo_d + frac * (flat_d[idx + 1] - lo_d)
