"""Signals in the templates: exact light onsets (cycle offsets), link states over time, the
simulator's IDM timing of cars at their stop lines, the connectors of a signal that cross the
route, and lane-graph paths through a connector."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from dtccl.generation.templates.context import SceneContext
from dtccl.generation.templates.route import route_pose
from dtccl.generation.traffic import LanePath, lane_path_from, lane_point, random_lane_walk
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.world.map.build import map_memo
from dtccl.world.map.types import LIGHT_RED, LIGHT_YELLOW, TrafficLightGroup

if TYPE_CHECKING:
    from dtccl.sim.agents import IDMParams


def _link_codes(group: TrafficLightGroup, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Start time in the cycle (s) and ``LIGHT_*`` state of link ``index``, per phase."""
    starts = np.concatenate([[0.0], np.cumsum(group.phase_durations)[:-1]])
    return starts, group.link_states(starts + group.offset + 1e-9, index)


def onset_offset(
    group: TrafficLightGroup, index: int, t_on: float, before: int, after: int
) -> float:
    """Cycle offset (s, as ``assemble`` applies it: state at time t is the program at
    ``t + offset``) at which link ``index`` turns from ``before`` to ``after`` exactly at
    scenario time ``t_on`` (the first such change in the program)."""
    starts, codes = _link_codes(group, index)
    for k in range(len(codes)):
        if codes[k] == after and codes[k - 1] == before:
            return float(starts[k] + 1e-4 + group.offset - t_on)
    raise ValueError(f"light group {group.id!r} link {index}: no change {before} -> {after}")


def link_states_at(
    group: TrafficLightGroup, index: int, offset: float, t: npt.ArrayLike
) -> np.ndarray:
    """States of link ``index`` at scenario times ``t`` under cycle offset ``offset``."""
    return group.link_states(np.asarray(t) + offset, index)


# IDM of the simulator's reactive agents, for timing cross traffic in the templates.
def _sim_idm() -> tuple[
    IDMParams, Callable[[FloatArray, FloatArray, FloatArray, FloatArray, IDMParams], FloatArray]
]:
    from dtccl.sim.agents import IDMParams, idm_accel

    return IDMParams(), idm_accel


def idm_arrival_times(
    d0: FloatArray,
    v0: float,
    v_des: float,
    line_states: np.ndarray,
    dt: float,
    target: float,
    upstream: Sequence[tuple[float, np.ndarray]] = (),
) -> FloatArray:
    """When a free IDM car (the simulator's reactive agents) whose front starts ``d0 (N,)`` m
    before its stop line at frame 0 brings its front ``target`` m past the line; the line's
    light per frame is ``line_states (T,)`` (red, or yellow with room, is a stop).
    ``upstream``: more stop lines on its way, ``(position relative to the line (m, < 0),
    states (T,))``. inf: never.
    """
    p, idm_accel = _sim_idm()
    pos = -np.asarray(d0, dtype=np.float64)  # front, relative to the line
    v = np.full(pos.shape, v0)
    arrive = np.full(pos.shape, np.inf)
    lines = [(0.0, line_states), *upstream]
    for f in range(len(line_states) - 1):
        gap = np.full(pos.shape, np.inf)
        for at, states in lines:
            to_line = at - pos
            state = states[f]
            must = (to_line > -0.5) & (state in (LIGHT_RED, LIGHT_YELLOW))
            if state == LIGHT_YELLOW:
                must &= to_line > v * v / (2.0 * p.comfort_decel * 1.5)
            gap = np.minimum(gap, np.where(must, np.maximum(to_line, 0.0), np.inf))
        a = idm_accel(v, np.full(v.shape, v_des), gap, v, p)
        v_new = np.maximum(v + a * dt, 0.0)
        pos = pos + 0.5 * (v + v_new) * dt
        v = v_new
        arrive = np.where(np.isinf(arrive) & (pos >= target), (f + 1) * dt, arrive)
    return arrive


@dataclass(frozen=True)
class SignalConflict:
    """A connector of the same signal whose path crosses the route's way through the
    junction: ``lane_id`` with link ``index``; the crossing point lies ``route_s`` along the
    route and ``lane_s`` along the connector; ``angle`` (rad) between the two headings."""

    lane_id: str
    index: int
    route_s: float
    lane_s: float
    angle: float


def signal_conflicts(ctx: SceneContext, lane_id: str, line_s: float) -> list[SignalConflict]:
    """Connectors of ``lane_id``'s light group that cross the route beyond its stop line at
    ``line_s`` (route arc length) at more than 30 degrees, not merging into its exit
    (memoised per map)."""
    return map_memo(
        ctx.road_map,
        f"signal_conflicts:{ctx.route.name}:{lane_id}:{line_s:.2f}",
        lambda: _compute_signal_conflicts(ctx, lane_id, line_s),
    )


def _compute_signal_conflicts(
    ctx: SceneContext, lane_id: str, line_s: float
) -> list[SignalConflict]:
    import shapely

    ref = ctx.reference
    ours = ctx.road_map.lane(lane_id)
    link = ours.traffic_light
    if link is None:
        return []
    sel = (ref.s >= line_s - 0.5) & (ref.s <= line_s + ours.length + 30.0)
    if sel.sum() < 2:
        return []
    route_line = shapely.LineString(ref.xy[sel])
    s_base = float(ref.s[sel][0])
    route_lanes = set(ctx.route.lane_ids)
    out = []
    for lid, lane in ctx.road_map.lanes.items():
        tl = lane.traffic_light
        if not lane.is_connector or tl is None or tl.group_id != link.group_id or lid == lane_id:
            continue
        if not lane.allows_bus or lane.turn == "uturn":
            continue
        line = shapely.LineString(lane.centerline)
        if any(x in route_lanes for x in lane.successors):
            # Merging into the route's exit: its approach runs beside the bus, so the expert
            # already reacts to a platoon there before the cue (the probe would not hold).
            continue
        hit = line.intersection(route_line)
        if hit.is_empty:
            continue
        pt = hit if hit.geom_type == "Point" else hit.centroid
        rs = s_base + float(route_line.project(pt))
        ls = float(line.project(pt))
        _, h_lane = lane_point(lane, ls)
        _, h_route = route_pose(ref, rs)
        angle = abs(float(wrap_angle(h_lane - h_route)))
        if np.radians(30.0) < angle < np.radians(160.0) and ls > 1.0:
            out.append(SignalConflict(lid, tl.index, rs, ls, angle))
    return out


def path_through(
    ctx: SceneContext,
    connector: str,
    back: float,
    rng: np.random.Generator,
    group_id: str | None = None,
) -> tuple[LanePath, float] | None:
    """A path through ``connector``: up to ``back`` m of its approach, the connector and
    ~150 m beyond; with the arc length of the connector's entry on the path. The approach
    goes back through road lanes and through straight connectors that are unsignalled or on
    light group ``group_id`` (whose states the template knows). None without an approach."""
    road_map = ctx.road_map

    def usable(lid: str) -> bool:
        lane = road_map.lanes[lid]
        if not lane.is_connector:
            return True
        tl = lane.traffic_light
        return lane.turn == "straight" and (tl is None or tl.group_id == group_id)

    preds = [p for p in road_map.lane(connector).predecessors if p in road_map.lanes]
    preds = [p for p in preds if not road_map.lanes[p].is_connector]
    if not preds:
        return None
    chain = [preds[0]]
    total = road_map.lanes[preds[0]].length
    while total < back:
        up = [p for p in road_map.lane(chain[0]).predecessors if p in road_map.lanes]
        up = [p for p in up if usable(p)]
        if not up or up[0] in chain:
            break
        chain.insert(0, up[0])
        total += road_map.lanes[up[0]].length
    if road_map.lanes[chain[0]].is_connector:
        chain = chain[1:]  # start on a road lane
    succ = [x for x in road_map.lane(connector).successors if x in road_map.lanes]
    after = random_lane_walk(road_map, succ[0], 150.0, rng, prefer="straight") if succ else []
    path = lane_path_from(road_map, [*chain, connector, *after])
    entry = next((s for s, lid in path.connector_entries if lid == connector), None)
    if entry is None:
        return None
    return path, float(entry)
