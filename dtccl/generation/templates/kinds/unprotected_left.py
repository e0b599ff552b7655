"""The unprotected left: a permissive left on a green, oncoming traffic, and a speeding car
that makes the gap behind it shorter than it looks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl.generation.templates.background import background_traffic, place_vehicle
from dtccl.generation.templates.context import SceneContext, frame_times, hotspot_place, unavailable
from dtccl.generation.templates.cues import scripted_vehicle, speed_profile, vehicle_before_lane_end
from dtccl.generation.templates.route import ego_box, speed_limit_at
from dtccl.generation.templates.scene import LightWish, Scene
from dtccl.generation.templates.signals import path_through
from dtccl.generation.traffic import CAR_SIZE, AgentInit, footprint_of, overlaps_any
from dtccl.geometry import FloatArray, interpolate_polyline, polyline_lengths
from dtccl.world.map.types import LIGHT_GREEN
from dtccl.world.routes.types import RoutePlace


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
    place = hotspot_place(ctx)
    ego_s = place.s - float(rng.uniform(30.0, 50.0))
    v = min(speed_limit_at(ctx, ego_s), float(rng.uniform(5.0, 8.0)))
    k = int(np.argmin(np.abs(ctx.reference.stop_s - place.s))) if len(ctx.reference.stop_s) else -1
    lane = ctx.reference.stop_light_lane[k] if k >= 0 else ""
    wishes: tuple[LightWish, ...] = ()
    if lane:
        wishes = (LightWish(lane, (LIGHT_GREEN,), ctx.history_steps, ctx.num_frames - 20),)
    t_arrive = (place.s - ego_s) / max(v, 1.0)
    boxes: list[FloatArray] = [ego_box(ctx, ego_s, 3.0)]
    agents: list[AgentInit] = []
    oncoming = [lid for lid in place.lane_ids if lid in ctx.road_map.lanes]
    last: tuple[int, float] | None = None  # (index into oncoming, arrival time) of the last car
    for j in range(int(rng.integers(2, 5))):
        if not oncoming:
            break
        lid = oncoming[j % len(oncoming)]
        v_o = float(rng.uniform(7.0, 11.0))
        lead_time = t_arrive + float(rng.uniform(-1.5, 5.0)) + 2.5 * j
        agent = vehicle_before_lane_end(
            ctx, lid, v_o * max(lead_time, 0.5), v_o, rng, role="oncoming"
        )
        if agent is not None and place_vehicle(agent, boxes, agents, margin=2.0):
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
        raise unavailable(ctx, "no oncoming straight connector carries a speeder")
    assert fast.script_xy is not None and fast.script_yaw is not None
    assert fast.script_valid is not None
    box = footprint_of(fast.script_xy[0], float(fast.script_yaw[0]), CAR_SIZE, 2.0)
    if fast.script_valid[0] and overlaps_any(box, boxes):
        # The cue goes in; regular oncoming cars in its way at frame 0 make room
        # (``boxes[1 + k]`` is ``agents[k]``'s, ``boxes[0]`` the bus's).
        if overlaps_any(box, boxes[:1]):
            raise unavailable(ctx, "the speeder would start on the bus")
        keep = [k for k in range(len(agents)) if not overlaps_any(box, [boxes[1 + k]])]
        agents = [agents[k] for k in keep]
        boxes[1:] = [boxes[1 + k] for k in keep]
    boxes.append(box)
    agents.append(fast)
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=tuple(agents), light_wishes=wishes)
    return background_traffic(ctx, scene, rng, density=float(rng.uniform(0.5, 1.5)))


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
    t = frame_times(ctx)
    dist, _ = speed_profile(t, speed, t_cross + 25.0 / speed, 2.5, 0.8 * limit)
    s = np.clip(start + dist, 0.0, path.length - 0.5)
    xy, _ = interpolate_polyline(path.xy, polyline_lengths(path.xy), s)
    valid = (start + dist >= 0.0) & (s < path.length - 1.0)
    car = scripted_vehicle(xy, CAR_SIZE, role="speeding_oncoming", valid=valid, dt=ctx.dt)
    assert car.script_speed is not None
    return replace(car, script_speed=np.where(start + dist >= 0.0, car.script_speed, speed))


def unprotected_left_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    """Why the unprotected left cannot be placed at ``place`` (None: it can)."""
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
