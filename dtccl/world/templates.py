"""Scenario templates: the nominal scene and the six hotspots, bound to places on a route.

Each template is a pure function ``(SceneContext, rng) -> Scene`` that places the bus, the
traffic and the pedestrians, and says which light states it needs. The generator then drives
the expert through the scene to record the log (``dtccl.world.generator``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dtccl.geometry import FloatArray, interpolate_polyline, polyline_lengths
from dtccl.vehicle import VehicleParams, footprint_corners
from dtccl.world.map_build import map_memo
from dtccl.world.map_types import LIGHT_GREEN, LIGHT_RED, Lane, RoadMap
from dtccl.world.route_types import (
    BUS_STOP_DEPARTURE,
    CUT_IN,
    DENSE_CROSSING,
    NOMINAL,
    RED_LIGHT,
    SLOW_LEAD_GUARDRAIL,
    UNPROTECTED_LEFT,
    BusRoute,
    RoutePlace,
    RouteReference,
)
from dtccl.world.traffic import (
    CAR_SIZE,
    CONE_SIZE,
    VAN_SIZE,
    AgentInit,
    LanePath,
    blend_paths,
    footprint_of,
    lane_path_from,
    lane_point,
    overlaps_any,
    random_lane_walk,
    scripted_walker,
    static_object,
    vehicle_on_lane,
)


@dataclass(frozen=True)
class SceneContext:
    road_map: RoadMap
    route: BusRoute
    reference: RouteReference  # the whole route
    place: RoutePlace | None
    vehicle: VehicleParams
    num_frames: int
    history_steps: int
    dt: float
    max_agents: int
    start_s: float | None = None  # nominal: where the bus starts (frame 0)


@dataclass
class LightWish:
    """Keep connector ``lane_id``'s light in ``states`` over frames ``[start, end)``."""

    lane_id: str
    states: tuple[int, ...]
    start: int
    end: int


@dataclass
class Scene:
    """The initial conditions of one scenario (frame 0 = 2 s before "now")."""

    ego_s: float  # route arc length of the rear axle at frame 0
    ego_speed: float
    agents: list[AgentInit]
    hold_frames: int = 0  # the bus stands still for these first frames (bus stop)
    light_wishes: list[LightWish] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# Route helpers


def route_lane_starts(reference: RouteReference) -> FloatArray:
    """Route arc length where each of ``reference.lane_ids`` starts ``(len(lane_ids),)``."""
    starts = np.full(len(reference.lane_ids), np.nan)
    for k in range(len(reference.lane_ids)):
        hit = np.nonzero(reference.lane_index == k)[0]
        if len(hit):
            starts[k] = reference.s[hit[0]]
    # Lanes too short to own a sample inherit the next lane's start.
    for k in range(len(starts) - 2, -1, -1):
        if np.isnan(starts[k]):
            starts[k] = starts[k + 1]
    return starts


def route_lane_at(reference: RouteReference, s: float) -> tuple[int, float]:
    """(index into ``reference.lane_ids``, offset into that lane) at route arc length ``s``."""
    i = int(np.clip(np.searchsorted(reference.s, s), 0, len(reference.s) - 1))
    k = int(reference.lane_index[i])
    return k, float(s - route_lane_starts(reference)[k])


def route_path(ctx: SceneContext, s: float, length: float = 300.0) -> LanePath:
    """The route itself as an agent path, starting at route arc length ``s``."""
    k, off = route_lane_at(ctx.reference, s)
    lanes = []
    total = -off
    for lid in ctx.route.lane_ids[k:]:
        lanes.append(lid)
        total += ctx.road_map.lane(lid).length
        if total > length:
            break
    return lane_path_from(ctx.road_map, lanes, start_s=max(off, 0.0))


def route_pose(reference: RouteReference, s: float) -> tuple[FloatArray, float]:
    xy, yaw = interpolate_polyline(reference.xy, reference.s - reference.s[0], s - reference.s[0])
    return xy, float(yaw)


def ego_box(ctx: SceneContext, s: float, margin: float) -> FloatArray:
    xy, yaw = route_pose(ctx.reference, s)
    state = np.array([xy[0], xy[1], yaw, 0, 0, 0])
    corners = footprint_corners(state, ctx.vehicle)
    centre = corners.mean(0)
    return centre + (corners - centre) * (1 + margin / ctx.vehicle.length * 2)


def _crosswalk_axes(road_map: RoadMap) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per crosswalk: centroid ``(C, 2)``, the two ends of its long axis ``(C, 2, 2)`` and its
    short half-width ``(C,)``; computed once per map."""
    return map_memo(road_map, "crosswalk_axes", lambda: _compute_crosswalk_axes(road_map))


def _compute_crosswalk_axes(road_map: RoadMap) -> tuple[FloatArray, FloatArray, FloatArray]:
    import shapely

    cents, ends, halfw = [], [], []
    for cw in road_map.crosswalks:
        poly = shapely.polygons(cw.polygon)
        rect = np.asarray(shapely.minimum_rotated_rectangle(poly).exterior.coords)[:4]
        e = rect[1:] - rect[:-1]  # edges r0->r1, r1->r2, r2->r3
        lens = np.linalg.norm(e, axis=1)
        if lens[0] >= lens[1]:  # long side r0->r1: the axis runs between the short sides
            a, b, short = (rect[0] + rect[3]) / 2, (rect[0] + rect[3]) / 2 + e[0], lens[1]
        else:
            a, b, short = (rect[0] + rect[1]) / 2, (rect[0] + rect[1]) / 2 + e[1], lens[0]
        cents.append(np.asarray(poly.centroid.coords[0]))
        ends.append(np.stack([a, b]))
        halfw.append(short / 2)
    if not cents:
        return np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0)
    return np.array(cents), np.array(ends), np.array(halfw)


def walkers_on_crosswalk(
    ctx: SceneContext,
    index: int,
    count: int,
    rng: np.random.Generator,
    *,
    arrive_s: tuple[float, float],
) -> list[AgentInit]:
    """``count`` pedestrians crossing crosswalk ``index``, on it around times ``arrive_s``."""
    _, ends, halfw = _crosswalk_axes(ctx.road_map)
    a, b = ends[index]
    axis = (b - a) / max(np.linalg.norm(b - a), 1e-6)
    normal = np.array([-axis[1], axis[0]])
    out = []
    for _ in range(count):
        lateral = float(rng.uniform(-0.7, 0.7)) * halfw[index]
        start, end = (a, b) if rng.random() < 0.5 else (b, a)
        d = -axis if start is a else axis
        start = start + d * 1.0 + normal * lateral  # from a metre behind the kerb
        end = end - d * 1.0 + normal * lateral
        speed = float(rng.uniform(0.9, 1.5))
        delay = max(0.0, float(rng.uniform(*arrive_s)))
        out.append(
            scripted_walker(start, end, speed, delay, ctx.num_frames, ctx.dt, role="pedestrian")
        )
    return out


def nearby_crosswalks(ctx: SceneContext, s0: float, s1: float, radius: float) -> list[int]:
    cents, _, _ = _crosswalk_axes(ctx.road_map)
    if not len(cents):
        return []
    keep = (ctx.reference.s >= s0) & (ctx.reference.s <= s1)
    pts = ctx.reference.xy[keep][::20]
    if not len(pts):
        return []
    d = np.linalg.norm(cents[:, None] - pts[None], axis=-1).min(1)
    return [int(i) for i in np.nonzero(d < radius)[0]]


# ---------------------------------------------------------------------------------------------
# Background traffic


def _place_vehicle(
    agent: AgentInit, boxes: list[FloatArray], agents: list[AgentInit], margin: float = 1.5
) -> bool:
    assert agent.path is not None
    xy = agent.path.xy[0]
    d = agent.path.xy[min(2, len(agent.path.xy) - 1)] - xy
    yaw = float(np.arctan2(d[1], d[0]))
    box = footprint_of(xy, yaw, agent.size, margin)
    if overlaps_any(box, boxes):
        return False
    boxes.append(box)
    agents.append(agent)
    return True


def background_traffic(
    ctx: SceneContext,
    scene: Scene,
    rng: np.random.Generator,
    *,
    keep_route_clear: tuple[float, float] | None = None,
    density: float | None = None,
) -> None:
    """Add IDM vehicles on lanes around the route window and pedestrians at crosswalks.

    ``keep_route_clear = (s0, s1)``: no vehicle on the route lanes between those arc lengths
    (e.g. the red-light template: the signal must be the only cue).
    """
    ref = ctx.reference
    s0 = scene.ego_s
    window = (ref.s >= s0 - 60) & (ref.s <= s0 + 220)
    probe = ref.xy[window][::40]
    candidates: set[str] = set()
    for p in probe:
        candidates.update(ctx.road_map.lanes_within(p, 45.0))
    route_lanes = set(ctx.route.lane_ids)
    lane_starts = route_lane_starts(ref)
    route_index = {lid: k for k, lid in enumerate(ref.lane_ids)}
    density = float(rng.uniform(0.8, 3.0)) if density is None else density  # per 100 m of lane
    # Nothing may start on the bus or on the stretch it drives during the 2 s of history.
    corridor = [ego_box(ctx, s, margin=0.5) for s in np.arange(s0 - 10.0, s0 + 40.0, 6.0)]
    boxes = (
        [ego_box(ctx, s0, margin=3.0), *corridor]
        + [
            footprint_of(a.script_xy[0], float(a.script_yaw[0]), a.size)
            for a in scene.agents
            if a.script_xy is not None
        ]
        + [footprint_of(a.path.xy[0], 0.0, a.size, 1.5) for a in scene.agents if a.path is not None]
    )
    for lid in sorted(candidates):
        lane = ctx.road_map.lanes[lid]
        if lane.is_connector or lane.length < 8.0:
            continue
        n = int(rng.poisson(lane.length / 100.0 * density))
        for _ in range(n):
            s = float(rng.uniform(0.0, max(lane.length - 3.0, 0.1)))
            if lid in route_lanes and lid in route_index:
                rs = lane_starts[route_index[lid]] + s
                # Keep the bus's own lane free just ahead of it: a spawn there is a crash.
                if -15.0 < rs - s0 < 30.0:
                    continue
                if keep_route_clear and keep_route_clear[0] <= rs <= keep_route_clear[1]:
                    continue
            agent = vehicle_on_lane(ctx.road_map, lid, s, rng)
            _place_vehicle(agent, boxes, scene.agents)
    # Pedestrians: a few at the crosswalks near the route.
    for idx in nearby_crosswalks(ctx, s0 - 20, s0 + 200, 40.0):
        if rng.random() < 0.45:
            scene.agents.extend(
                walkers_on_crosswalk(ctx, idx, int(rng.integers(1, 3)), rng, arrive_s=(0.0, 14.0))
            )
    # Some pedestrians do not use a crosswalk.
    if rng.random() < 0.15:
        jaywalker = _jaywalker(ctx, s0, rng)
        if jaywalker is not None:
            scene.agents.append(jaywalker)
    # Static objects: vehicles parked at the kerb of nearby lanes, now and then cones.
    others = [
        lid
        for lid in sorted(candidates)
        if lid not in route_lanes
        and not ctx.road_map.lanes[lid].is_connector
        and ctx.road_map.lanes[lid].right_neighbor is None
        and ctx.road_map.lanes[lid].length > 20.0
    ]
    if others and rng.random() < 0.35:
        for _ in range(int(rng.integers(1, 3))):
            lane = ctx.road_map.lanes[others[int(rng.integers(len(others)))]]
            _place_static(ctx, scene, boxes, lane, rng, size=CAR_SIZE, role="parked")
    if others and rng.random() < 0.15:
        lane = ctx.road_map.lanes[others[int(rng.integers(len(others)))]]
        for _ in range(int(rng.integers(2, 5))):
            _place_static(ctx, scene, boxes, lane, rng, size=CONE_SIZE, role="cone")


def _place_static(
    ctx: SceneContext,
    scene: Scene,
    boxes: list[FloatArray],
    lane: Lane,
    rng: np.random.Generator,
    *,
    size: tuple[float, float],
    role: str,
) -> None:
    """A static object at the right edge of ``lane``, half on the lane, half on the kerb."""
    xy, yaw = lane_point(lane, float(rng.uniform(5.0, lane.length - 5.0)))
    right = np.array([np.sin(yaw), -np.cos(yaw)])
    xy = xy + right * (lane.width / 2.0 - size[1] / 2.0 + 0.3)
    box = footprint_of(xy, yaw, size, 0.5)
    if overlaps_any(box, boxes):
        return
    boxes.append(box)
    scene.agents.append(static_object(xy, yaw, ctx.num_frames, size=size, role=role))


def _jaywalker(ctx: SceneContext, s0: float, rng: np.random.Generator) -> AgentInit | None:
    """A pedestrian crossing the route mid-block, 40-140 m ahead of the bus's start, away
    from crosswalks, timed to step out a few seconds before the bus gets there."""
    ref = ctx.reference
    s = float(rng.uniform(s0 + 40.0, s0 + 140.0))
    if s > ref.s[-1] - 5.0:
        return None
    near_cw = len(ref.crosswalk_s) and np.any(
        (ref.crosswalk_s[:, 0] - 15.0 <= s) & (s <= ref.crosswalk_s[:, 1] + 15.0)
    )
    if near_cw:
        return None
    i = int(np.clip(np.searchsorted(ref.s, s), 0, len(ref.s) - 1))
    xy, yaw = route_pose(ref, s)
    left = np.array([-np.sin(yaw), np.cos(yaw)])
    start = xy - left * (ref.right_clearance[i] + 1.0)
    end = xy + left * (ref.left_clearance[i] + 1.0)
    if rng.random() < 0.5:
        start, end = end, start
    v_bus = max(float(np.interp(s0, ref.s, ref.speed_limit)) * 0.7, 3.0)
    delay = max((s - s0) / v_bus - float(rng.uniform(3.0, 7.0)), 0.0)
    return scripted_walker(
        start, end, float(rng.uniform(1.0, 1.6)), delay, ctx.num_frames, ctx.dt, role="jaywalker"
    )


def trim_agents(ctx: SceneContext, scene: Scene) -> None:
    """Keep the ``max_agents`` agents nearest to the bus (template roles first)."""
    if len(scene.agents) <= ctx.max_agents:
        return
    xy, _ = route_pose(ctx.reference, scene.ego_s + 40.0)

    def key(a: AgentInit) -> tuple[int, float]:
        p = a.path.xy[0] if a.path is not None else a.script_xy[0]
        return (0 if a.role not in ("traffic", "pedestrian") else 1, float(np.linalg.norm(p - xy)))

    scene.agents.sort(key=key)
    del scene.agents[ctx.max_agents :]


# ---------------------------------------------------------------------------------------------
# Templates


def _speed_limit_at(ctx: SceneContext, s: float) -> float:
    return float(np.interp(s, ctx.reference.s, ctx.reference.speed_limit))


def nominal(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    assert ctx.start_s is not None
    v = _speed_limit_at(ctx, ctx.start_s) * float(rng.uniform(0.45, 0.85))
    scene = Scene(ego_s=ctx.start_s, ego_speed=v, agents=[])
    background_traffic(ctx, scene, rng)
    return scene


def red_light(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    place = _place(ctx)
    v = _speed_limit_at(ctx, place.s) * float(rng.uniform(0.6, 0.85))
    # Far enough that a careful driver stops at <= 2 m/s^2 (the bus covers ~2 s of history
    # before "now", and the light may turn up to 1.5 s after it).
    need = v * (2.0 + 1.5) + v * v / (2.0 * 2.0) + 10.0
    ego_s = place.s - max(float(rng.uniform(55.0, 85.0)), need)
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    k = int(np.argmin(np.abs(ctx.reference.stop_s - place.s))) if len(ctx.reference.stop_s) else -1
    lane = ctx.reference.stop_light_lane[k] if k >= 0 else ""
    if lane:
        # Red from shortly after "now" to the end: the bus must stop at the line.
        start = ctx.history_steps + int(rng.integers(0, 15))
        scene.light_wishes.append(LightWish(lane, (LIGHT_RED,), start, ctx.num_frames))
    background_traffic(ctx, scene, rng, keep_route_clear=(ego_s - 5.0, place.s + 15.0))
    return scene


def unprotected_left(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    place = _place(ctx)
    ego_s = place.s - float(rng.uniform(30.0, 50.0))
    v = min(_speed_limit_at(ctx, ego_s), float(rng.uniform(5.0, 8.0)))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    k = int(np.argmin(np.abs(ctx.reference.stop_s - place.s))) if len(ctx.reference.stop_s) else -1
    lane = ctx.reference.stop_light_lane[k] if k >= 0 else ""
    if lane:
        scene.light_wishes.append(
            LightWish(lane, (LIGHT_GREEN,), ctx.history_steps, ctx.num_frames - 20)
        )
    t_arrive = (place.s - ego_s) / max(v, 1.0)
    boxes: list[FloatArray] = [ego_box(ctx, ego_s, 3.0)]
    oncoming = [lid for lid in place.lane_ids if lid in ctx.road_map.lanes]
    for j in range(int(rng.integers(2, 5))):
        if not oncoming:
            break
        lid = oncoming[j % len(oncoming)]
        v_o = float(rng.uniform(7.0, 11.0))
        lead_time = t_arrive + float(rng.uniform(-1.5, 5.0)) + 2.5 * j
        agent = vehicle_before_lane_end(ctx, lid, v_o * max(lead_time, 0.5), v_o, rng)
        if agent is not None:
            agent.role = "oncoming"
            _place_vehicle(agent, boxes, scene.agents, margin=2.0)
    background_traffic(ctx, scene, rng, density=float(rng.uniform(0.5, 1.5)))
    return scene


def dense_crossing(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    place = _place(ctx)
    ego_s = place.s - float(rng.uniform(45.0, 70.0))
    v = _speed_limit_at(ctx, ego_s) * float(rng.uniform(0.6, 0.85))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    t_arrive = (place.s - ego_s) / max(v, 1.0)
    cws = nearby_crosswalks(ctx, place.s - 5, place.s + 15, 15.0)
    if cws:
        xy, _ = route_pose(ctx.reference, place.s)
        cents, _, _ = _crosswalk_axes(ctx.road_map)
        idx = min(cws, key=lambda i: float(np.linalg.norm(cents[i] - xy)))
        scene.agents.extend(
            walkers_on_crosswalk(
                ctx, idx, int(rng.integers(6, 13)), rng, arrive_s=(t_arrive - 6.0, t_arrive + 5.0)
            )
        )
    background_traffic(ctx, scene, rng, density=float(rng.uniform(0.5, 2.0)))
    return scene


def slow_lead_guardrail(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    place = _place(ctx)
    ego_s = place.s - float(rng.uniform(20.0, 40.0))
    v = _speed_limit_at(ctx, ego_s) * float(rng.uniform(0.55, 0.75))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    lead_s = place.s + float(rng.uniform(5.0, 20.0))
    v_lead = float(rng.uniform(1.5, 4.0))
    path = route_path(ctx, lead_s)
    size = VAN_SIZE if rng.random() < 0.5 else (8.0, 2.5)  # a van or a slow truck
    scene.agents.append(
        AgentInit(kind=0, size=size, path=path, v0=v_lead, desired_speed=v_lead, role="lead")
    )
    background_traffic(ctx, scene, rng, keep_route_clear=(ego_s - 5.0, lead_s + 40.0))
    return scene


def cut_in(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    place = _place(ctx)
    ego_s = place.s + float(rng.uniform(0.0, 10.0))
    v = _speed_limit_at(ctx, ego_s) * float(rng.uniform(0.6, 0.8))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    neighbour = next((lid for lid in place.lane_ids if lid in ctx.road_map.lanes), None)
    if neighbour is not None:
        # The cutter starts beside / slightly ahead of the bus front in the neighbour lane.
        # Far enough ahead that a merge in front of the bus is tight but physically fair.
        ahead = ctx.vehicle.front_offset + float(rng.uniform(4.0, 12.0))
        start_route_s = ego_s + ahead
        b = route_path(ctx, start_route_s)
        xy0 = b.xy[0]
        lane = ctx.road_map.lane(neighbour)
        cum = polyline_lengths(lane.centerline)
        d = np.linalg.norm(lane.centerline - xy0, axis=1)
        s_on = float(cum[int(np.argmin(d))])
        walk = random_lane_walk(ctx.road_map, neighbour, 300.0 + s_on, rng, prefer="straight")
        a = lane_path_from(ctx.road_map, walk, start_s=s_on)
        start = float(rng.uniform(6.0, 14.0))
        blended = blend_paths(a.xy, b.xy, start, float(rng.uniform(22.0, 32.0)))
        path = LanePath(blended, b.lane_ids, b.connector_entries)
        v_c = v + float(rng.uniform(1.0, 3.0))
        scene.agents.append(
            AgentInit(kind=0, size=(4.6, 1.9), path=path, v0=v_c, desired_speed=v_c, role="cut_in")
        )
    background_traffic(ctx, scene, rng, keep_route_clear=(ego_s - 5.0, ego_s + 45.0))
    return scene


def bus_stop_departure(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    place = _place(ctx)
    ego_s = place.s
    scene = Scene(ego_s=ego_s, ego_speed=0.0, agents=[], hold_frames=ctx.history_steps)
    # Passengers who just got off cross in front of the bus from the kerb.
    xy, yaw = route_pose(ctx.reference, ego_s)
    fwd = np.array([np.cos(yaw), np.sin(yaw)])
    left = np.array([-fwd[1], fwd[0]])
    i = int(np.searchsorted(ctx.reference.s, ego_s))
    right_clear = float(ctx.reference.right_clearance[min(i, len(ctx.reference.s) - 1)])
    for _ in range(int(rng.integers(1, 4))):
        ahead = ctx.vehicle.front_offset + float(rng.uniform(1.0, 5.0))
        start = xy + fwd * ahead - left * (right_clear + 1.0)
        end = xy + fwd * ahead + left * float(rng.uniform(3.0, 6.0))
        # They step off the kerb around "now": visible, but in the bus's way as it leaves.
        delay = ctx.history_steps * ctx.dt + float(rng.uniform(-1.5, 1.0))
        scene.agents.append(
            scripted_walker(
                start,
                end,
                float(rng.uniform(0.9, 1.4)),
                max(delay, 0.0),
                ctx.num_frames,
                ctx.dt,
                role="passenger",
            )
        )
    # Traffic arriving from behind in the bus's lane.
    boxes = [ego_box(ctx, ego_s, 3.0)]
    for _ in range(int(rng.integers(1, 3))):
        back = float(rng.uniform(25.0, 70.0))
        if ego_s - back < ctx.reference.s[0] + 1.0:
            continue
        path = route_path(ctx, ego_s - back)
        v_b = _speed_limit_at(ctx, ego_s) * float(rng.uniform(0.7, 0.95))
        agent = AgentInit(
            kind=0, size=(4.6, 1.9), path=path, v0=v_b, desired_speed=v_b, role="follower"
        )
        _place_vehicle(agent, boxes, scene.agents, margin=2.0)
    background_traffic(ctx, scene, rng, keep_route_clear=(ego_s - 80.0, ego_s + 30.0))
    return scene


def vehicle_before_lane_end(
    ctx: SceneContext, lane_id: str, distance: float, speed: float, rng: np.random.Generator
) -> AgentInit | None:
    """A vehicle ``distance`` m before the end of ``lane_id`` (walking back through
    predecessors when the lane is short), driving straight on at ``speed``."""
    chain = [lane_id]
    remaining = distance - ctx.road_map.lane(lane_id).length
    while remaining > 0:
        preds = [p for p in ctx.road_map.lane(chain[0]).predecessors if p in ctx.road_map.lanes]
        if not preds:
            break
        chain.insert(0, preds[0])
        remaining -= ctx.road_map.lanes[preds[0]].length
    start = max(-remaining, 0.0)
    walk = random_lane_walk(ctx.road_map, lane_id, 200.0, rng, prefer="straight")
    path = lane_path_from(ctx.road_map, chain[:-1] + walk, start_s=start)
    if path.length < 20.0:
        return None
    lane = ctx.road_map.lane(lane_id)
    return AgentInit(
        kind=0,
        size=(4.6, 1.9),
        path=path,
        v0=speed,
        desired_speed=max(speed, lane.speed_limit * 0.9),
    )


def _place(ctx: SceneContext) -> RoutePlace:
    if ctx.place is None:
        raise ValueError(f"route {ctx.route.name!r}: a hotspot template needs a place")
    return ctx.place


TEMPLATES: dict[str, Callable[[SceneContext, np.random.Generator], Scene]] = {
    NOMINAL: nominal,
    RED_LIGHT: red_light,
    UNPROTECTED_LEFT: unprotected_left,
    DENSE_CROSSING: dense_crossing,
    SLOW_LEAD_GUARDRAIL: slow_lead_guardrail,
    CUT_IN: cut_in,
    BUS_STOP_DEPARTURE: bus_stop_departure,
}
