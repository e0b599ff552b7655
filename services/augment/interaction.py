"""Which agents matter to the bus: interactive, lead and priority agents.

- **Interactive** (the paper's rule): an agent whose future boxes, over
  ``horizon_s``, overlap the bus's trajectory, i.e. the footprints it sweeps along its
  paths widened by ``margin``. The overlap is spatial, not time-synchronous: an agent that
  crosses the bus's path a second after the bus passed still shapes the decision. Agents'
  futures are the constant-velocity prediction *and* their logged track (in the cloud the
  log is known: an agent that really came near the bus is never called background); the
  bus's paths are the human's plan, what the bus really drove and its route ahead at its
  speed (at least ``route_speed``: a bus waiting to turn still has a route to turn into).
  Each box is stretched along its heading by its travel over a sample, so the samples
  leave no gaps. Followers
  (wholly behind the rear bumper, heading the bus's way) are not interactive: they sweep
  the road the bus leaves, but the bus's decision does not depend on them.
- **Lead**: the nearest agent ahead in the bus's lane, moving along the route (heading
  within ``lead_heading`` of it) or standing, within ``lead_range`` m of the front bumper
  (pedestrians are not leads; they cross).
- **Priority**: agents the expert yields to (``ExpertPlan.yield_agent`` on any of its
  paths: oncoming traffic of a left turn, cross traffic, a jaywalker) and interactive
  pedestrians and cyclists (the road's most vulnerable users have priority).

Positives may drop only agents that are none of these; negatives drop exactly these.
Batched over ``B`` scenes; pure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray, box_corners, boxes_overlap
from dtccl.planners.expert import ExpertPlan
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import footprint_center
from dtccl.world.scenes.types import AGENT_BICYCLE, AGENT_PEDESTRIAN, AGENT_STATIC
from services.augment.safety_check import AgentFutures


@dataclass(frozen=True)
class InteractionConfig:
    """How far ahead and how wide "interacting with the bus" reaches (m, s, rad)."""

    horizon_s: float = 4.0
    sample_s: float = 0.5
    margin: float = 1.0  # m the bus corridor is widened on each side and at both ends
    lead_range: float = 60.0  # m from the front bumper to the lead's rear
    lead_heading: float = np.pi / 4
    lead_lateral_margin: float = 0.5  # m beyond half the two widths, laterally
    standing_speed: float = 0.5  # m/s: slower than this, heading does not matter
    route_speed: float = 5.0  # m/s: the least speed the route path is swept at
    dt: float = 0.1

    def __post_init__(self) -> None:
        for name in ("horizon_s", "sample_s", "lead_range", "lead_heading", "dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"InteractionConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("margin", "lead_lateral_margin", "standing_speed", "route_speed"):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"InteractionConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        if self.sample_s > self.horizon_s:
            raise ValueError("InteractionConfig.sample_s must not exceed horizon_s")

    @property
    def every(self) -> int:
        return max(1, round(self.sample_s / self.dt))

    @property
    def steps(self) -> int:
        return max(1, round(self.horizon_s / self.dt))


@dataclass(frozen=True)
class SceneRoles:
    """Per scene ``(B, A)`` masks over the batch's agents, and the lead.

    ``interactive``, ``priority`` ``(B, A)`` bool; ``lead (B,)`` agent index (-1: none),
    ``lead_gap (B,)`` m from the bus's front bumper to the lead's rear (inf: none).
    ``keep`` = interactive | priority | lead: what a positive must never drop.
    """

    interactive: np.ndarray
    priority: np.ndarray
    lead: np.ndarray
    lead_gap: FloatArray

    @property
    def keep(self) -> np.ndarray:
        keep = self.interactive | self.priority
        rows = np.flatnonzero(self.lead >= 0)
        keep[rows, self.lead[rows]] = True
        return keep


def scene_roles(
    inputs: PlannerInput,
    futures: AgentFutures,
    ego_paths: FloatArray,
    config: InteractionConfig,
    frame: RouteFrame,
    expert: ExpertPlan | None = None,
) -> SceneRoles:
    """Roles of the agents of ``B`` scenes.

    ``futures``: the logged agent tracks from now (at least ``config.steps + 1`` frames);
    ``ego_paths (B, M, K, 3)`` (``K >= config.steps``): the bus's candidate paths from the
    ego now (the human's plan, the logged drive, ``route_path``); ``frame``: the route
    frame of ``inputs``;
    ``expert``: the expert's decision on ``inputs`` (its yields mark priority agents).
    """
    valid_now = np.asarray(inputs.agent_valid, dtype=bool)
    interactive = _interactive(inputs, futures, ego_paths, config) & valid_now
    interactive &= ~_following(inputs)
    lead, gap = find_lead(inputs, frame, config)
    kind = np.asarray(inputs.agent_kind)
    priority = interactive & np.isin(kind, (AGENT_PEDESTRIAN, AGENT_BICYCLE))
    if expert is not None:
        yielding = np.asarray(expert.yielding, dtype=bool)
        agents = np.asarray(expert.yield_agent)
        rows, paths = np.nonzero(yielding & (agents >= 0))
        priority[rows, agents[rows, paths]] = True
    priority &= valid_now
    return SceneRoles(interactive=interactive, priority=priority, lead=lead, lead_gap=gap)


def _following(inputs: PlannerInput) -> np.ndarray:
    """``(B, A)``: agents wholly behind the rear bumper heading the bus's way. They sweep
    the road the bus leaves, which the spatial test counts as an overlap, but nothing the
    bus decides depends on them (the checker ignores them for the same reason)."""
    ego = np.asarray(inputs.ego, dtype=np.float64)
    xy = np.asarray(inputs.agent_xy, dtype=np.float64)
    size = np.asarray(inputs.agent_size, dtype=np.float64)
    yaw = np.asarray(inputs.agent_yaw, dtype=np.float64)
    corners = box_corners(xy[..., 0], xy[..., 1], yaw, size[..., 0], size[..., 1])
    c, s = np.cos(ego[:, 2]), np.sin(ego[:, 2])
    lon = (corners[..., 0] - ego[:, None, None, 0]) * c[:, None, None] + (
        corners[..., 1] - ego[:, None, None, 1]
    ) * s[:, None, None]
    behind = np.all(lon < -inputs.vehicle.rear_overhang, axis=-1)
    same_way = np.cos(yaw - ego[:, 2:3]) > 0.0
    return behind & same_way & np.all(np.isfinite(xy), -1)


def _predicted(inputs: PlannerInput, steps: int, every: int, dt: float) -> tuple[FloatArray, ...]:
    """Constant-velocity boxes ``x, y, yaw (B, A, J)`` at samples ``0, every, ...`` up to
    ``steps`` (static objects stand)."""
    t = dt * np.arange(0, steps + 1, every)
    speed = np.nan_to_num(np.asarray(inputs.agent_speed, dtype=np.float64))
    speed = np.where(np.asarray(inputs.agent_kind) == AGENT_STATIC, 0.0, speed)
    yaw = np.asarray(inputs.agent_yaw, dtype=np.float64)
    xy = np.asarray(inputs.agent_xy, dtype=np.float64)
    x = xy[..., 0, None] + (speed * np.cos(yaw))[..., None] * t
    y = xy[..., 1, None] + (speed * np.sin(yaw))[..., None] * t
    return x, y, np.repeat(yaw[..., None], len(t), -1), speed


def _interactive(
    inputs: PlannerInput, futures: AgentFutures, ego_paths: FloatArray, config: InteractionConfig
) -> np.ndarray:
    b, a = np.shape(inputs.agent_valid)
    out = np.zeros((b, a), dtype=bool)
    if a == 0:
        return out
    k, every, dt = config.steps, config.every, config.dt
    vehicle = inputs.vehicle
    # Agent boxes: the CV prediction and the logged track at the same samples.
    px, py, pyaw, speed = _predicted(inputs, k, every, dt)
    idx = np.arange(0, k + 1, every)
    lx, ly = futures.xy[:, :, idx, 0], futures.xy[:, :, idx, 1]
    lvalid = np.asarray(futures.valid[:, :, idx], dtype=bool) & np.isfinite(lx + ly)
    ax = np.concatenate([px, np.where(lvalid, lx, 1e9)], -1)  # (B, A, 2J)
    ay = np.concatenate([py, np.where(lvalid, ly, 1e9)], -1)
    ayaw = np.concatenate([pyaw, np.where(lvalid, futures.yaw[:, :, idx], 0.0)], -1)
    size = np.asarray(inputs.agent_size, dtype=np.float64)
    length = size[..., 0] + np.abs(speed) * every * dt  # (B, A): + the travel over a sample
    width = size[..., 1]
    # The bus: footprints along each path at the same samples, widened by the margin.
    ego = np.asarray(inputs.ego, dtype=np.float64)
    paths = np.concatenate(
        [np.repeat(ego[:, None, None, :3], ego_paths.shape[1], 1), ego_paths[:, :, :k, :3]], 2
    )[:, :, idx]  # (B, M, J, 3)
    paths = paths.reshape(b, -1, 3)
    finite = np.all(np.isfinite(paths), -1)
    centre, yaw = footprint_center(np.where(finite[..., None], paths, 0.0), vehicle)
    e_len = vehicle.length + 2 * config.margin
    e_wid = vehicle.width + 2 * config.margin
    # Broad phases: the bounding boxes of each agent's samples against those of the bus's
    # (most agents of a scene are far from the bus), then centre distances on the pairs
    # left, then the exact separating-axis test on the survivors.
    e_half = 0.5 * np.hypot(e_len, e_wid)
    a_half = 0.5 * np.hypot(length, width)  # (B, A)
    real = np.abs(ax) < 1e8
    lo_x = np.min(np.where(real, ax, np.inf), -1) - a_half
    hi_x = np.max(np.where(real, ax, -np.inf), -1) + a_half
    lo_y = np.min(np.where(real, ay, np.inf), -1) - a_half
    hi_y = np.max(np.where(real, ay, -np.inf), -1) + a_half
    ex = np.where(finite, centre[..., 0], np.nan)
    ey = np.where(finite, centre[..., 1], np.nan)
    e_lo_x, e_hi_x = np.nanmin(ex, 1) - e_half, np.nanmax(ex, 1) + e_half
    e_lo_y, e_hi_y = np.nanmin(ey, 1) - e_half, np.nanmax(ey, 1) + e_half
    close = (lo_x <= e_hi_x[:, None]) & (hi_x >= e_lo_x[:, None])
    close &= (lo_y <= e_hi_y[:, None]) & (hi_y >= e_lo_y[:, None])
    close &= np.asarray(inputs.agent_valid, dtype=bool)
    qb, qa = np.nonzero(close)
    if not qb.size:
        return out
    dx = ax[qb, qa][:, :, None] - centre[qb][:, None, :, 0]  # (Q, 2J, MJ)
    dy = ay[qb, qa][:, :, None] - centre[qb][:, None, :, 1]
    reach = e_half + a_half[qb, qa]
    near = (dx * dx + dy * dy < (reach**2)[:, None, None]) & finite[qb][:, None, :]
    q, js, es = np.nonzero(near)
    if not q.size:
        return out
    rows, cols = qb[q], qa[q]
    agent_box = box_corners(
        ax[rows, cols, js],
        ay[rows, cols, js],
        ayaw[rows, cols, js],
        length[rows, cols],
        width[rows, cols],
    )
    ego_box = box_corners(centre[rows, es, 0], centre[rows, es, 1], yaw[rows, es], e_len, e_wid)
    hit = boxes_overlap(agent_box, ego_box)
    out[rows[hit], cols[hit]] = True
    return out


def route_path(
    inputs: PlannerInput, frame: RouteFrame, steps: int, min_speed: float, dt: float
) -> FloatArray:
    """``(B, steps, 3)``: rear-axle poses along the route's centre line from the bus, at its
    speed but at least ``min_speed``. The third candidate path of the bus: where it is
    going even while it waits (a bus yielding at a left turn has a plan that stands still,
    but the oncoming car it waits for crosses its route)."""
    ego = np.asarray(inputs.ego, dtype=np.float64)
    s0, _ = frame.project_ego(ego)
    v = np.maximum(np.nan_to_num(ego[:, 3]), min_speed)
    s = s0[:, None] + v[:, None] * dt * np.arange(1, steps + 1)
    xy, yaw = frame.pose(s)
    return np.concatenate([xy, yaw[..., None]], -1)


def find_lead(
    inputs: PlannerInput, frame: RouteFrame, config: InteractionConfig
) -> tuple[np.ndarray, FloatArray]:
    """The lead ``(B,)`` (agent index, -1: none) and its gap ``(B,)`` (m, front bumper to
    its rear; inf: none), from the agents' places on the route now."""
    b, a = np.shape(inputs.agent_valid)
    lead = np.full(b, -1, dtype=np.int64)
    gap = np.full(b, np.inf)
    if a == 0:
        return lead, gap
    ego = np.asarray(inputs.ego, dtype=np.float64)
    vehicle = inputs.vehicle
    s_ego, d_ego = frame.project_ego(ego)
    xy = np.asarray(inputs.agent_xy, dtype=np.float64)
    valid = np.asarray(inputs.agent_valid, dtype=bool) & np.all(np.isfinite(xy), -1)
    xy = np.where(valid[..., None], xy, ego[:, None, :2])
    reach = config.lead_range + vehicle.length + 20.0
    guess = frame.nearest_s(xy, s_ego - vehicle.length, s_ego + reach, stride=2)
    s, d = frame.project(xy, guess)
    route_yaw = frame.pose(s)[1]
    size = np.asarray(inputs.agent_size, dtype=np.float64)
    kind = np.asarray(inputs.agent_kind)
    speed = np.abs(np.nan_to_num(np.asarray(inputs.agent_speed, dtype=np.float64)))
    heading_off = np.abs(np.angle(np.exp(1j * (np.asarray(inputs.agent_yaw) - route_yaw))))
    along = (heading_off < config.lead_heading) | (speed < config.standing_speed)
    along |= kind == AGENT_STATIC
    lateral = np.abs(d - d_ego[:, None]) < 0.5 * (vehicle.width + size[..., 1]) + (
        config.lead_lateral_margin
    )
    # The lead's rear ahead of the front bumper (a little overlap allowed: a car cutting in).
    ahead = (s - 0.5 * size[..., 0]) - (s_ego + vehicle.front_offset)[:, None]
    # The projection must be real: near the route, not a far point snapped onto it.
    on_route = np.abs(d) < 10.0
    ok = (
        valid
        & (kind != AGENT_PEDESTRIAN)
        & along
        & lateral
        & on_route
        & (ahead > -1.0)
        & (ahead <= config.lead_range)
    )
    cand = np.where(ok, ahead, np.inf)
    best = np.argmin(cand, axis=1)
    found = np.isfinite(cand[np.arange(b), best])
    lead[found] = best[found]
    gap[found] = cand[np.arange(b), best][found]
    return lead, gap


__all__ = ["InteractionConfig", "SceneRoles", "find_lead", "route_path", "scene_roles"]
