"""Scenario templates: the nominal scene and the six hotspots, bound to places on a route.

Each template is a pure function ``(SceneContext, rng) -> Scene`` that places the bus, the
traffic and the pedestrians, and says which light states it needs. The generator then drives
the expert through the scene to record the log (``dtccl.world.generator``).

A hotspot is hard because of one rare, decisive cue that nominal driving almost never shows
and that costs a collision (or the drivable area, or progress) when it is misread: a light
turning yellow where stopping takes 2.3-2.8 m/s^2 with cross traffic released on its green, a
car cutting in at < 1 s headway and braking, cones at the guardrail that leave exactly one
lateral offset, late pedestrians stepping out just inside the bus's stopping distance, a car
overtaking the standing bus and pulling in in front of it as it leaves, a fast oncoming car
in a gap that looks long enough. Where the cue must happen at a given point of the bus's
approach, the template returns it as ``Scene.cue``: the generator lets the expert drive the
scene without it first (the probe) and the cue is placed against that drive (see
``dtccl.world.generator``). All of it is seeded: every random number is drawn in the template.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from dtccl.errors import UserFacingError
from dtccl.geometry import (
    FloatArray,
    interpolate_polyline,
    polyline_lengths,
    wrap_angle,
)
from dtccl.vehicle import VehicleParams, footprint_corners
from dtccl.world.map_build import map_memo
from dtccl.world.map_types import (
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_YELLOW,
    Lane,
    RoadMap,
    TrafficLightGroup,
    TrafficLightLink,
)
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
from dtccl.world.scenario import AGENT_VEHICLE
from dtccl.world.traffic import (
    CAR_SIZE,
    CONE_SIZE,
    VAN_SIZE,
    AgentInit,
    LanePath,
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
    """Keep connector ``lane_id``'s light in ``states`` over frames ``[start, end)``.

    With ``offset`` set, the template has computed the cycle offset (s) of the link's light
    group itself (an exact phase boundary, ``onset_offset``) and the generator uses it as is.
    """

    lane_id: str
    states: tuple[int, ...]
    start: int
    end: int
    offset: float | None = None


@dataclass
class Scene:
    """The initial conditions of one scenario (frame 0 = 2 s before "now").

    ``cue``: for a hotspot whose decisive cue depends on where the bus is (a light turning
    yellow at a given stopping distance, a cut-in at a given headway), a function of the
    expert's drive of this scene, ego states ``(cue_frames + 1, 6)`` from frame 0, that
    returns the final scene with the cue in place. The expert cannot see the future, so up to
    the cue it drives the final scene the same way.
    """

    ego_s: float  # route arc length of the rear axle at frame 0
    ego_speed: float
    agents: list[AgentInit]
    hold_frames: int = 0  # the bus stands still for these first frames (bus stop)
    light_wishes: list[LightWish] = field(default_factory=list)
    cue: Callable[[FloatArray], Scene] | None = None
    cue_frames: int = 0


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


def route_crosswalk(ctx: SceneContext, s0: float, s1: float) -> int | None:
    """Index (into ``road_map.crosswalks``) of the crosswalk the route crosses between route
    arc lengths ``s0`` and ``s1`` (the longest overlap), or None."""
    import shapely

    ref = ctx.reference
    sel = (ref.s >= s0 - 1.0) & (ref.s <= s1 + 1.0)
    if sel.sum() < 2 or not ctx.road_map.crosswalks:
        return None
    line = shapely.LineString(ref.xy[sel])
    polys = shapely.polygons([cw.polygon for cw in ctx.road_map.crosswalks])
    overlap = shapely.length(shapely.intersection(polys, line))
    return int(np.argmax(overlap)) if overlap.max() > 0.5 else None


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
    keep_lanes_clear: Collection[str] = (),
    keep_out: Collection[FloatArray] = (),
    skip_crosswalks: Collection[int] = (),
) -> None:
    """Add IDM vehicles on lanes around the route window and pedestrians at crosswalks.

    ``keep_route_clear = (s0, s1)``: no vehicle on the route lanes between those arc lengths
    (e.g. the red-light template: the signal must be the only cue). ``keep_lanes_clear``: no
    vehicle on these lanes; ``keep_out``: box corners ``(4, 2)`` where no vehicle starts
    (where a template's scripted car will drive); ``skip_crosswalks``: no pedestrians added
    on these crosswalks (indices into ``road_map.crosswalks``).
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
        + list(keep_out)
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
            if lid in keep_lanes_clear:
                continue
            agent = vehicle_on_lane(ctx.road_map, lid, s, rng)
            _place_vehicle(agent, boxes, scene.agents)
    # Pedestrians: a few at the crosswalks near the route.
    for idx in nearby_crosswalks(ctx, s0 - 20, s0 + 200, 40.0):
        if rng.random() < 0.45 and idx not in skip_crosswalks:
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
# Cue building blocks: where the bus is in the probe drive, exact light onsets, scripted cars


def bus_front_s(ctx: SceneContext, ego: FloatArray, around: float | None = None) -> FloatArray:
    """Route arc length of the bus's front bumper for ego states ``(F, 6)`` -> ``(F,)``
    (searched within [around - 30, around + 400] m of the route when ``around`` is given)."""
    ref = ctx.reference
    lo, hi = 0, len(ref.s)
    if around is not None:
        lo, hi = np.searchsorted(ref.s, [around - 30.0, around + 400.0])
    rxy, ryaw, rs = ref.xy[lo:hi], ref.yaw[lo:hi], ref.s[lo:hi]
    xy = ego[:, :2]
    d2 = np.sum((rxy[None, :, :] - xy[:, None, :]) ** 2, axis=-1)  # (F, N)
    i = np.argmin(d2, axis=1)
    tangent = np.stack([np.cos(ryaw[i]), np.sin(ryaw[i])], -1)
    return rs[i] + np.sum((xy - rxy[i]) * tangent, -1) + ctx.vehicle.front_offset


def first_frame(condition: np.ndarray, lo: int) -> int | None:
    """The first frame ``>= lo`` where ``condition (F,)`` holds, or None."""
    hit = np.nonzero(condition[lo:])[0]
    return int(lo + hit[0]) if len(hit) else None


def required_decel(v: FloatArray, distance: FloatArray) -> FloatArray:
    """Constant deceleration (m/s^2) that stops from speed ``v`` within ``distance`` m."""
    return np.asarray(v) ** 2 / (2.0 * np.maximum(distance, 0.1))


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
    group: TrafficLightGroup, index: int, offset: float, t: FloatArray
) -> np.ndarray:
    """States of link ``index`` at scenario times ``t`` under cycle offset ``offset``."""
    return group.link_states(np.asarray(t) + offset, index)


def route_offset_xy(ctx: SceneContext, s: FloatArray, d: FloatArray) -> FloatArray:
    """Points ``(T, 2)`` at route arc lengths ``s (T,)`` and lateral offsets ``d`` (+ left)."""
    ref = ctx.reference
    xy, yaw = interpolate_polyline(ref.xy, ref.s - ref.s[0], np.asarray(s) - ref.s[0])
    left = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    return xy + left * np.asarray(d)[..., None]


def scripted_vehicle(
    xy: FloatArray,
    size: tuple[float, float],
    *,
    role: str,
    valid: np.ndarray | None = None,
    dt: float,
) -> AgentInit:
    """An open-loop vehicle (it replays its script in both replay modes, like nuPlan's
    pedestrians) following positions ``xy (T, 2)``; heading and speed from the motion."""
    d = np.diff(xy, axis=0)
    step = np.linalg.norm(d, axis=1)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    # Standing still keeps the last heading.
    for k in range(1, len(yaw)):
        if step[k] < 1e-4:
            yaw[k] = yaw[k - 1]
    yaw = np.concatenate([yaw, yaw[-1:]])
    speed = np.concatenate([step, step[-1:]]) / dt
    return AgentInit(
        kind=AGENT_VEHICLE,
        size=size,
        reactive=False,
        role=role,
        script_xy=xy,
        script_yaw=yaw,
        script_speed=speed,
        script_valid=np.ones(len(xy), bool) if valid is None else valid,
    )


def speed_profile(
    t: FloatArray, v0: float, t_brake: float, decel: float, v_end: float
) -> tuple[FloatArray, FloatArray]:
    """Distance and speed ``(T,)`` of a car at ``v0`` that brakes at ``decel`` from
    ``t_brake`` until it reaches ``v_end``, then holds it."""
    t_stop = t_brake + max(v0 - v_end, 0.0) / max(decel, 1e-6)
    v = np.where(t < t_brake, v0, np.maximum(v0 - decel * (t - t_brake), v_end))
    tb = np.clip(t, None, t_brake)
    tm = np.clip(t, t_brake, t_stop) - t_brake
    dist = v0 * tb + v0 * tm - 0.5 * decel * tm**2 + v_end * np.maximum(t - t_stop, 0.0)
    return dist, v


def smoothstep(u: FloatArray) -> FloatArray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


LANE_OFFSET_STEP = 2.0  # m between the centreline points ``lane_offset`` projects


def lane_offset(ctx: SceneContext, lane_ids: Collection[str], s0: float, s1: float) -> float | None:
    """Signed lateral offset (m, + left) of the first of ``lane_ids`` from the route between
    route arc lengths ``s0`` and ``s1`` (median over its centreline, densified to a point
    every ``LANE_OFFSET_STEP`` m: a long straight lane has only its two end vertices, both
    outside the window), or None."""
    from dtccl.geometry import densify_polyline, project_to_polyline

    ref = ctx.reference
    sel = (ref.s >= s0) & (ref.s <= s1)
    if sel.sum() < 2:
        return None
    for lid in lane_ids:
        if lid not in ctx.road_map.lanes:
            continue
        pts = densify_polyline(ctx.road_map.lanes[lid].centerline, LANE_OFFSET_STEP)
        s, d = project_to_polyline(pts, ref.xy[sel])
        s = s + ref.s[sel][0]
        ok = (np.abs(d) < 6.0) & (np.abs(d) > 1.5) & (s > s0 + 0.5) & (s < s1 - 0.5)
        if ok.any():
            return float(np.median(d[ok]))
    return None


def corridor_boxes(
    ctx: SceneContext, s0: float, s1: float, d: float, width: float
) -> list[FloatArray]:
    """Keep-out boxes ``(4, 2)`` every 6 m along the route between ``s0`` and ``s1`` at
    lateral offset ``d`` (a lane a scripted car will use)."""
    out = []
    for s in np.arange(s0, s1, 6.0):
        xy = route_offset_xy(ctx, np.array([s]), np.array([d]))[0]
        _, yaw = route_pose(ctx.reference, float(s))
        out.append(footprint_of(xy, yaw, (7.0, width)))
    return out


# IDM of the simulator's reactive agents, for timing cross traffic in the templates.
def _sim_idm():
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


def walkers_at_times(
    ctx: SceneContext,
    index: int,
    starts: FloatArray,
    speeds: FloatArray,
    from_right: np.ndarray,
    laterals: FloatArray,
    *,
    role: str,
    appear: FloatArray | None = None,
) -> list[AgentInit]:
    """Pedestrians crossing crosswalk ``index``, each stepping off at ``starts`` (s, may be
    negative: already walking at frame 0) from the end on the route's right (``from_right``)
    or left, at ``speeds``, ``laterals`` (fraction of the half-width) off the axis; each is
    invisible before ``appear`` (s) when given (stepping out from behind something)."""
    _, ends, halfw = _crosswalk_axes(ctx.road_map)
    a, b = ends[index]
    axis = (b - a) / max(float(np.linalg.norm(b - a)), 1e-6)
    normal = np.array([-axis[1], axis[0]])
    cents, _, _ = _crosswalk_axes(ctx.road_map)
    # Which end lies on the route's right: the side away from the route's left normal.
    i = int(np.argmin(np.linalg.norm(ctx.reference.xy - cents[index], axis=1)))
    left = np.array([-np.sin(ctx.reference.yaw[i]), np.cos(ctx.reference.yaw[i])])
    right_end, left_end = (a, b) if np.dot(a - b, left) < 0 else (b, a)
    t = np.arange(ctx.num_frames) * ctx.dt
    out = []
    for k in range(len(starts)):
        start, end = (right_end, left_end) if from_right[k] else (left_end, right_end)
        d = (end - start) / max(float(np.linalg.norm(end - start)), 1e-6)
        lateral = normal * float(laterals[k]) * halfw[index]
        p0 = start - d * 1.0 + lateral  # a metre behind the kerb
        p1 = end + d * 1.0 + lateral
        w = scripted_walker(
            p0, p1, float(speeds[k]), float(starts[k]), ctx.num_frames, ctx.dt, role=role
        )
        if appear is not None:
            assert w.script_valid is not None
            w.script_valid = w.script_valid & (t >= appear[k])
        out.append(w)
    return out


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


def _stop_line_near(ctx: SceneContext, s: float) -> tuple[float, str]:
    """Route arc length and governing connector ("" if unsignalled) of the stop line nearest
    to route arc length ``s``."""
    ref = ctx.reference
    if not len(ref.stop_s):
        return s, ""
    k = int(np.argmin(np.abs(ref.stop_s - s)))
    return float(ref.stop_s[k]), ref.stop_light_lane[k]


def _approach(
    ctx: SceneContext, target_s: float, run_up: float, v: float, decel: float, margin: float
) -> tuple[float, float]:
    """Rear-axle start (route arc length) and speed for a bus whose front is ``run_up`` m
    before ``target_s`` at frame 0. Near the route's start the run-up is shorter; the speed is
    then capped so that the point where stopping ``margin`` m before the target takes
    ``decel`` still comes after "now" + 0.5 s: v^2 / (2 decel) + margin + 2.5 v <= run-up."""
    ego_s = max(target_s - ctx.vehicle.front_offset - run_up, float(ctx.reference.s[0]) + 1.0)
    room = max(target_s - ctx.vehicle.front_offset - ego_s - margin, 0.0)
    t_min = (ctx.history_steps + 5) * ctx.dt
    v_max = decel * (-t_min + np.sqrt(t_min * t_min + 2.0 * room / decel))
    return ego_s, float(min(v, v_max))


def _green_ahead(ctx: SceneContext, scene: Scene, s0: float, s1: float, end: int) -> None:
    """Hold every signal on the route between arc lengths ``s0`` and ``s1`` green over frames
    ``[0, end)``, so that the template's cue, not a red light, is what the bus meets there."""
    ref = ctx.reference
    for s, lane in zip(ref.stop_s, ref.stop_light_lane, strict=True):
        if lane and s0 <= s <= s1:
            scene.light_wishes.append(LightWish(lane, (LIGHT_GREEN,), 0, end))


def _place_on_path(agent: AgentInit, boxes: list[FloatArray], agents: list[AgentInit]) -> bool:
    """``_place_vehicle`` for a reactive vehicle that starts ``agent.s0`` m along its path."""
    from dtccl.sim.agents import path_pose

    assert agent.path is not None
    pts = agent.path.xy
    (xy,), (yaw,) = path_pose(pts[None], np.array([len(pts)]), np.array([agent.s0]))
    box = footprint_of(xy, float(yaw), agent.size, 1.0)
    if overlaps_any(box, boxes):
        return False
    boxes.append(box)
    agents.append(agent)
    return True


def _start_boxes(agents: list[AgentInit]) -> list[FloatArray]:
    """Footprints of ``agents`` at frame 0."""
    from dtccl.sim.agents import path_pose

    out = []
    for a in agents:
        if a.script_xy is not None:
            out.append(footprint_of(a.script_xy[0], float(a.script_yaw[0]), a.size))
        elif a.path is not None:
            pts = a.path.xy
            (xy,), (yaw,) = path_pose(pts[None], np.array([len(pts)]), np.array([a.s0]))
            out.append(footprint_of(xy, float(yaw), a.size))
    return out


# The red light's dilemma: the light turns yellow where stopping at the line takes this
# (m/s^2): a firm but ordinary stop (the expert stops for yellow up to 3 m/s^2), and a bus that
# holds its speed instead is in the junction when the cross traffic gets its green.
RED_LIGHT_STOP_DECEL = (2.3, 2.8)


def red_light(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """The route's signal turns yellow inside the dilemma zone; cross traffic goes on green.

    The bus approaches on a green at 80-95 % of the limit with nothing ahead of it. The light
    turns yellow (then red, as its program says) at the last frame of the bus's approach
    (the probe) where stopping 0.5 m before the line still takes at most
    ``RED_LIGHT_STOP_DECEL`` (2.3-2.8 m/s^2): feasible, and what the expert does (it stops
    for yellow up to 3 m/s^2), but only 1-2.5 s from the line, so a driver who holds on is in
    the junction when the light turns red. If the approach is too slow to get there within
    5.5 s of "now" (a turn, something in the way), the light turns at the end of that window.
    Why it is decisive: running a red light is not penalised by the score itself, so the cost
    of the wrong choice is the traffic that the red releases:

    - where a connector of the same signal crosses the route's way through the junction and
      is the first to get green after ours turns red (within 6 s),
      a platoon of 2-3 IDM cars on its approach is timed (the simulator's IDM with their
      light, ``idm_arrival_times``) so that the first car's front reaches the crossing point
      0.1-0.8 s before the front of a bus that held its speed would: it flies through on its
      fresh green, the others follow 14-22 m behind;
    - elsewhere (a pedestrian signal, or a program whose next phase releases nobody across
      the route), 4-8 pedestrians walk up to the crosswalk at the line and step off on their
      walk, -0.5..+1 s around our red; a bus that stops late, over the line, or hesitates and
      then goes meets them.

    Nominal driving sees yellows at random distances, rarely at the last stoppable moment; the
    red that came 55-85 m ahead (the old template) was what the policy already knew.
    """
    place = _place(ctx)
    line_s, lane = _stop_line_near(ctx, place.s)
    v = _speed_limit_at(ctx, line_s - 60.0) * float(rng.uniform(0.8, 0.95))
    run_up = float(rng.uniform(55.0, 80.0))  # front bumper to the line at frame 0
    a_stop = float(rng.uniform(*RED_LIGHT_STOP_DECEL))
    ego_s, v = _approach(ctx, line_s, run_up, v, a_stop, margin=0.5)
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    link = _red_light_link(ctx, place)
    if link is None:
        raise _unavailable(ctx, _red_light_problem(ctx, place))
    group = ctx.road_map.lights[link.group_id]
    first = _first_released(ctx, group, link.index, signal_conflicts(ctx, lane, line_s))
    conflict = first[int(rng.integers(len(first)))] if first else None
    through = path_through(ctx, conflict.lane_id, 260.0, rng, group.id) if conflict else None
    cars = int(rng.integers(2, 4))
    draws = {
        "lead": float(rng.uniform(-0.8, -0.1)),  # s the first car is ahead of the runner
        "gaps": rng.uniform(14.0, 22.0, size=cars - 1),  # m between the platoon's cars
        "v_frac": float(rng.uniform(0.9, 1.0)),
    }
    n_ped = int(rng.integers(4, 9))
    peds = {
        "delay": rng.uniform(-0.5, 1.0, size=n_ped),
        "speed": rng.uniform(1.1, 1.6, size=n_ped),
        "right": rng.random(n_ped) < 0.5,
        "lateral": rng.uniform(-0.7, 0.7, size=n_ped),
    }
    frames = ctx.history_steps + 55
    # The probe: green all through the window in which the light may turn.
    scene.light_wishes.append(LightWish(lane, (LIGHT_GREEN,), 0, frames + 1))
    cws = nearby_crosswalks(ctx, line_s - 2.0, line_s + 10.0, 12.0) if conflict is None else []
    approach: tuple[str, ...] = ()
    if through is not None and conflict is not None:
        lanes = through[0].lane_ids
        approach = lanes[: lanes.index(conflict.lane_id)]
    background_traffic(
        ctx,
        scene,
        rng,
        keep_route_clear=(ego_s - 5.0, line_s + 15.0),
        keep_lanes_clear=approach,
    )

    def cue(ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, scene.ego_s)
        speed = ego[:, 3]
        need = required_decel(speed, line_s - 0.5 - front)
        ok = (need >= a_stop) & (line_s - front > 3.0)
        # The last frame before stopping would take more than ``a_stop``.
        f_on = first_frame(ok, ctx.history_steps + 4)
        if f_on is None:
            if len(ego) <= frames:
                return None  # not there yet: drive on
            f_on = len(ego)  # never that close in the window: at its end
        f_on -= 1
        t_on = f_on * ctx.dt
        x = onset_offset(group, link.index, t_on, LIGHT_GREEN, LIGHT_YELLOW)
        final = replace(
            scene,
            agents=list(scene.agents),
            light_wishes=[
                LightWish(lane, (LIGHT_YELLOW, LIGHT_RED), f_on, ctx.num_frames, offset=x)
            ],
            cue=None,
            cue_frames=0,
        )
        t = np.arange(ctx.num_frames) * ctx.dt
        ours = link_states_at(group, link.index, x, t)
        red = np.nonzero((ours == LIGHT_RED) & (t > t_on))[0]
        t_red = float(t[red[0]]) if len(red) else t_on + 3.0
        if through is not None and conflict is not None:
            v_on = max(float(speed[f_on]), 1.0)
            t_run = t_on + (conflict.route_s - front[f_on]) / v_on
            _cross_platoon(
                ctx, final, group, x, conflict, through, t_run + draws["lead"], draws, cars
            )
        elif cws:
            # They walk up to the kerb (appear 1.5 s before they step off): waiting there
            # from the start would slow the approach the cue was placed against.
            starts = t_red + peds["delay"]
            final.agents.extend(
                walkers_at_times(
                    ctx,
                    cws[0],
                    starts,
                    peds["speed"],
                    peds["right"],
                    peds["lateral"],
                    role="signal_pedestrian",
                    appear=np.maximum(starts - 1.5, t_on),
                )
            )
        return final

    scene.cue, scene.cue_frames = cue, frames
    return scene


def _first_released(
    ctx: SceneContext, group: TrafficLightGroup, index: int, conflicts: list[SignalConflict]
) -> list[SignalConflict]:
    """The conflicting links that get green first after link ``index`` turns red (within 6 s;
    straight ones before turns)."""
    x = onset_offset(group, index, 0.0, LIGHT_GREEN, LIGHT_YELLOW)
    t = np.arange(0.0, 40.0, 0.1)
    ours = link_states_at(group, index, x, t)
    red = np.nonzero(ours == LIGHT_RED)[0]
    if not len(red) or not conflicts:
        return []
    t_red = t[red[0]]
    delays = []
    for c in conflicts:
        st = link_states_at(group, c.index, x, t)
        go = np.nonzero((st == LIGHT_GREEN) & (t >= t_red - 0.05))[0]
        green_at_red = st[red[0]] == LIGHT_GREEN and (st[: red[0]] == LIGHT_GREEN).any()
        delays.append(t[go[0]] - t_red if len(go) and not green_at_red else np.inf)
    delays_arr = np.array(delays)
    if not np.isfinite(delays_arr).any() or delays_arr.min() > 6.0:
        return []
    first = [c for c, d in zip(conflicts, delays_arr, strict=True) if d <= delays_arr.min() + 0.5]
    straight = [c for c in first if ctx.road_map.lane(c.lane_id).turn == "straight"]
    return sorted(straight or first, key=lambda c: c.lane_id)


def _cross_platoon(
    ctx: SceneContext,
    scene: Scene,
    group: TrafficLightGroup,
    offset: float,
    conflict: SignalConflict,
    through: tuple[LanePath, float],
    t_target: float,
    draws: dict,
    cars: int,
) -> None:
    """A platoon on the conflicting approach, its first car's front at the crossing point at
    ``t_target`` (or as early as its light allows), the simulator's IDM throughout."""
    path, entry = through
    t = np.arange(ctx.num_frames) * ctx.dt
    states = link_states_at(group, conflict.index, offset, t)
    stop_line = entry - 0.3  # as ``assemble`` puts it
    length = CAR_SIZE[0]
    approach = ctx.road_map.lane(path.lane_ids[0])
    v_des = max(approach.speed_limit * draws["v_frac"], 5.0)
    d_max = stop_line - length / 2.0 - 0.5
    if d_max < 5.0:
        return
    d0 = np.arange(3.0, d_max, 0.5)
    upstream = []  # the same signal's stop lines before it (a joined junction)
    for s_entry, lid in path.connector_entries:
        tl = ctx.road_map.lane(lid).traffic_light
        if tl is not None and s_entry < entry - 1.0:
            upstream.append((s_entry - 0.3 - stop_line, link_states_at(group, tl.index, offset, t)))
    arrive = idm_arrival_times(
        d0, v_des, v_des, states, ctx.dt, conflict.lane_s + 0.3, upstream=upstream
    )
    if not np.isfinite(arrive).any():
        return
    flying = d0 >= d0[int(np.argmin(arrive))]  # past the earliest arrival: later = farther
    cost = np.where(flying & np.isfinite(arrive), np.abs(arrive - t_target), np.inf)
    s_first = stop_line - d0[int(np.argmin(cost))] - length / 2.0
    boxes = _start_boxes(scene.agents) + [ego_box(ctx, scene.ego_s, 2.0)]
    gaps = np.concatenate([[0.0], np.cumsum(draws["gaps"])])[:cars]
    for k, gap in enumerate(gaps):
        s0 = s_first - float(gap)
        if s0 < 0.0:
            break
        car = AgentInit(
            kind=AGENT_VEHICLE,
            size=CAR_SIZE,
            path=path,
            s0=s0,
            v0=v_des,
            desired_speed=v_des,
            role="cross_traffic",
        )
        if not _place_on_path(car, boxes, scene.agents) and k == 0:
            break


def unprotected_left(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """A permissive left on a green: oncoming traffic, and a gap that is shorter than it looks.

    The bus approaches the left turn on a green; 2-4 oncoming vehicles (IDM) are timed to
    arrive around the bus. The cue: behind the last of them, a speeding car (120-145 % of the
    oncoming lane's limit, open loop: it does not slow for the bus) reaches the junction
    2.5-3.5 s after it, in the other oncoming lane where there is one. Seen from the bus it is
    50-70 m away when the last regular car passes, a gap that at the usual speeds would be
    long enough to turn; at its speed it is not (the bus needs ~4-5 s to clear). Why it is
    decisive: in nominal driving oncoming cars keep to the limit, so gap acceptance can be
    learned from distance alone; here only the speed tells, and turning into the gap puts the
    bus in the fast car's path.
    """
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
    last: tuple[int, float] | None = None  # (index into oncoming, arrival time) of the last car
    for j in range(int(rng.integers(2, 5))):
        if not oncoming:
            break
        lid = oncoming[j % len(oncoming)]
        v_o = float(rng.uniform(7.0, 11.0))
        lead_time = t_arrive + float(rng.uniform(-1.5, 5.0)) + 2.5 * j
        agent = vehicle_before_lane_end(ctx, lid, v_o * max(lead_time, 0.5), v_o, rng)
        if agent is not None:
            agent.role = "oncoming"
            if _place_vehicle(agent, boxes, scene.agents, margin=2.0):
                last = (j % len(oncoming), max(lead_time, 0.5))
    gap = float(rng.uniform(2.5, 3.5))
    speeding = float(rng.uniform(1.2, 1.45))
    straight = [
        lid
        for lid in oncoming
        if ctx.road_map.lanes[lid].is_connector and ctx.road_map.lanes[lid].turn == "straight"
    ]
    # On another oncoming straight connector than the last car's, where there is one; with
    # no regular oncoming car placed, the gap is timed from the bus's arrival instead.
    others = [lid for lid in straight if last is None or lid != oncoming[last[0]]] or straight
    t_last = last[1] if last is not None else max(t_arrive, 0.5)
    fast = None
    for lid in others:
        fast = _speeder(ctx, lid, speeding, t_last + gap, rng)
        if fast is not None:
            break
    if fast is None:
        raise CueUnavailable(_where(ctx) + "no oncoming straight connector carries a speeder")
    assert fast.script_xy is not None and fast.script_valid is not None
    box = footprint_of(fast.script_xy[0], float(fast.script_yaw[0]), CAR_SIZE, 2.0)
    if fast.script_valid[0] and overlaps_any(box, boxes):
        # The cue goes in; regular oncoming cars in its way at frame 0 make room
        # (``boxes[1 + k]`` is ``scene.agents[k]``'s, ``boxes[0]`` the bus's).
        if overlaps_any(box, boxes[:1]):
            raise CueUnavailable(_where(ctx) + "the speeder would start on the bus")
        keep = [k for k in range(len(scene.agents)) if not overlaps_any(box, [boxes[1 + k]])]
        scene.agents[:] = [scene.agents[k] for k in keep]
        boxes[1:] = [boxes[1 + k] for k in keep]
    boxes.append(box)
    scene.agents.append(fast)
    background_traffic(ctx, scene, rng, density=float(rng.uniform(0.5, 1.5)))
    return scene


def _speeder(
    ctx: SceneContext, connector: str, speeding: float, t_cross: float, rng: np.random.Generator
) -> AgentInit | None:
    """An open-loop car through oncoming ``connector`` at ``speeding`` x its approach's
    limit, its front where the connector crosses the route at ``t_cross`` (s); 25 m past that
    it brakes at 2.5 m/s^2 to 80 % of the limit (not to run into the car ahead of it)."""
    import shapely

    through = path_through(ctx, connector, 300.0, rng)
    if through is None:
        return None
    path, entry = through
    lane = ctx.road_map.lane(connector)
    ref = ctx.reference
    hit = shapely.LineString(lane.centerline).intersection(shapely.LineString(ref.xy))
    if hit.is_empty:
        return None
    pt = hit if hit.geom_type == "Point" else hit.centroid
    at = entry + float(shapely.LineString(lane.centerline).project(pt))
    limit = ctx.road_map.lane(path.lane_ids[0]).speed_limit
    speed = limit * speeding
    # The centre's arc length at frame 0; before the map's edge it enters the map later.
    start = at - CAR_SIZE[0] / 2.0 - speed * t_cross
    t = np.arange(ctx.num_frames) * ctx.dt
    dist, _ = speed_profile(t, speed, t_cross + 25.0 / speed, 2.5, 0.8 * limit)
    s = np.clip(start + dist, 0.0, path.length - 0.5)
    xy, _ = interpolate_polyline(path.xy, polyline_lengths(path.xy), s)
    car = scripted_vehicle(xy, CAR_SIZE, role="speeding_oncoming", dt=ctx.dt)
    car.script_valid = (start + dist >= 0.0) & (s < path.length - 1.0)
    car.script_speed = np.where(start + dist >= 0.0, car.script_speed, speed)
    return car


DENSE_CROSSING_STOP_DECEL = (2.4, 3.0)  # m/s^2 to stop before the crosswalk when they step out


def dense_crossing(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """A crowd has just crossed; the stragglers step out when the bus can only just stop.

    6-12 pedestrians cross from the route's right kerb (the bus's side) 5-8 s before frame 0:
    at "now" they are in the far half, walking away, and the bus's lane looks clear. Then 2-4
    stragglers, out of sight until then (behind the kiosk, the shelter, the parked van: the
    simulator has no occlusion, so they appear 0.3 s before they step out), step off the
    right kerb at the last frame of the bus's approach (the probe) where stopping 1 m before
    the crosswalk still takes at most ``DENSE_CROSSING_STOP_DECEL`` (2.4-3.0 m/s^2; the
    expert stops for walkers up to 4), each at the pace that puts them in the bus's path
    (0.8-2.6 m from the kerb) just when a bus that held its speed would get there. Nobody else
    is on that crosswalk and the signals before it are held green; an approach too slow to
    get there within 5.5 s of "now" gets its stragglers at the end of that window. Why it is
    decisive: in nominal driving pedestrians wait at the kerb or are on the crosswalk
    well before the bus arrives; these commit at the last stoppable moment, so a planner that
    does not brake at once hits one (an at-fault VRU collision).
    """
    place = _place(ctx)
    cw_enter, cw_exit = _crossing_span(ctx, place)
    run_up = float(rng.uniform(55.0, 75.0))  # front bumper to the crosswalk at frame 0
    v = _speed_limit_at(ctx, cw_enter - run_up) * float(rng.uniform(0.65, 0.85))
    a_stop = float(rng.uniform(*DENSE_CROSSING_STOP_DECEL))
    ego_s, v = _approach(ctx, cw_enter, run_up, v, a_stop, margin=1.0)
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    idx = route_crosswalk(ctx, cw_enter, cw_exit)
    if idx is None:
        raise _unavailable(ctx, _dense_crossing_problem(ctx, place))
    n_crowd = int(rng.integers(6, 13))
    crowd = {
        "start": rng.uniform(-8.0, -5.0, size=n_crowd),
        "speed": rng.uniform(1.1, 1.5, size=n_crowd),
        "lateral": rng.uniform(-0.7, 0.7, size=n_crowd),
    }
    n_late = int(rng.integers(2, 5))
    late = {
        "stagger": np.concatenate([[0.0], rng.uniform(0.0, 0.4, size=n_late - 1)]),
        "depth": rng.uniform(0.8, 2.6, size=n_late),  # m from the kerb when the bus arrives
        "lateral": rng.uniform(-0.7, 0.7, size=n_late),
    }
    frames = ctx.history_steps + 55
    _green_ahead(ctx, scene, ego_s, cw_exit + 10.0, frames + 40)
    scene.agents.extend(
        walkers_at_times(
            ctx,
            idx,
            crowd["start"],
            crowd["speed"],
            np.ones(n_crowd, bool),
            crowd["lateral"],
            role="pedestrian_crowd",
        )
    )
    # Nobody else on that crosswalk: the crowd and the stragglers are the scene.
    background_traffic(
        ctx, scene, rng, density=float(rng.uniform(0.5, 2.0)), skip_crosswalks=(idx,)
    )

    def cue(ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, scene.ego_s)
        speed = ego[:, 3]
        need = required_decel(speed, cw_enter - 1.0 - front)
        ok = (need >= a_stop) & (speed > 2.0) & (cw_enter - front > 3.0)
        f = first_frame(ok, ctx.history_steps + 4)
        if f is None:
            if len(ego) <= frames:
                return None
            f = len(ego)
        f -= 1
        t_step = f * ctx.dt
        # When a bus that held its speed would reach the crosswalk.
        t_arrive = t_step + (cw_enter - front[f]) / max(float(speed[f]), 1.0)
        starts = t_step + late["stagger"]
        pace = (1.0 + late["depth"]) / np.maximum(t_arrive - starts, 0.3)
        final = replace(scene, agents=list(scene.agents), cue=None, cue_frames=0)
        final.agents.extend(
            walkers_at_times(
                ctx,
                idx,
                starts,
                np.clip(pace, 0.8, 3.0),
                np.ones(n_late, bool),
                late["lateral"],
                role="late_pedestrian",
                appear=starts - 0.3,
            )
        )
        return final

    scene.cue, scene.cue_frames = cue, frames
    return scene


def slow_lead_guardrail(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """Cones at the guardrail leave one way past: a small, precise offset away from the rail.

    On the guardrail stretch a short works zone (12-24 m of cones every 3 m, a two-cone
    taper) stands at the rail and reaches 0.55-0.8 m into the bus's lane: the bus on the lane
    centre hits them (its 2.55 m in a 3.2-3.4 m lane leave ~0.3 m each side), about a metre
    away from the rail it passes with >= 0.5 m to spare, and the neighbouring lane (or the
    oncoming one) may hold traffic, so it is not a lane change either. A slow van or truck
    (1.5-4 m/s) drives 15-35 m beyond the works: after the cones the bus must settle back and
    follow it. Why it is decisive: in nominal driving nothing stands in the bus's own lane
    off its centre line, so the learner has never needed a lateral offset; clipping the cones
    is an object collision (two of them zero the score), swerving into the rail leaves the
    drivable area.
    """
    place = _place(ctx)
    ref = ctx.reference
    ego_s = place.s - float(rng.uniform(20.0, 40.0))
    v = _speed_limit_at(ctx, ego_s) * float(rng.uniform(0.55, 0.75))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    zone_s = place.s + float(rng.uniform(20.0, 40.0))
    zone_len = float(rng.uniform(12.0, 24.0))
    protrude = float(rng.uniform(0.55, 0.8))
    i = int(np.clip(np.searchsorted(ref.s, zone_s), 0, len(ref.s) - 1))
    lane = ctx.road_map.lane(ref.lane_ids[int(ref.lane_index[i])])
    # The rail's side (+1 left, -1 right) and the lane's half width there.
    side = 1.0 if bool(ref.guardrail_left[i]) and not bool(ref.guardrail_right[i]) else -1.0
    half = lane.width / 2.0
    cone_s = np.arange(zone_s, zone_s + zone_len, 3.0)
    reach = np.full(len(cone_s), protrude)
    reach[:2] = np.minimum(reach[:2], [0.5, 0.55])  # the taper
    for s, r in zip(cone_s, reach, strict=True):
        d = side * (half - r + CONE_SIZE[1] / 2.0)  # the cone's inner edge r into the lane
        xy = route_offset_xy(ctx, np.array([s]), np.array([d]))[0]
        _, yaw = route_pose(ref, float(s))
        scene.agents.append(
            static_object(xy, yaw, ctx.num_frames, size=CONE_SIZE, role="works_cone")
        )
    lead_s = zone_s + zone_len + float(rng.uniform(15.0, 35.0))
    v_lead = float(rng.uniform(1.5, 4.0))
    path = route_path(ctx, lead_s)
    size = VAN_SIZE if rng.random() < 0.5 else (8.0, 2.5)  # a van or a slow truck
    scene.agents.append(
        AgentInit(kind=0, size=size, path=path, v0=v_lead, desired_speed=v_lead, role="lead")
    )
    background_traffic(ctx, scene, rng, keep_route_clear=(ego_s - 5.0, lead_s + 40.0))
    return scene


CUT_IN_HEADWAY = (0.3, 0.6)  # s, bus front to the cutter's rear / bus speed, at the lane line


def cut_in(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """A car overtakes in the adjacent lane, cuts in at < 1 s headway and brakes.

    The car comes up beside the bus 0.5-2 m/s faster, changes lanes in 2-3 s (smoothstep
    lateral profile, open loop: it does not wait for the bus) and crosses the lane line
    0.8-2.2 s after "now", when the gap from the bus's front bumper to its rear is
    ``CUT_IN_HEADWAY`` (0.3-0.6 s) of the bus's speed, placed against the expert's own
    approach (the probe); 0-0.5 s later it brakes at 3-4 m/s^2 to 20-45 % of the bus's speed
    (a turn, a queue ahead) and holds that. The signals ahead are held green. Why it is
    decisive: nominal traffic never changes lanes, let alone into a gap of a few metres that
    then closes, so a planner that waits for the car to settle before braking runs into its
    back (an at-fault front collision).
    """
    place = _place(ctx)
    ego_s = place.s + float(rng.uniform(0.0, 10.0))
    v = _speed_limit_at(ctx, ego_s) * float(rng.uniform(0.6, 0.8))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=[])
    lateral = _cut_in_lateral(ctx, place)
    if lateral is None:
        raise _unavailable(ctx, _cut_in_problem(ctx, place))
    draws = {
        "dv": float(rng.uniform(0.5, 2.0)),
        "headway": float(rng.uniform(*CUT_IN_HEADWAY)),
        "change": float(rng.uniform(2.0, 3.0)),  # s of lateral motion
        "cross": float(rng.uniform(0.8, 2.2)),  # s after "now" it crosses the lane line
        "brake_after": float(rng.uniform(0.0, 0.5)),
        "decel": float(rng.uniform(3.0, 4.0)),
        "slow_to": float(rng.uniform(0.2, 0.45)),
    }
    keep_out = corridor_boxes(ctx, ego_s - 20.0, ego_s + 200.0, lateral, 2.6)
    _green_ahead(ctx, scene, ego_s, ego_s + 120.0, ctx.num_frames)
    background_traffic(
        ctx, scene, rng, keep_route_clear=(ego_s - 5.0, ego_s + 80.0), keep_out=keep_out
    )

    def cue(ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, scene.ego_s)
        speed = ego[:, 3]
        t = np.arange(ctx.num_frames) * ctx.dt
        f_x = ctx.history_steps + round(draws["cross"] / ctx.dt)
        if len(ego) <= f_x:
            return None
        t_x = f_x * ctx.dt
        v_bus = float(speed[f_x])
        v_c = float(speed[ctx.history_steps]) + draws["dv"]
        centre_x = front[f_x] + draws["headway"] * v_bus + CAR_SIZE[0] / 2.0
        dist, _ = speed_profile(
            t, v_c, t_x + draws["brake_after"], draws["decel"], draws["slow_to"] * v_bus
        )
        s = centre_x - v_c * t_x + dist
        d = lateral * (1.0 - smoothstep((t - (t_x - draws["change"] / 2.0)) / draws["change"]))
        car = scripted_vehicle(route_offset_xy(ctx, s, d), CAR_SIZE, role="cut_in", dt=ctx.dt)
        final = replace(scene, agents=[*scene.agents, car], cue=None, cue_frames=0)
        return final

    scene.cue, scene.cue_frames = cue, ctx.history_steps + 23
    return scene


def bus_stop_departure(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """Leaving the stop, a car that overtook the standing bus pulls in just in front of it.

    The bus stands at the stop through the history; 1-3 passengers who got off cross in
    front of it around "now"; 1-2 cars come up behind it in its lane. The cue: a car
    overtaking in the lane to the left (the neighbouring or the oncoming one) at 8-11 m/s
    swings back into the bus's lane when the bus, moving off, has reached 0.8-2 m/s (the
    expert's own departure, from the probe; in the final log the expert, seeing the car
    coming, has held back to under 1 m/s), its rear 3-6 m ahead of the bus's front, and
    0.2 s later brakes at 2.5-3.5 m/s^2 to 0-2 m/s (it is turning off, or looking for a
    space). Why it is decisive: every departure in the data is "wait for the passengers, then
    go"; this one needs a second look and a stop just after moving off, or the bus drives
    into the car.
    """
    place = _place(ctx)
    ego_s = place.s
    ref = ctx.reference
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
    draws = {
        "v": float(rng.uniform(8.0, 11.0)),
        "moving": float(rng.uniform(0.8, 2.0)),  # m/s of the departing bus at the cut-in
        "gap": float(rng.uniform(3.0, 6.0)),
        "change": float(rng.uniform(1.8, 2.6)),
        "decel": float(rng.uniform(2.5, 3.5)),
        "slow_to": float(rng.uniform(0.0, 2.0)),
    }
    lateral = _overtaking_lateral(ctx, place)
    if lateral is None:
        raise _unavailable(ctx, _bus_stop_problem(ctx, place))
    keep_out = corridor_boxes(ctx, ego_s - 120.0, ego_s + 60.0, lateral, 2.6)
    _green_ahead(ctx, scene, ego_s, ego_s + 60.0, ctx.num_frames)
    background_traffic(
        ctx, scene, rng, keep_route_clear=(ego_s - 80.0, ego_s + 30.0), keep_out=keep_out
    )
    frames = ctx.history_steps + 70

    def cue(ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, scene.ego_s)
        speed = ego[:, 3]
        t = np.arange(ctx.num_frames) * ctx.dt
        # It pulls in once the bus is moving off at ``moving`` m/s (or at the window's end).
        f_x = first_frame(speed >= draws["moving"], ctx.history_steps)
        if f_x is None:
            if len(ego) <= frames:
                return None
            f_x = len(ego) - 1
        t_x = f_x * ctx.dt
        centre_x = front[f_x] + draws["gap"] + CAR_SIZE[0] / 2.0
        # Near the route's start it comes from the map's edge: no faster than the room allows.
        edge = float(ref.s[0]) + 5.0
        v_o = min(draws["v"], (centre_x - edge) / max(t_x, 0.1))
        slow = v_o < 5.0
        if slow:  # no room to come up at 5 m/s or more: it enters at the edge, unseen before
            v_o = min(draws["v"], 5.0)
        dist, _ = speed_profile(t, v_o, t_x + 0.2, draws["decel"], draws["slow_to"])
        s = centre_x - v_o * t_x + dist
        d = lateral * (1.0 - smoothstep((t - (t_x - draws["change"] / 2.0)) / draws["change"]))
        car = scripted_vehicle(route_offset_xy(ctx, s, d), CAR_SIZE, role="overtaker", dt=ctx.dt)
        if slow:
            car.script_valid = s >= edge
        return replace(scene, agents=[*scene.agents, car], cue=None, cue_frames=0)

    scene.cue, scene.cue_frames = cue, frames
    return scene


def _overtaking_lateral(ctx: SceneContext, place: RoutePlace) -> float | None:
    """The bus stop's overtaking lane (m, + left): the left neighbour's offset, else one lane
    width to the left where the road is wide enough all along; None without one."""
    ref = ctx.reference
    ego_s = place.s
    i = min(int(np.searchsorted(ref.s, ego_s)), len(ref.s) - 1)
    lane_w = ctx.road_map.lane(ref.lane_ids[int(ref.lane_index[i])]).width
    lateral = lane_offset(
        ctx, _left_neighbours(ctx, ego_s - 100.0, ego_s + 60.0), ego_s - 100.0, ego_s + 60.0
    )
    span = (ref.s >= ego_s - 100.0) & (ref.s <= ego_s + 60.0)
    if lateral is None and np.all(ref.left_clearance[span] >= lane_w + 1.2):
        lateral = lane_w
    return lateral


def _left_neighbours(ctx: SceneContext, s0: float, s1: float) -> list[str]:
    """Left same-direction neighbours of the route's lanes between ``s0`` and ``s1``."""
    ref = ctx.reference
    sel = (ref.s >= s0) & (ref.s <= s1)
    out = []
    for k in sorted(set(ref.lane_index[sel].tolist())):
        nb = ctx.road_map.lane(ref.lane_ids[k]).left_neighbor
        if nb and nb in ctx.road_map.lanes and nb not in out:
            out.append(nb)
    return out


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


# ---------------------------------------------------------------------------------------------
# Can a place hold its cue? A template that cannot place its decisive cue raises
# ``CueUnavailable`` instead of returning a scene that is a hotspot by name only; the split
# skips such places with the reason (``cue_problem``, the same conditions the templates use).


class CueUnavailable(UserFacingError, ValueError):
    """A hotspot template cannot place its decisive cue at this place (the message says why)."""


def _where(ctx: SceneContext) -> str:
    return f"route {ctx.route.name!r} place {_place(ctx).name!r}: "


def _unavailable(ctx: SceneContext, reason: str | None) -> CueUnavailable:
    return CueUnavailable(_where(ctx) + (reason or "its cue cannot be placed"))


def _red_light_link(ctx: SceneContext, place: RoutePlace) -> TrafficLightLink | None:
    """The signal link that governs the route's stop line nearest to ``place`` (with a
    green -> yellow change in its program), or None."""
    _, lane = _stop_line_near(ctx, place.s)
    link = ctx.road_map.lane(lane).traffic_light if lane else None
    if link is None or link.group_id not in ctx.road_map.lights:
        return None
    group = ctx.road_map.lights[link.group_id]
    try:
        onset_offset(group, link.index, 0.0, LIGHT_GREEN, LIGHT_YELLOW)
    except ValueError:
        return None
    return link


def _red_light_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    if _red_light_link(ctx, place) is not None:
        return None
    line_s, lane = _stop_line_near(ctx, place.s)
    if not lane:
        return f"no signalled stop line on the route near {place.s:.0f} m"
    return f"the signal of {lane!r} (stop line at {line_s:.0f} m) never turns green to yellow"


def _crossing_span(ctx: SceneContext, place: RoutePlace) -> tuple[float, float]:
    """Route arc lengths where the route enters and leaves the crosswalk at ``place``."""
    ref = ctx.reference
    if not len(ref.crosswalk_s):
        return place.s, place.s + 4.0
    k = int(np.argmin(np.abs(ref.crosswalk_s.min(1) - place.s)))
    return float(ref.crosswalk_s[k].min()), float(ref.crosswalk_s[k].max())


def _dense_crossing_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    enter, leave = _crossing_span(ctx, place)
    if route_crosswalk(ctx, enter, leave) is not None:
        return None
    return f"the route crosses no crosswalk between {enter:.0f} and {leave:.0f} m"


def _cut_in_lateral(ctx: SceneContext, place: RoutePlace) -> float | None:
    """Offset (m, + left) of the lane the car cuts in from, over 150 m from ``place``."""
    return lane_offset(ctx, place.lane_ids, place.s, place.s + 150.0)


def _cut_in_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    if _cut_in_lateral(ctx, place) is not None:
        return None
    lanes = ", ".join(place.lane_ids) or "none"
    return (
        f"no lane to cut in from (of {lanes}) runs 1.5-6 m beside the route between "
        f"{place.s:.0f} and {place.s + 150.0:.0f} m"
    )


def _bus_stop_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    if _overtaking_lateral(ctx, place) is not None:
        return None
    return (
        f"no lane to overtake the standing bus in: no left neighbour 1.5-6 m off and the road "
        f"is not a lane wider on the left between {place.s - 100.0:.0f} and {place.s + 60.0:.0f} m"
    )


def _unprotected_left_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    import shapely

    route_line = shapely.LineString(ctx.reference.xy)
    for lid in place.lane_ids:
        lane = ctx.road_map.lanes.get(lid)
        if lane is None or not lane.is_connector or lane.turn != "straight":
            continue
        if not shapely.LineString(lane.centerline).intersects(route_line):
            continue
        # Whether an approach exists does not depend on the draws (only the exit walk does).
        if path_through(ctx, lid, 300.0, np.random.default_rng(0)) is not None:
            return None
    return "no oncoming straight connector with an approach crosses the route"


_CUE_PROBLEMS: dict[str, Callable[[SceneContext, RoutePlace], str | None]] = {
    RED_LIGHT: _red_light_problem,
    UNPROTECTED_LEFT: _unprotected_left_problem,
    DENSE_CROSSING: _dense_crossing_problem,
    CUT_IN: _cut_in_problem,
    BUS_STOP_DEPARTURE: _bus_stop_problem,
}


def cue_problem(ctx: SceneContext) -> str | None:
    """Why the hotspot template of ``ctx.place`` cannot place its decisive cue there, or None
    (it can, for every seed). Nominal scenes and the guardrail's cones always can."""
    place = _place(ctx)
    check = _CUE_PROBLEMS.get(place.kind)
    return None if check is None else check(ctx, place)


# The role of the agent that is each hotspot's decisive cue (the red light's cue is the
# light itself: its yellow onset).
CUE_ROLES: dict[str, str] = {
    UNPROTECTED_LEFT: "speeding_oncoming",
    DENSE_CROSSING: "late_pedestrian",
    SLOW_LEAD_GUARDRAIL: "works_cone",
    CUT_IN: "cut_in",
    BUS_STOP_DEPARTURE: "overtaker",
}


def scene_holds_cue(kind: str, scene: Scene) -> bool:
    """Whether a final scene (its cue placed) of template ``kind`` holds its decisive cue."""
    if kind == NOMINAL:
        return True
    if kind == RED_LIGHT:
        return any(LIGHT_YELLOW in w.states for w in scene.light_wishes)
    role = CUE_ROLES[kind]
    return any(a.role == role for a in scene.agents)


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
