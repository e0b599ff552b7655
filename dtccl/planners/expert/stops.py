"""Stage 3 (b) and (c), the obstacles that do not move: a stop at the line for red lights
(and yellow ones with room to stop), a stop before a crosswalk with a pedestrian (or
cyclist) on it near the bus corridor or walking toward it; and the bus's right of way at
the junction it is in or approaching (for the crossing agents, ``obstacles``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.planners.expert.agents import Agents
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.helpers import stop_decision
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import VehicleParams
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_UNKNOWN, LIGHT_YELLOW
from dtccl.world.scenes.types import AGENT_BICYCLE, AGENT_PEDESTRIAN


@dataclass(frozen=True)
class Stops:
    """Standing IDM obstacles ``(B, S)`` in ``sigma`` (the same on every path), one column per
    stop line or crosswalk: obstacle ``s``, ``ahead`` and whether it is ``on``; ``active
    (B,)``: some stop of this kind is on."""

    s: FloatArray
    ahead: FloatArray
    on: np.ndarray
    active: np.ndarray


def light_stops(
    inputs: PlannerInput, s0: FloatArray, v0: FloatArray, vehicle: VehicleParams, cfg: ExpertConfig
) -> Stops | None:
    """(b) A stop at each stop line whose light the bus stops for; None without stop lines."""
    b = s0.shape[0]
    stop_s = np.asarray(inputs.stop_s, dtype=np.float64).reshape(b, -1)
    stop_state = np.asarray(inputs.stop_state).reshape(b, -1)
    if not stop_s.shape[1]:
        return None
    front = vehicle.front_offset
    ok = np.isfinite(stop_s)
    line = np.where(ok, stop_s - s0[:, None], 1e6)
    dist = line - front - cfg.stop_line_buffer
    stop = ok & stop_decision(dist, v0[:, None], stop_state, cfg.yellow_decel, cfg.red_decel)
    return Stops(
        s=line - cfg.stop_line_buffer + cfg.idm.min_gap,
        ahead=line + 1.0 - front,
        on=stop,
        active=stop.any(-1),
    )


def crosswalk_stops(
    inputs: PlannerInput,
    frame: RouteFrame,
    s0: FloatArray,
    v0: FloatArray,
    ag: Agents,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> Stops | None:
    """(c) A stop before each crosswalk with a pedestrian (or cyclist) on it or walking toward
    the corridor, where the bus can still stop; None without crosswalks."""
    b = s0.shape[0]
    cw = np.asarray(inputs.crosswalk_s, dtype=np.float64).reshape(b, -1, 2)
    c = cw.shape[1]
    if not c:
        return None
    front = vehicle.front_offset
    ok = np.all(np.isfinite(cw), -1)
    enter = np.where(ok, np.minimum(cw[..., 0], cw[..., 1]), 1e6)
    exit_ = np.where(ok, np.maximum(cw[..., 0], cw[..., 1]), 1e6)
    dist = enter - s0[:, None] - front - cfg.crosswalk_buffer
    can_stop = (dist > -0.5) & (
        v0[:, None] ** 2 <= 2.0 * cfg.crosswalk_decel * np.maximum(dist + 1.0, 1e-3)
    )
    if ag.valid.shape[1]:
        occupied = _crosswalks_occupied(frame, ag, enter, exit_, vehicle, cfg)
    else:
        occupied = np.zeros((b, c), dtype=bool)
    stop = ok & occupied & can_stop
    line = enter - s0[:, None]
    return Stops(
        s=line - cfg.crosswalk_buffer + cfg.idm.min_gap,
        ahead=line + 0.5 - front,
        on=stop,
        active=stop.any(-1),
    )


def _crosswalks_occupied(
    frame: RouteFrame,
    ag: Agents,
    enter: FloatArray,
    exit_: FloatArray,
    vehicle: VehicleParams,
    cfg: ExpertConfig,
) -> np.ndarray:
    """``(B, C)``: a pedestrian or cyclist is on the crosswalk ``[enter, exit_]`` (route arc
    lengths ``(B, C)``) near the bus corridor, or walking toward it."""
    vru = ag.valid & np.isin(ag.kind, (AGENT_PEDESTRIAN, AGENT_BICYCLE))
    s_a, d_a = ag.s[..., 0], ag.d[..., 0]
    corr = 0.5 * vehicle.width + max(abs(o) for o in cfg.lateral_offsets) + cfg.corridor_margin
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
    return (in_s & relevant[:, None, :]).any(-1)


def signal_priority(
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
