"""The expert planner: a PDM-Closed style "human driver" for a 12 m bus.

Everything is batched over ``B`` scenarios with numpy; the only Python loops run over the
IDM simulation steps, the agents' prediction bins and a handful of proposal paths. Agents
enter the (scenario x path x time) tensors only as flat lists of the (scenario, agent)
pairs that can matter (near a corridor, a collision candidate); every such prefilter is a
conservative bound, so the result is the same as checking every pair.

Per call (stateless: nothing carries over between calls but the ego state itself):

1. Route frame: the ego's rear axle is projected onto the route reference -> ``s0``, ``d0``.
2. Paths: for each lateral offset ``o`` (default -1, 0, +1 m) a path in the route's Frenet
   frame blends from the current ``(d0, heading error)`` to ``d = o`` (cubic Hermite) over
   ``clip(3 s * v * sqrt(|shift|), 12, 40)`` m: ~0.7 m/s^2 peak lateral acceleration for
   any shift, 30-40 m for a 1 m shift at cruise speed. Each path carries its curvature, a
   speed-limit profile capped so that ``v^2 kappa <= lat_accel_max`` and a look-ahead
   envelope (slows before lower limits and curves). Where the footprint corners would leave
   the route clearances (``drivable``), or an offset path comes within ``clearance_margin``
   of them (more than the centre path does), the proposal is out.
3. Obstacles per path, as IDM leaders (time-dependent, 0.5 s bins over 10 s):
   a) agents that move along the route (heading within 45 deg of it, either way, or
      standing) in the bus corridor (path +- half width + margin), predicted at constant
      velocity (or their current braking) in the Frenet frame, seen up to ``anticipation``
      s before they enter it;
   b) red lights, and yellow lights with room to stop at <= 3 m/s^2: a stop at the line;
   c) crosswalks with a pedestrian (or cyclist) on them near the bus corridor, or walking
      toward it: a stop before the crosswalk;
   d) agents crossing the route (heading more than 45 deg off it, or away from it: the
      oncoming traffic of an unprotected left, cross traffic, jaywalkers), predicted at
      constant velocity along their heading: where their swept box enters a corridor ahead
      of the bus within 8 s, a stop before the conflict zone unless the bus clears it with a
      safe gap first, or arrives after they left; released once they are through. With a
      green (or a passed stop line) vehicles from the sides count only when about to enter.
4. Proposals: IDM profiles at ``speed_fractions`` x the envelope, for every path
   (15 by default), simulated at 0.1 s, jerk-limited from the ego's current acceleration;
   plus a straight emergency stop per path (the last resort). All are simulated over the
   scoring horizon; only the chosen one goes on to 8 s (IDM is causal, so this is the same
   as simulating every proposal for 8 s).
5. Scoring over the first 4 s, nuPlan style: multipliers (at-fault collision with oriented
   boxes, drivable area from the route clearances, offset feasibility) x weighted average
   (progress, TTC, speed limit, comfort, clearance margin). The centre path wins unless an
   offset path scores ``offset_hysteresis`` better; when every proposal scores 0, the
   drivable one that collides latest is taken (usually the emergency stop).
6. Output: the chosen proposal's rear-axle poses ``(B, 80, 3)``.

Units: m, s, rad, m/s; arc lengths ``s`` are route-absolute, ``sigma = s - s0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.planners.compiled import kernels as _kernels
from dtccl.planners.idm import (
    IDMParams,
    IDMRollout,
    braking_profile,
    fastest_arrival_times,
    speed_envelope,
)
from dtccl.planners.interface import Planner, PlannerInput
from dtccl.planners.route_frame import RouteFrame, cos_sin, uniform_interp, uniform_interp_many
from dtccl.vehicle import VehicleParams
from dtccl.world.map_types import LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN, LIGHT_YELLOW
from dtccl.world.scenario import (
    AGENT_BICYCLE,
    AGENT_PEDESTRIAN,
    AGENT_STATIC,
    EGO_A,
    EGO_V,
    EGO_YAW,
)

_FAR = 1e5  # m, where invalid agents are parked


@dataclass(frozen=True)
class ScoreWeights:
    """Weights of the averaged (non-multiplier) terms, nuPlan's where nuPlan has one."""

    progress: float = 5.0
    ttc: float = 5.0
    speed_limit: float = 4.0
    comfort: float = 2.0
    clearance: float = 1.0

    def __post_init__(self) -> None:
        for name in ("progress", "ttc", "speed_limit", "comfort", "clearance"):
            if getattr(self, name) < 0:
                raise ValueError(f"ScoreWeights.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def total(self) -> float:
        return self.progress + self.ttc + self.speed_limit + self.comfort + self.clearance


@dataclass(frozen=True)
class ComfortLimits:
    """nuPlan's ``ego_is_comfortable`` bounds, checked on the planned profile."""

    min_lon_accel: float = -4.05
    max_lon_accel: float = 2.40
    max_abs_lat_accel: float = 4.89
    max_abs_lon_jerk: float = 4.13
    max_abs_yaw_rate: float = 0.95


@dataclass(frozen=True)
class ExpertConfig:
    """Every tunable of the expert in one place (lengths m, times s, speeds m/s)."""

    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    lateral_offsets: tuple[float, ...] = (-1.0, 0.0, 1.0)
    idm: IDMParams = field(default_factory=IDMParams)
    # Paths and speed profile.
    path_ds: float = 1.0
    path_samples: int = 240
    blend_time: float = 3.0  # blend length = clip(v * blend_time * sqrt(|shift|), min, max)
    blend_min: float = 12.0  # ~0.7 m/s^2 peak lateral accel for a 1 m shift at any speed
    blend_max: float = 40.0
    max_heading_error: float = 0.6  # rad, clip of the initial blend slope
    lat_accel_max: float = 1.5
    envelope_decel: float = 1.0  # look-ahead braking toward lower limits and curves
    speed_lookahead: float = 10.0  # m, desired speed = lowest envelope over this stretch
    curvature_window: int = 5  # samples of the moving average over the path curvature
    # Corridor and clearances.
    corridor_margin: float = 0.5  # lateral margin of the bus corridor for IDM leaders
    clearance_margin: float = 0.4  # room an offset path needs to the hard limits
    guardrail_margin: float = 0.8  # idem next to a guardrail (if the inputs flag them)
    drivable_slack: float = 0.1  # a path may not get worse than the current pose by more
    drivable_tolerance: float = 0.3  # m outside the limits that still passes (nuPlan's)
    # Agents.
    agent_dt: float = 0.5  # prediction bins
    agent_horizon: float = 10.0  # beyond the 8 s IDM run: a crossing's far end is seen too
    anticipation: float = 1.0  # a leader counts this long before it enters the corridor
    follow_heading: float = np.pi / 4  # agents within this of the route heading follow it
    static_speed: float = 0.3  # slower agents count as standing
    brake_window: float = 0.5  # s of history over which braking is estimated
    brake_min: float = 0.8  # m/s^2, weaker braking is taken as noise (constant velocity)
    brake_max: float = 6.0
    follow_lateral: float = 8.0  # m, followers are within this of the route now
    agent_lateral_range: float = 30.0  # m, agents never nearer the route are ignored
    max_leaders: int = 8  # obstacles per path handed to the IDM loop
    # Crossing / oncoming agents (yield).
    yield_horizon: float = 8.0  # s, must cover the time the bus needs to clear a junction
    yield_gap_before: float = 1.5  # s the bus must have cleared before they arrive
    yield_gap_after: float = 1.0  # s after they left before the bus may be there
    yield_stop_buffer: float = 1.5  # m, front bumper to the conflict zone when waiting
    yield_gap_min: float = 0.5  # s, enough to go first when stopping would be harsh
    yield_decel: float = 3.0  # harsher stops than this count as harsh
    oncoming_heading: float = np.pi / 4  # agents within this of the ego's reverse: oncoming
    cross_commit_time: float = 1.5  # s: crossing vehicles this close still count on a green
    priority_behind: float = 40.0  # m behind the front a passed stop line still rules
    priority_ahead: float = 60.0  # m ahead the next stop line rules the junction
    # Stop lines and crosswalks.
    stop_line_buffer: float = 0.5  # m, front bumper to the stop line when waiting
    yellow_decel: float = 3.0
    red_decel: float = 4.5
    crosswalk_buffer: float = 1.0
    crosswalk_s_pad: float = 2.0  # m beyond [enter, exit] where a pedestrian still counts
    crosswalk_lateral: float = 1.5  # m beyond the corridor where a pedestrian still counts
    crosswalk_time: float = 4.0  # s a walking pedestrian may take to reach the corridor
    crosswalk_decel: float = 4.0
    # Scoring.
    score_horizon: float = 4.0
    score_dt: float = 0.2
    ttc_every: int = 2  # TTC at every 2nd scoring step
    ttc_taus: tuple[float, ...] = (0.5, 0.9)  # s of constant-velocity projection
    max_collision_agents: int = 8
    collision_broadphase: float = 3.0  # m, agents farther from every corridor are skipped
    passing_margin: float = 0.5  # m, agents' boxes are this much wider in the collision check
    weights: ScoreWeights = field(default_factory=ScoreWeights)
    comfort: ComfortLimits = field(default_factory=ComfortLimits)
    offset_hysteresis: float = 0.05
    emergency_stop: bool = True  # add a straight emergency stop per path (fraction 0)
    progress_min: float = 2.0  # m, below this best progress every proposal scores 1

    def __post_init__(self) -> None:
        if not self.speed_fractions or min(self.speed_fractions) <= 0:
            raise ValueError(f"ExpertConfig.speed_fractions must be > 0: {self.speed_fractions}")
        if not self.lateral_offsets:
            raise ValueError("ExpertConfig.lateral_offsets must not be empty")
        for name in ("path_ds", "agent_dt", "score_dt", "score_horizon", "lat_accel_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ExpertConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.path_samples < 8:
            raise ValueError(f"ExpertConfig.path_samples must be >= 8, got {self.path_samples}")
        if not self.blend_min <= self.blend_max:
            raise ValueError("ExpertConfig.blend_min must be <= blend_max")
        if self.score_horizon > TRAJECTORY_STEPS * DT:
            raise ValueError("ExpertConfig.score_horizon exceeds the 8 s trajectory")
        if self.agent_horizon < TRAJECTORY_STEPS * DT:
            raise ValueError("ExpertConfig.agent_horizon must cover the 8 s trajectory")

    def agent_bin_times(self) -> FloatArray:
        """Times (s) of the agents' prediction bins ``(Mt,)``: 0, ``agent_dt``, ... up to
        ``agent_horizon``."""
        mt = round(self.agent_horizon / self.agent_dt) + 1
        return self.agent_dt * np.arange(mt, dtype=np.float64)

    @property
    def num_proposals(self) -> int:
        """Proposals per scenario: paths x (speed fractions + the emergency stop)."""
        return (len(self.speed_fractions) + int(self.emergency_stop)) * len(self.lateral_offsets)


@dataclass(frozen=True)
class ExpertPlan:
    """What ``plan_expert`` decided, batched over ``B`` (``Q`` = proposals, path-major).

    - ``poses (B, 80, 3)``: rear-axle ``[x, y, yaw]`` at ``t + 0.1 k``, ``k = 1..80``
    - ``speed (B, 81)``, ``accel (B, 81)``: the chosen profile, index 0 = now
    - ``chosen (B,)`` proposal index (``path * F + f`` with ``F`` = speed fractions, plus one
      for the emergency stop); ``offset (B,)`` its lateral offset (m) and ``fraction (B,)``
      its speed fraction (0 = the emergency stop)
    - ``scores (B, Q)``; ``multiplier (B, Q)``; ``progress (B, Q)`` (m in the scoring horizon)
    - ``terms``: each scoring term ``(B, Q)`` by name (``no_collision``, ``drivable``,
      ``offset_feasible``, ``progress``, ``ttc``, ``speed_limit``, ``comfort``, ``clearance``)
    - ``s0, d0 (B,)``: the ego's route arc length and lateral offset
    - ``stop_light``, ``stop_crosswalk (B,)``: a light / crosswalk stop was active
    - ``yielding (B, P)``: some crossing agent made that path yield; ``yield_agent (B, P)``
      the agent index whose conflict zone is nearest (-1 if none)
    """

    poses: FloatArray
    speed: FloatArray
    accel: FloatArray
    chosen: np.ndarray
    offset: FloatArray
    fraction: FloatArray
    scores: FloatArray
    multiplier: FloatArray
    progress: FloatArray
    terms: dict[str, FloatArray]
    s0: FloatArray
    d0: FloatArray
    stop_light: np.ndarray
    stop_crosswalk: np.ndarray
    yielding: np.ndarray
    yield_agent: np.ndarray


# ----------------------------------------------------------------------------------------
# Pure helpers (reusable by the safety driver)
# ----------------------------------------------------------------------------------------


def lateral_blend(
    d0: FloatArray, slope0: FloatArray, d_target: FloatArray, sigma: FloatArray, length: FloatArray
) -> FloatArray:
    """Cubic Hermite lateral profile ``d(sigma)`` from ``(d0, d'(0) = slope0)`` to
    ``(d_target, d' = 0)`` at ``sigma = length``, constant beyond; all arguments broadcast."""
    u = np.clip(sigma / length, 0.0, 1.0)
    u2, u3 = u * u, u * u * u
    h00 = 2 * u3 - 3 * u2 + 1
    h10 = u3 - 2 * u2 + u
    h01 = -2 * u3 + 3 * u2
    return d0 * h00 + length * slope0 * h10 + d_target * h01


def obb_overlap(
    ca: FloatArray,
    yaw_a: FloatArray,
    half_a: FloatArray,
    cb: FloatArray,
    yaw_b: FloatArray,
    half_b: FloatArray,
) -> np.ndarray:
    """Separating-axis test of oriented boxes given by centre ``(..., 2)``, yaw ``(...)`` and
    half extents ``(..., 2)`` [half length, half width]; all broadcast. Touching = no overlap.

    Same answer as ``dtccl.geometry.boxes_overlap`` on the corners, at a fraction of the cost.
    """
    return _obb_overlap_dirs(
        ca, np.cos(yaw_a), np.sin(yaw_a), half_a, cb, np.cos(yaw_b), np.sin(yaw_b), half_b
    )


def _obb_overlap_dirs(
    ca: FloatArray,
    ax: FloatArray,
    ay: FloatArray,
    half_a: FloatArray,
    cb: FloatArray,
    bx: FloatArray,
    by: FloatArray,
    half_b: FloatArray,
) -> np.ndarray:
    """``obb_overlap`` with each box's heading given as a unit vector ``(x, y)``."""
    return _obb_overlap_parts(
        ca[..., 0], ca[..., 1], ax, ay, half_a[..., 0], half_a[..., 1],
        cb[..., 0], cb[..., 1], bx, by, half_b[..., 0], half_b[..., 1],
    )  # fmt: skip


def _obb_overlap_parts(
    ax: FloatArray,
    ay: FloatArray,
    ux: FloatArray,
    uy: FloatArray,
    la: FloatArray,
    wa: FloatArray,
    bx: FloatArray,
    by: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    lb: FloatArray,
    wb: FloatArray,
) -> np.ndarray:
    """Separating-axis overlap test with every quantity apart: box a at ``(ax, ay)`` heading
    ``(ux, uy)``, half length / width ``la, wa``; box b likewise. Box a's axes are
    u = (ux, uy), (-uy, ux); box b's likewise."""
    dx, dy = bx - ax, by - ay
    cuu = np.abs(ux * vx + uy * vy)
    cuv = np.abs(uy * vx - ux * vy)
    sep = np.abs(dx * ux + dy * uy) >= la + lb * cuu + wb * cuv
    sep |= np.abs(ux * dy - uy * dx) >= wa + lb * cuv + wb * cuu
    sep |= np.abs(dx * vx + dy * vy) >= lb + la * cuu + wa * cuv
    sep |= np.abs(vx * dy - vy * dx) >= wb + la * cuv + wa * cuu
    return ~sep


def box_extents_frenet(
    length: FloatArray, width: FloatArray, rel_yaw: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Half extents of a box along / across a reference whose heading differs by ``rel_yaw``."""
    c, s = np.abs(np.cos(rel_yaw)), np.abs(np.sin(rel_yaw))
    return 0.5 * (length * c + width * s), 0.5 * (length * s + width * c)


def stop_decision(
    distance: FloatArray, v0: FloatArray, state: np.ndarray, yellow_decel: float, red_decel: float
) -> np.ndarray:
    """Whether to stop for a light: ``distance`` (m) from the front bumper to the stop point,
    ``state`` ``LIGHT_*``. Red: stop if the bus can stop within 1.5 m past the point braking
    at ``red_decel``; yellow: if it can within 1 m at ``yellow_decel``; otherwise go."""
    v2 = np.maximum(v0, 0.0) ** 2
    red = (state == LIGHT_RED) & (distance > -1.5)
    red &= v2 <= 2.0 * red_decel * np.maximum(distance + 1.5, 1e-3)
    yellow = (state == LIGHT_YELLOW) & (distance > -1.0)
    yellow &= v2 <= 2.0 * yellow_decel * np.maximum(distance + 1.0, 1e-3)
    return red | yellow


# ----------------------------------------------------------------------------------------
# Stages of plan_expert
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Paths:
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


def _build_paths(
    frame: RouteFrame,
    ego: FloatArray,
    s0: FloatArray,
    d0: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
    guardrails: bool,
) -> _Paths:
    m = cfg.path_samples
    ds = cfg.path_ds
    sigma = ds * np.arange(m, dtype=np.float64)
    offsets = np.asarray(cfg.lateral_offsets, dtype=np.float64)
    v0 = np.maximum(ego[:, EGO_V], 0.0)
    _, ref_yaw0 = frame.pose(s0[:, None])
    heading_err = wrap_angle(ego[:, EGO_YAW] - ref_yaw0[:, 0])
    slope0 = np.tan(np.clip(heading_err, -cfg.max_heading_error, cfg.max_heading_error))
    # Blend length ~ v sqrt(|shift|): the same peak lateral acceleration (about
    # 6 / blend_time^2) for any shift, and a replanned blend that keeps converging instead of
    # receding ahead of the bus.
    shift = np.abs(offsets[None, :] - d0[:, None])  # (B, P)
    length = np.clip(v0[:, None] * cfg.blend_time * np.sqrt(shift), cfg.blend_min, cfg.blend_max)
    kernels = _kernels()
    if kernels is not None:  # lateral_blend compiled: the same values
        d = np.empty((len(d0), len(offsets), m))
        kernels.lateral_blend_grid(
            np.ascontiguousarray(d0, dtype=np.float64), slope0, offsets, sigma, length, d
        )
    else:
        d = lateral_blend(
            d0[:, None, None],
            slope0[:, None, None],
            offsets[None, :, None],
            sigma[None, None, :],
            length[:, :, None],
        )  # (B, P, M)
    s_path = s0[:, None] + sigma[None, :]  # (B, M)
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
    yaw = np.arctan2(np.gradient(y, axis=2, edge_order=2), np.gradient(x, axis=2, edge_order=2))
    jump = np.any(np.abs(np.diff(yaw, axis=-1)) >= np.pi, axis=(1, 2))
    if jump.any():  # unwrap is a no-op on the other rows
        yaw[jump] = np.unwrap(yaw[jump], axis=-1)
    step = np.sqrt(np.diff(x, axis=2) ** 2 + np.diff(y, axis=2) ** 2)
    stretch = np.concatenate([step, step[..., -1:]], -1) / ds
    stretch = np.maximum(stretch, 0.05)
    kappa = np.gradient(yaw, axis=-1, edge_order=2) / (ds * stretch)
    kappa = uniform_filter1d(kappa, size=max(cfg.curvature_window, 1), axis=-1, mode="nearest")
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
    else:
        envelope = speed_envelope(v_cap, ds, cfg.envelope_decel)
        if w > 1:
            envelope = _forward_min(envelope, w)

    # Footprint corners against the route clearances, on every 2nd sample as far as the
    # fastest proposal of each scenario can get within the scoring horizon (values beyond
    # are held): a flat list of (scenario, sample) pairs.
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
            np.ascontiguousarray(np.broadcast_to(x, d_c.shape)).reshape(-1, d_c.shape[-1])
            for x in (d_c, left, right, need_l, need_r)
        )
        ex_q, short_q = np.empty(d_c.shape[:-1]), np.empty(d_c.shape[:-1])
        kernels.corner_margins(*corner, ex_q.reshape(-1), short_q.reshape(-1))
    else:
        ex_q = np.maximum(d_c - left, -d_c - right).max(-1)
        short_q = np.maximum(d_c + need_l - left, -d_c + need_r - right).max(-1)
    excess, shortfall = _held(ex_q), _held(short_q)

    return _Paths(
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


def _forward_min(x: FloatArray, w: int) -> FloatArray:
    """Minimum over the window ``[i, i + w - 1]`` along the last axis, the last value held
    beyond the end (``minimum_filter1d(x, w, origin=-(w // 2), mode="nearest")``), by
    doubling windows (a minimum is exact: the same values)."""
    n = x.shape[-1]
    out = np.concatenate([x, np.repeat(x[..., -1:], w - 1, -1)], -1)
    span = 1
    while 2 * span <= w:
        out = np.minimum(out[..., :-span], out[..., span:])
        span *= 2
    if w > span:
        out = np.minimum(out[..., : -(w - span)], out[..., w - span :])
    return out[..., :n]


def _smoothstep(u: FloatArray) -> FloatArray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class _Agents:
    """Agents in the route frame; ``(B, A)`` now, ``(B, A, Mt)`` per prediction bin."""

    valid: np.ndarray
    kind: np.ndarray
    follower: np.ndarray  # moves along the route, either way (or stands): Frenet prediction
    size: FloatArray  # (B, A, 2)
    xy: FloatArray  # (B, A, 2) now
    yaw: FloatArray
    speed: FloatArray
    s: FloatArray  # (B, A, Mt) centre arc length
    d: FloatArray
    e_s: FloatArray  # half extent along the route
    e_d: FloatArray  # half extent across
    v_s: FloatArray  # speed along the route
    v_d0: FloatArray  # (B, A) lateral speed now
    rel_yaw0: FloatArray  # (B, A) heading relative to the route now (pi: lane-keeping oncoming)
    accel: FloatArray  # (B, A) braking estimated from the history (<= 0)
    drift: FloatArray  # (B, A) followers' lateral metres per metre travelled


def _agents_in_frame(
    inputs: PlannerInput, frame: RouteFrame, s0: FloatArray, cfg: ExpertConfig
) -> _Agents:
    half_width = 0.5 * inputs.vehicle.width
    valid = np.asarray(inputs.agent_valid, dtype=bool)
    xy_raw = np.asarray(inputs.agent_xy, dtype=np.float64)
    yaw_raw = np.asarray(inputs.agent_yaw, dtype=np.float64)
    spd_raw = np.asarray(inputs.agent_speed, dtype=np.float64)
    size_raw = np.asarray(inputs.agent_size, dtype=np.float64)
    valid = (
        valid
        & np.all(np.isfinite(xy_raw), -1)
        & np.isfinite(yaw_raw)
        & np.isfinite(spd_raw)
        & np.all(np.isfinite(size_raw), -1)
    )
    xy = np.where(valid[..., None], xy_raw, _FAR)
    yaw = np.where(valid, yaw_raw, 0.0)
    speed = np.where(valid, np.maximum(spd_raw, 0.0), 0.0)
    size = np.where(valid[..., None], np.maximum(size_raw, 0.1), 0.1)
    kind = np.asarray(inputs.agent_kind)
    b, a = valid.shape
    taus = cfg.agent_bin_times()
    mt = taus.size
    if a == 0:
        z = np.zeros((b, 0, mt))
        z2 = np.zeros((b, 0))
        return _Agents(
            valid, kind, valid.copy(), size, xy, yaw, speed, z, z, z, z, z, z2, z2, z2, z2
        )

    accel = _braking_from_history(inputs, valid, speed, cfg)
    s_min = s0 - 40.0
    s_max = s0 + cfg.path_samples * cfg.path_ds + 20.0
    stride = max(round(2.0 / max(float(np.median(np.diff(frame.s[0]))), 1e-3)), 1)
    guess0, seg0 = frame.nearest_segments(xy, s_min, s_max, stride=stride)
    s_now, d_now, seg_now = frame.project_segments(xy, guess0, 3, guess_segment=seg0)
    (ry,) = frame.sample_segments(s_now, seg_now, ("yaw",))
    rel0 = wrap_angle(yaw - ry)
    standing = speed < cfg.static_speed
    # Followers: near the route now and moving along it, either way (or standing): they
    # follow the road's curvature in the Frenet frame (an oncoming car on a curved road
    # stays in its lane instead of cutting across ours). Everything else is predicted in
    # Cartesian coordinates.
    near_now = np.abs(d_now) < cfg.follow_lateral
    same_way = np.abs(rel0) < cfg.follow_heading
    # Oncoming traffic follows its own lane (box taken as aligned with the route, no drift)
    # only while its width clears the bus's corridor: one
    # in or entering the corridor (crossing at a junction, head-on) is a crossing agent.
    beside = np.abs(d_now) - 0.5 * size[..., 1] > half_width + cfg.corridor_margin
    reverse = (np.abs(rel0) > np.pi - cfg.follow_heading) & beside
    follower = near_now & (same_way | reverse | standing)
    v_d0 = speed * np.sin(rel0)

    # Followers: constant velocity (or braking) in the Frenet frame, following the road;
    # the others keep their projection now, but for the moving ones (crossing, below).
    dist, spd = travel(speed[..., None], accel[..., None], taus)  # (B, A, Mt)
    rel_f = np.where(reverse, np.pi, rel0)  # oncoming traffic keeps its lane
    s_fr = s_now[..., None] + dist * np.cos(rel_f)[..., None]
    drift = np.sin(rel_f)
    d_fr = d_now[..., None] + dist * drift[..., None]
    f3 = follower[..., None]
    s = np.where(f3, s_fr, s_now[..., None])
    d = np.where(f3, d_fr, d_now[..., None])
    # Heading relative to the route per bin: constant but for the moving crossing agents;
    # box extents along / across the route and the speed along it.
    rel_const = np.where(follower, rel_f, rel0)
    cos_c, sin_c = np.cos(rel_const), np.sin(rel_const)
    c_abs, s_abs = np.abs(cos_c), np.abs(sin_c)
    e_s = np.repeat((0.5 * (size[..., 0] * c_abs + size[..., 1] * s_abs))[..., None], mt, -1)
    e_d = np.repeat((0.5 * (size[..., 0] * s_abs + size[..., 1] * c_abs))[..., None], mt, -1)
    v_s = spd * cos_c[..., None]
    # Crossing / oncoming agents: constant velocity along their heading, each bin projected
    # afresh (an agent on a road the route leaves projects nowhere useful until it comes
    # near); only those agents, gathered into a flat list with their scenario row.
    # Standing ones keep their projection now (only the moving ones are predicted).
    rows, cols = np.nonzero(valid & ~follower & (speed >= cfg.static_speed))
    if rows.size:
        out_s, out_d, out_r = _predict_crossing(
            frame, rows, xy[rows, cols], yaw[rows, cols], speed[rows, cols], accel[rows, cols],
            s_now[rows, cols], d_now[rows, cols], seg_now[rows, cols], rel0[rows, cols],
            s_min, s_max, stride, cfg,
        )  # fmt: skip
        s[rows, cols], d[rows, cols] = out_s, out_d
        cos_r, sin_r = cos_sin(out_r)
        c_abs, s_abs = np.abs(cos_r), np.abs(sin_r)
        length, width = size[rows, cols, 0][:, None], size[rows, cols, 1][:, None]
        e_s[rows, cols] = 0.5 * (length * c_abs + width * s_abs)
        e_d[rows, cols] = 0.5 * (length * s_abs + width * c_abs)
        v_s[rows, cols] = spd[rows, cols] * cos_r
    valid = valid & (np.abs(d).min(-1) < cfg.agent_lateral_range)
    return _Agents(
        valid, kind, follower, size, xy, yaw, speed, s, d, e_s, e_d, v_s, v_d0, rel_f, accel, drift
    )


def _predict_crossing(
    frame: RouteFrame,
    rows: np.ndarray,
    xy: FloatArray,
    yaw: FloatArray,
    speed: FloatArray,
    accel: FloatArray,
    s_now: FloatArray,
    d_now: FloatArray,
    seg_now: np.ndarray,
    rel_now: FloatArray,
    s_min: FloatArray,
    s_max: FloatArray,
    stride: int,
    cfg: ExpertConfig,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Route-frame ``s, d`` and heading relative to the route (not wrapped: its cosine and
    sine are what is used) ``(Q, Mt)`` of ``Q`` agents
    (scenario ``rows``, now at ``xy``, ``yaw``, ...; ``seg_now`` the route segment of
    ``s_now``, -1 if not known) moving at constant velocity (or their braking) along their
    heading, per prediction bin; ``s_min, s_max (B,)`` the search window per scenario."""
    taus = cfg.agent_bin_times()
    mt = taus.size
    c_yaw = yaw
    dist_q = travel(speed[:, None], accel[:, None], taus)[0]
    # (Q, Mt, 2), x and y each contiguous (a view of (2, Q, Mt)): faster to project.
    pos_q = np.empty((2, *dist_q.shape))
    pos_q[0] = xy[:, 0, None] + np.cos(yaw)[:, None] * dist_q
    pos_q[1] = xy[:, 1, None] + np.sin(yaw)[:, None] * dist_q
    pos_q = np.moveaxis(pos_q, 0, -1)
    # A fresh coarse search for every bin at once (used where the agent was far).
    fresh, fresh_seg = frame.nearest_segments(
        pos_q[:, 1:], s_min, s_max, stride=4 * stride, rows=rows, row_windows=True
    )
    # Every bin projected from its fresh seed at once (what the loop below takes where
    # the agent was far from the route the bin before); the loop then only tracks the
    # agents that were near. The segment of each answer is kept (-1: not known) for the
    # heading lookups.
    q_rows = rows[:, None]
    out_s, out_d = (np.empty((rows.size, mt)) for _ in range(2))
    seg = np.empty((rows.size, mt), dtype=np.int64)
    out_s[:, 1:], out_d[:, 1:], seg[:, 1:] = frame.project_segments(
        pos_q[:, 1:], fresh, 3, rows=q_rows, guess_segment=fresh_seg
    )
    out_s[:, 0], out_d[:, 0], seg[:, 0] = s_now, d_now, seg_now
    # Bin by bin, an agent that was near the route the bin before is tracked: projected
    # from the previous projection moved along the route's direction; one that was far
    # keeps the fresh projection. Solved for all bins at once: every tracked bin is
    # recomputed from its predecessor's current value, then again only the bins whose
    # predecessor changed, until none did (after pass k bins <= k are final, so this is
    # exactly the bin-by-bin result, in a few passes).
    fresh_s, fresh_d, fresh_seg = out_s[:, 1:].copy(), out_d[:, 1:].copy(), seg[:, 1:].copy()
    qq, kk = np.nonzero(np.abs(out_d[:, :-1]) <= cfg.follow_lateral)
    work = qq * mt + kk + 1  # flat (agent, bin) indices, bin >= 1
    flat_s, flat_d, flat_seg = out_s.reshape(-1), out_d.reshape(-1), seg.reshape(-1)
    flat_dist = dist_q.reshape(-1)
    while work.size:
        q, k = np.divmod(work, mt)
        near = np.abs(flat_d[work - 1]) <= cfg.follow_lateral
        new_s, new_d = fresh_s[q, k - 1], fresh_d[q, k - 1]
        new_seg = fresh_seg[q, k - 1]
        tn = np.flatnonzero(near)
        if tn.size:
            wn, qn, kn = work[tn], q[tn], k[tn]
            r_prev = rel_now[qn]
            later = np.flatnonzero(kn > 1)
            if later.size:  # (only its cosine is used: not wrapped)
                (yaw_prev,) = frame.sample_segments(
                    flat_s[wn[later] - 1], flat_seg[wn[later] - 1], ("yaw",), rows=rows[qn[later]]
                )
                r_prev[later] = c_yaw[qn[later]] - yaw_prev
            step = (flat_dist[wn] - flat_dist[wn - 1]) * np.cos(r_prev)
            new_s[tn], new_d[tn], new_seg[tn] = frame.project_segments(
                pos_q[qn, kn], flat_s[wn - 1] + step, 3, rows=rows[qn]
            )
        changed = (new_s != flat_s[work]) | (new_d != flat_d[work])
        flat_seg[work] = new_seg
        work = work[changed]
        flat_s[work], flat_d[work] = new_s[changed], new_d[changed]
        work = work[(work + 1) % mt != 0] + 1  # their successors
    out_r = np.empty_like(out_s)
    out_r[:, 0] = rel_now
    (yaw_r,) = frame.sample_segments(out_s[:, 1:], seg[:, 1:], ("yaw",), rows=q_rows)
    out_r[:, 1:] = c_yaw[:, None] - yaw_r
    return out_s, out_d, out_r


def travel(v0: FloatArray, accel: FloatArray, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Distance and speed after ``tau`` s from ``v0`` at constant ``accel`` (<= 0 brakes to
    a standstill and stays there); all arguments broadcast."""
    kernels = _kernels()
    v0, accel, tau = (np.asarray(x, dtype=np.float64) for x in (v0, accel, tau))
    if kernels is not None and tau.ndim == 1 and v0.shape == accel.shape and v0.shape[-1:] == (1,):
        # Movers (..., 1) at times (T,): compiled, the same values.
        dist, spd = np.empty(v0.shape[:-1] + tau.shape), np.empty(v0.shape[:-1] + tau.shape)
        kernels.travel_rows(
            np.ascontiguousarray(v0).reshape(-1), np.ascontiguousarray(accel).reshape(-1), tau,
            dist.reshape(-1, tau.size), spd.reshape(-1, tau.size),
        )  # fmt: skip
        return dist, spd
    a = np.minimum(accel, 0.0)
    t_stop = np.where(a < 0.0, v0 / np.where(a < 0.0, -a, 1.0), np.inf)
    t = np.minimum(tau, t_stop)
    return v0 * t + 0.5 * a * t * t, np.maximum(v0 + a * t, 0.0)


def _braking_from_history(
    inputs: PlannerInput, valid: np.ndarray, speed: FloatArray, cfg: ExpertConfig
) -> FloatArray:
    """``(B, A)`` deceleration (<= 0, m/s^2) of vehicles and cyclists that are braking: the
    speed now against the speed ``brake_window`` s ago from the position history; 0 when the
    history is missing, for other kinds, or below ``brake_min`` (noise)."""
    hist = np.asarray(inputs.agent_history_xy, dtype=np.float64)
    hval = np.asarray(inputs.agent_history_valid, dtype=bool)
    b, a = valid.shape
    h = hist.shape[2] if hist.ndim == 4 else 0
    k = round(cfg.brake_window / DT)
    if h < k + 2 or a == 0:
        return np.zeros((b, a))
    i1, i0 = h - 1 - k, h - 2 - k  # a 0.1 s step around the time brake_window ago
    ok = valid & hval[..., i1] & hval[..., i0]
    step = np.where(ok[..., None], hist[..., i1, :] - hist[..., i0, :], 0.0)
    v_then = np.sqrt(np.sum(step * step, -1)) / DT
    acc = (speed - v_then) / cfg.brake_window
    vehicle_like = ~np.isin(np.asarray(inputs.agent_kind), (AGENT_PEDESTRIAN, AGENT_STATIC))
    acc = np.where(ok & vehicle_like & np.isfinite(acc), acc, 0.0)
    acc = np.where(acc < -cfg.brake_min, np.maximum(acc, -cfg.brake_max), 0.0)
    return acc


@dataclass(frozen=True)
class _Obstacles:
    """IDM obstacles ``(B, P, J, Mt)`` in ``sigma`` (see ``plan_idm_profile``)."""

    s: FloatArray
    ahead: FloatArray
    v: FloatArray
    on: np.ndarray
    stop_light: np.ndarray  # (B,)
    stop_crosswalk: np.ndarray  # (B,)
    yielding: np.ndarray  # (B, P)
    yield_agent: np.ndarray  # (B, P), -1 = none


def _build_obstacles(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    paths: _Paths,
    ag: _Agents,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> _Obstacles:
    b = s0.shape[0]
    p_count = paths.d.shape[1]
    taus = cfg.agent_bin_times()
    mt = taus.size
    idm = cfg.idm
    v0 = np.maximum(inputs.ego[:, EGO_V], 0.0)
    half_w = 0.5 * vehicle.width
    front = vehicle.front_offset
    sigma_max = cfg.path_ds * (cfg.path_samples - 1)
    v_cap0 = np.maximum(frame.sample(s0, "speed_limit"), 1.0)
    priority = _signal_priority(inputs, s0 + front, v0, cfg)  # (B,)

    yielding = np.zeros((b, p_count), dtype=bool)
    yield_agent = np.full((b, p_count), -1)
    a = ag.valid.shape[1]
    # Only agents that come within reach of some path's corridor can be obstacles: a flat
    # list of them (row, agent) instead of every (scenario, agent) pair.
    half = half_w + cfg.corridor_margin
    qb = qa = np.zeros(0, dtype=np.int64)
    if a:
        d_lo = paths.d.min(axis=(1, 2))[:, None, None] - half
        d_hi = paths.d.max(axis=(1, 2))[:, None, None] + half
        e_max = np.maximum(ag.e_d[..., :-1], ag.e_d[..., 1:])
        lo = np.minimum(ag.d[..., :-1], ag.d[..., 1:]) - e_max
        hi = np.maximum(ag.d[..., :-1], ag.d[..., 1:]) + e_max
        reach = ((lo < d_hi) & (hi > d_lo)).any(-1)
        qb, qa = np.nonzero(ag.valid & reach)
    nq = qb.size

    def _pairs(qb: np.ndarray, qa: np.ndarray, follow: bool) -> tuple[FloatArray, ...]:
        """Obstacles ``(Q, P, Mt)`` (s, ahead, v, on) of the agents ``(qb, qa)`` (all
        followers or none) on every path, whether they make a path yield ``(Q, P)`` and where
        its zone begins."""
        m = cfg.path_samples
        s_q, d_q = ag.s[qb, qa], ag.d[qb, qa]  # (Q, Mt)
        es_q, ed_q = ag.e_s[qb, qa], ag.e_d[qb, qa]
        s0q = s0[qb][:, None]  # (Q, 1)
        sig = np.clip(s_q - s0q, 0.0, sigma_max)
        u = sig / cfg.path_ds
        i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
        frac = (u - i)[:, None]
        idx = ((qb[:, None] * p_count + np.arange(p_count)) * m)[..., None] + i[:, None]
        flat_d = paths.d.reshape(-1)
        lo_d = flat_d[idx]
        d_p = lo_d + frac * (flat_d[idx + 1] - lo_d)  # (Q, P, Mt)
        rel_d = d_q[:, None] - d_p
        e_d = ed_q[:, None]  # (Q, 1, Mt)
        shape = (len(qb), p_count, mt)
        if follow:
            # (a) followers: leaders while in the corridor, seen `anticipation` s early.
            inside = np.abs(rel_d) < e_d + half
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
        # (d) crossing / oncoming agents: where (and when) their box, moving linearly between
        # bins, is inside the corridor: the part of each bin interval with |rel_d| < L.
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
        else:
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
        # Only agents that enter the corridor ahead of the bus front count (one catching up
        # from behind or merging into the bus's side is not a reason to stop). A zone that
        # then reaches back alongside the bus (an oncoming agent in the corridor) starts right
        # in front of it: the path is blocked.
        s_front = (s0 + front)[qb][:, None]  # (Q, 1)
        has &= s_entry - e_entry > s_front
        s_lo = np.maximum(s_lo, s_front + cfg.yield_stop_buffer + 0.5)
        # Right of way: with a green (or a yellow the bus goes through) at this junction,
        # vehicles crossing from the sides are expected to wait at their red; only those
        # about to enter within cross_commit_time count. Oncoming traffic (an unprotected
        # left) and pedestrians always count.
        ego_yaw = np.asarray(inputs.ego, dtype=np.float64)[qb, EGO_YAW]
        rel_ego = np.abs(wrap_angle(ag.yaw[qb, qa] - ego_yaw - np.pi))  # (Q,)
        oncoming = rel_ego < cfg.oncoming_heading
        vehicle_like = ag.kind[qb, qa] != AGENT_PEDESTRIAN
        cross_ok = ((vehicle_like & ~oncoming) & priority[qb])[:, None]
        has &= ~cross_ok | (t_in <= cfg.cross_commit_time)
        d_arrive = s_lo - s0q - front
        d_clear = s_hi - s0q + vehicle.rear_overhang
        # Earliest arrival along each path under its speed envelope (curves included), for
        # the scenarios with a crossing agent only.
        rows_u, q_u = np.unique(qb, return_inverse=True)
        t_fast = fastest_arrival_times(
            v0[rows_u, None], idm.a_max, paths.envelope[rows_u], cfg.path_ds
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
        yld = has & ~go_first & ~gone & (d_arrive > 0.0)  # (Q, P)
        stop_pt = s_lo - s0q - cfg.yield_stop_buffer - front  # rear-axle sigma
        y_s = (stop_pt + front + idm.min_gap)[..., None]
        y_ahead = (stop_pt + 1.0)[..., None]
        y_on = yld[..., None] & (taus < (t_out + cfg.yield_gap_after)[..., None])
        y_s, y_ahead = np.broadcast_to(y_s, shape), np.broadcast_to(y_ahead, shape)
        y_on = y_on & np.isfinite(y_s) & np.isfinite(y_ahead)
        return y_s, y_ahead, np.zeros(shape), y_on, yld, s_lo

    if nq:
        # Followers and crossing agents apart (each needs only its own half of the work).
        fol_q = ag.follower[qb, qa]
        shape = (nq, p_count, mt)
        ag_s, ag_ahead, ag_v = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        ag_on = np.zeros(shape, dtype=bool)
        yld = np.zeros((nq, p_count), dtype=bool)
        s_lo = np.zeros((nq, p_count))
        for follow in (True, False):
            sel = np.flatnonzero(fol_q == follow)
            if sel.size:
                out = _pairs(qb[sel], qa[sel], follow)
                for arr, val in zip((ag_s, ag_ahead, ag_v, ag_on, yld, s_lo), out, strict=True):
                    arr[sel] = val
        np.logical_or.at(yielding, qb, yld)
        if yielding.any():  # the agent with the nearest zone (the first on a tie)
            near = np.where(yld, s_lo, np.inf)
            best = np.full((b, p_count), np.inf)
            np.minimum.at(best, qb, near)
            for pp in range(p_count):
                hit = np.flatnonzero(yld[:, pp] & (near[:, pp] == best[qb, pp]))
                rows_hit, first_hit = np.unique(qb[hit], return_index=True)
                yield_agent[rows_hit, pp] = qa[hit[first_hit]]

    # Obstacles that do not move: stop lines and crosswalks, (B, S) each.
    st_s, st_ahead, st_on = [], [], []

    # (b) lights.
    stop_s = np.asarray(inputs.stop_s, dtype=np.float64).reshape(b, -1)
    stop_state = np.asarray(inputs.stop_state).reshape(b, -1)
    k = stop_s.shape[1]
    stop_light = np.zeros(b, dtype=bool)
    if k:
        ok = np.isfinite(stop_s)
        line = np.where(ok, stop_s - s0[:, None], 1e6)
        dist = line - front - cfg.stop_line_buffer
        stop = ok & stop_decision(dist, v0[:, None], stop_state, cfg.yellow_decel, cfg.red_decel)
        stop_light = stop.any(-1)
        st_s.append(line - cfg.stop_line_buffer + idm.min_gap)
        st_ahead.append(line + 1.0 - front)
        st_on.append(stop)

    # (c) crosswalks with a pedestrian on them or walking toward the corridor.
    cw = np.asarray(inputs.crosswalk_s, dtype=np.float64).reshape(b, -1, 2)
    c = cw.shape[1]
    stop_cw = np.zeros(b, dtype=bool)
    if c:
        ok = np.all(np.isfinite(cw), -1)
        enter = np.where(ok, np.minimum(cw[..., 0], cw[..., 1]), 1e6)
        exit_ = np.where(ok, np.maximum(cw[..., 0], cw[..., 1]), 1e6)
        dist = enter - s0[:, None] - front - cfg.crosswalk_buffer
        can_stop = (dist > -0.5) & (
            v0[:, None] ** 2 <= 2.0 * cfg.crosswalk_decel * np.maximum(dist + 1.0, 1e-3)
        )
        if a:
            vru = ag.valid & np.isin(ag.kind, (AGENT_PEDESTRIAN, AGENT_BICYCLE))
            s_a, d_a = ag.s[..., 0], ag.d[..., 0]
            corr = half_w + max(abs(o) for o in cfg.lateral_offsets) + cfg.corridor_margin
            left, right = frame.sample_fields(s_a, ("left_clearance", "right_clearance"))
            on_road = (d_a < left + 0.3) & (d_a > -right - 0.3)
            in_band = np.abs(d_a) < corr + cfg.crosswalk_lateral
            moving = ag.speed >= cfg.static_speed
            toward = moving & (d_a * ag.v_d0 < 0.0)
            leaving = moving & (d_a * ag.v_d0 > 0.0) & (np.abs(d_a) > corr)
            t_reach = (np.abs(d_a) - corr) / np.maximum(np.abs(ag.v_d0), 1e-3)
            approaching = toward & (t_reach <= cfg.crosswalk_time)
            relevant = vru & ((on_road & in_band & ~leaving) | approaching)  # (B, A)
            in_s = (s_a[:, None, :] >= (enter - cfg.crosswalk_s_pad)[..., None]) & (
                s_a[:, None, :] <= (exit_ + cfg.crosswalk_s_pad)[..., None]
            )  # (B, C, A)
            occupied = (in_s & relevant[:, None, :]).any(-1)
        else:
            occupied = np.zeros((b, c), dtype=bool)
        stop = ok & occupied & can_stop
        stop_cw = stop.any(-1)
        line = enter - s0[:, None]
        st_s.append(line - cfg.crosswalk_buffer + idm.min_gap)
        st_ahead.append(line + 0.5 - front)
        st_on.append(stop)

    n_static = sum(x.shape[1] for x in st_s)
    if not a and not n_static:
        none = (b, p_count, 1, mt)
        return _Obstacles(
            np.zeros(none),
            np.zeros(none),
            np.zeros(none),
            np.zeros(none, dtype=bool),
            stop_light,
            stop_cw,
            yielding,
            yield_agent,
        )
    # Columns: the relevant agents of each row (in agent order; empty slots are off), then
    # the stop lines and crosswalks; the nearest ``max_leaders`` are handed to the IDM.
    if n_static:
        sv_s, sv_ahead, sv_on = (np.concatenate(x, 1) for x in (st_s, st_ahead, st_on))
        sv_on = sv_on & np.isfinite(sv_s) & np.isfinite(sv_ahead)
    else:
        sv_s = sv_ahead = np.zeros((b, 0))
        sv_on = np.zeros((b, 0), dtype=bool)
    slots = 0
    if nq:
        starts = np.searchsorted(qb, np.arange(b))
        slot = np.arange(nq) - starts[qb]
        slots = int(slot.max()) + 1
        pair = np.full((b, slots), -1)
        pair[qb, slot] = np.arange(nq)
        ag_key = np.where(ag_on, ag_s, np.inf).min(-1)  # (Q, P)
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
        (ag_s, ag_ahead, ag_v, ag_on)
        if nq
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
    if nq:
        pid = pair[np.arange(b)[:, None, None], np.minimum(order, slots - 1)]
        pid_row = np.where(
            pid >= 0, pid * p_count + np.arange(p_count)[:, None], len(tables[0]) - 1
        )
        row = np.where(is_ag, pid_row, row)
    o_s, o_ahead, o_v, o_on = (t[row] for t in tables)
    return _Obstacles(o_s, o_ahead, o_v, o_on, stop_light, stop_cw, yielding, yield_agent)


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


def _signal_priority(
    inputs: PlannerInput, s_front: FloatArray, v0: FloatArray, cfg: ExpertConfig
) -> np.ndarray:
    """``(B,)``: the bus has the right of way at the junction it is in or approaching: its
    front passed a signalled stop line less than ``priority_behind`` m ago (it entered and
    must clear the junction, whatever the light shows now), or the next stop line, within
    ``priority_ahead`` m, shows green or a yellow it does not stop for."""
    stop_s = np.asarray(inputs.stop_s, dtype=np.float64).reshape(len(s_front), -1)
    state = np.asarray(inputs.stop_state).reshape(stop_s.shape)
    if stop_s.shape[1] == 0:
        return np.zeros(len(s_front), dtype=bool)
    rel = np.where(np.isfinite(stop_s), stop_s - s_front[:, None], np.inf)
    rel = np.where(rel >= -cfg.priority_behind, rel, np.inf)
    k = np.argmin(rel, axis=1)
    rows = np.arange(len(s_front))
    near = np.isfinite(rel[rows, k]) & (rel[rows, k] <= cfg.priority_ahead)
    st = state[rows, k]
    dist = rel[rows, k] - cfg.stop_line_buffer
    going = ~stop_decision(dist, v0, st, cfg.yellow_decel, cfg.red_decel)
    signalled = st != LIGHT_UNKNOWN
    entered = signalled & (rel[rows, k] < 0.0)
    return near & (entered | (st == LIGHT_GREEN) | ((st == LIGHT_YELLOW) & going))


def _linear_positive(c: FloatArray, k: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The sub-interval ``[lo, hi]`` of ``f in [0, 1]`` where ``c + k f > 0`` (empty: lo >= hi)."""
    safe = np.where(np.abs(k) < 1e-12, 1.0, k)
    root = -c / safe
    flat = np.abs(k) < 1e-12
    lo = np.where(flat, np.where(c > 0, 0.0, 1.0), np.where(k > 0, np.clip(root, 0.0, 1.0), 0.0))
    hi = np.where(flat, np.where(c > 0, 1.0, 0.0), np.where(k > 0, 1.0, np.clip(root, 0.0, 1.0)))
    return lo, hi


def _agent_boxes_flat(
    frame: RouteFrame, ag: _Agents, qb: np.ndarray, qa: np.ndarray, times: FloatArray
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


def _score(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    paths: _Paths,
    ag: _Agents,
    prof_sigma: FloatArray,
    prof_v: FloatArray,
    prof_a: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, dict[str, FloatArray]]:
    """Scores ``(B, P, F)``: final score, multiplier, progress (m), fallback key, and each
    term by name."""
    b, p_count, f_count, _ = prof_sigma.shape
    ds = cfg.path_ds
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

    # Drivable area and offset feasibility along the traversed part of each path.
    flat = sig_h.reshape(b, p_count, -1)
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

    # Collisions and TTC against the nearest agents: a bounding-circle test on every pair,
    # the exact oriented-box test and the at-fault rules only on the few that pass it.
    a = ag.valid.shape[1]
    collision_mult = np.ones((b, p_count, f_count))
    first_hit = np.full((b, p_count, f_count), np.inf)
    ttc_ok = np.ones((b, p_count, f_count), dtype=bool)
    if a:
        collision_mult, first_hit, ttc_ok = _collisions(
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


def _collisions(
    frame: RouteFrame,
    s0: FloatArray,
    paths: _Paths,
    ag: _Agents,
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
    kc = sel.shape[1]
    nk = len(ks)
    t_s = ks * DT  # (Ks,)
    # Samples: contact at every scoring step, then the TTC projections (every
    # ``ttc_every``-th step, each ``tau`` ahead): step index and tau per sample.
    every = max(cfg.ttc_every, 1)
    sub = np.arange(every - 1, nk, every)
    taus = np.asarray(cfg.ttc_taus, dtype=np.float64)
    smp_k = np.concatenate([np.arange(nk), np.repeat(sub, len(taus))])
    smp_tau = np.concatenate([np.zeros(nk), np.tile(taus, len(sub))])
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
    # Broadphase: the agent's bounding circle against a circle around the ego's box at
    # every speed fraction of a sample (Qc, P, S), then per fraction, then the exact
    # test, on ever fewer pairs. The circle of a step: centred between the fractions'
    # rear axles plus the centre offset along a reference heading (the middle fraction's),
    # wide enough for the axles' spread, the fractions' headings' deviation from it
    # (|h_f - h_ref| <= |yaw_f - yaw_ref|) and the half diagonal; a TTC sample moves it by
    # tau * (mean speed) along the reference heading and widens it by tau * (the speeds'
    # spread + mean speed * heading deviation).
    r_a = np.hypot(ahalf[:, 0], ahalf[:, 1])  # (Qc,)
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
    # The pairs left, every fraction (T, F): first a circle around the rear axle wide
    # enough for the box (centre offset, half diagonal) and its TTC projection; then, on the
    # (sample, fraction) pairs left, a flat list: heading, box centre (at the step, for the
    # fault rules) and its projection (at the sample), the box-aligned test and the exact
    # one.
    reach_ego = abs(vehicle.center_offset) + float(np.hypot(ehalf[0], ehalf[1])) + 1e-6
    n_s = axy.shape[1]
    ax_f, ay_f = axy[..., 0].ravel(), axy[..., 1].ravel()  # (Qc * S,)
    ex0_f, ey0_f = ex0.reshape(-1), ey0.reshape(-1)
    kernels = _kernels()
    if kernels is not None:  # the two circle tests compiled: the same pairs, in order
        q0, p0, s0_, tt, fi, fk = kernels.collision_broadphase(
            np.ascontiguousarray(axy), *(np.ascontiguousarray(x) for x in (ccx, ccy, reach_c)),
            cb, r_a, smp_k, smp_tau, *(np.ascontiguousarray(x).reshape(-1) for x in (ev, ex0, ey0)),
            f_count, nk, reach_ego,
        )  # fmt: skip
        ev_f = ev.reshape(-1)[fk]
    else:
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
        ev_f = ev_t.reshape(-1)[t_flat]
    tau_t = smp_tau[s0_]
    qs0 = q0 * n_s + s0_
    ax_t, ay_t = ax_f[qs0], ay_f[qs0]
    r_t = r_a[q0]
    yaw_t = eyaw.reshape(-1)[fk]
    hx_f, hy_f = cos_sin(yaw_t)
    if kernels is not None:  # compiled, the same values
        cx_f, cy_f, ex_f, ey_f = (np.empty(fk.shape) for _ in range(4))
        near = np.empty(fk.shape, dtype=bool)
        kernels.box_broadphase(
            hx_f, hy_f, fk, tt, ex0_f, ey0_f, ev_f, tau_t, ax_t, ay_t, r_t,
            vehicle.center_offset, float(ehalf[0]), float(ehalf[1]), cx_f, cy_f, ex_f, ey_f, near,
        )  # fmt: skip
    else:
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
    tf = np.flatnonzero(near)  # into the flat pairs
    if tf.size:
        tt, fi = tt[tf], fi[tf]
        qi, pi, si = q0[tt], p0[tt], s0_[tt]
        qs = qs0[tt]
        hit = _obb_overlap_parts(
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


def _reduce(op: np.ufunc, x: FloatArray, index: range) -> FloatArray:
    """``op`` over axis 2 of ``x`` slice by slice (faster than a reduction over a short
    middle axis)."""
    out = x[:, :, index[0]]
    for i in index[1:]:
        out = op(out, x[:, :, i])
    return out


def _collision_candidates(
    s0: FloatArray,
    paths: _Paths,
    ag: _Agents,
    inputs: PlannerInput,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``K`` agents nearest to any path's corridor within the scoring horizon.

    Returns indices ``(B, K)`` and a validity mask ``(B, K)``.
    """
    b, a, mt = ag.s.shape
    p_count = paths.d.shape[1]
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
        m = cfg.path_samples
        sigma_max = cfg.path_ds * (m - 1)
        u = np.clip(s[qb, qa] - s0[qb][:, None], 0.0, sigma_max) / cfg.path_ds  # (Q, n)
        i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
        frac = (u - i)[:, None]
        idx = ((qb[:, None] * p_count + np.arange(p_count)) * m)[..., None] + i[:, None]
        flat_d = paths.d.reshape(-1)
        lo_d = flat_d[idx]
        d_p = lo_d + frac * (flat_d[idx + 1] - lo_d)  # (Q, P, n)
        rel_d = np.abs(d[qb, qa][:, None] - d_p).min(1)
        lat_gap = rel_d - e_d[qb, qa] - 0.5 * vehicle.width
        cost[qb, qa] = (np.maximum(lat_gap, 0.0) + lon_gap[qb, qa]).min(-1)
    k = min(cfg.max_collision_agents, a)
    order = np.argsort(cost, axis=1, kind="stable")[:, :k]
    ok = np.take_along_axis(cost, order, 1) <= cfg.collision_broadphase
    return order, ok


# ----------------------------------------------------------------------------------------
# The planner
# ----------------------------------------------------------------------------------------


def plan_expert(inputs: PlannerInput, config: ExpertConfig | None = None) -> ExpertPlan:
    """Plan all ``B`` scenarios of ``inputs``; see the module docstring for the method."""
    cfg = config or ExpertConfig()
    vehicle = inputs.vehicle
    ego = np.asarray(inputs.ego, dtype=np.float64)
    ego = np.where(np.isfinite(ego), ego, 0.0)
    b = ego.shape[0]
    frame = _route_frame(inputs, ego)
    s0, d0 = frame.project_ego(ego)
    paths = _build_paths(frame, ego, s0, d0, vehicle, cfg, True)
    ag = _agents_in_frame(inputs, frame, s0, cfg)
    obs = _build_obstacles(inputs, frame, s0, paths, ag, vehicle, cfg)

    p_count = len(cfg.lateral_offsets)
    fr = np.asarray(cfg.speed_fractions, dtype=np.float64)
    f_count = len(fr)
    v0 = np.maximum(ego[:, EGO_V], 0.0)
    a0 = np.clip(ego[:, EGO_A], -vehicle.max_decel, vehicle.max_accel)
    shape = (b, p_count, f_count)
    # The proposals are simulated only over the scoring horizon; the chosen one (below)
    # is then continued to the full 8 s (IDM is causal: the same as simulating all 8 s).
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
        f_count += 1
    score, mult, progress, fallback, terms = _score(
        inputs, frame, s0, paths, ag, sig_all, v_all, a_all, vehicle, cfg
    )
    flat_score = score.reshape(b, -1)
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

    rows = np.arange(b)
    p_idx = best // f_count
    f_idx = best % f_count
    n_idm = len(cfg.speed_fractions)
    is_idm = f_idx < n_idm
    sig = np.empty((b, TRAJECTORY_STEPS + 1))
    spd, acc = np.empty_like(sig), np.empty_like(sig)
    if is_idm.any():
        sel = np.flatnonzero(is_idm)
        rest = run.subset((sel * p_count + p_idx[sel]) * n_idm + f_idx[sel])
        rest.advance(TRAJECTORY_STEPS - n_h)
        full = rest.profile()
        sig[sel], spd[sel], acc[sel] = full.sigma, full.v, full.a
    if stop is not None and not is_idm.all():
        sel = np.flatnonzero(~is_idm)
        sig[sel] = stop.sigma[sel, p_idx[sel], 0]
        spd[sel] = stop.v[sel, p_idx[sel], 0]
        acc[sel] = stop.a[sel, p_idx[sel], 0]
    px, py, pyaw = uniform_interp_many(
        (paths.x[rows, p_idx], paths.y[rows, p_idx], paths.yaw[rows, p_idx]),
        cfg.path_ds,
        sig[:, 1:],
    )
    poses = np.stack([px, py, wrap_angle(pyaw)], -1)
    return ExpertPlan(
        poses=poses,
        speed=spd,
        accel=acc,
        chosen=best,
        offset=np.asarray(cfg.lateral_offsets, dtype=np.float64)[p_idx],
        fraction=fr[f_idx],
        scores=flat_score,
        multiplier=mult.reshape(b, -1),
        progress=progress.reshape(b, -1),
        terms={k: np.broadcast_to(v, score.shape).reshape(b, -1) for k, v in terms.items()},
        s0=s0,
        d0=d0,
        stop_light=obs.stop_light,
        stop_crosswalk=obs.stop_crosswalk,
        yielding=obs.yielding,
        yield_agent=obs.yield_agent,
    )


_ROUTE_FIELDS = (
    "ref_xy",
    "ref_yaw",
    "ref_s",
    "ref_speed_limit",
    "ref_left_clearance",
    "ref_right_clearance",
    "ref_valid",
    "ref_guardrail_left",
    "ref_guardrail_right",
)
# The route reference of a batch does not change during a rollout: its cleaned frame (and
# the frame's lookup tables, built on first use) is kept for the next call. An entry is
# used only when every route array equals the one it was built from (a copy is kept, so
# arrays changed in place are noticed); a few entries, most recent last.
_FRAME_CACHE: list[tuple[tuple[np.ndarray, ...], RouteFrame]] = []
_FRAME_CACHE_SIZE = 2


def _route_frame(inputs: PlannerInput, ego: FloatArray) -> RouteFrame:
    """``RouteFrame`` of ``inputs``' route reference, from the cache when it is the same."""
    arrays = tuple(np.asarray(getattr(inputs, name)) for name in _ROUTE_FIELDS)
    for i, (key, frame) in enumerate(_FRAME_CACHE):
        if all(
            a.shape == k.shape and a.dtype == k.dtype and np.array_equal(a, k)
            for a, k in zip(arrays, key, strict=True)
        ):
            if i != len(_FRAME_CACHE) - 1:
                _FRAME_CACHE.append(_FRAME_CACHE.pop(i))
            return frame
    frame = RouteFrame.from_input(inputs, ego)
    if not frame.fallback.any():  # fallback rows depend on the ego's pose: not kept
        _FRAME_CACHE.append((tuple(np.array(a, copy=True) for a in arrays), frame))
        del _FRAME_CACHE[:-_FRAME_CACHE_SIZE]
    return frame


class ExpertPlanner(Planner):
    """The "human driver": PDM-Closed style proposals and scoring, adapted to a 12 m bus."""

    name = "expert"
    may_see_future = False

    def __init__(self, config: ExpertConfig | None = None) -> None:
        super().__init__()
        self.config = config or ExpertConfig()

    def plan(self, inputs: PlannerInput) -> ExpertPlan:
        """The full decision (poses, chosen proposal, scores) for ``inputs``."""
        return plan_expert(inputs, self.config)

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        return plan_expert(inputs, self.config).poses
