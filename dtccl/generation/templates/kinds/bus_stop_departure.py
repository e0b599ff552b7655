"""The bus stop departure: leaving the stop, a car that overtook the standing bus pulls in
just in front of it and brakes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl.generation.templates.background import background_traffic, place_vehicle
from dtccl.generation.templates.context import SceneContext, frame_times, hotspot_place, unavailable
from dtccl.generation.templates.cues import (
    bus_front_s,
    first_frame,
    scripted_vehicle,
    smoothstep,
    speed_profile,
)
from dtccl.generation.templates.route import (
    corridor_boxes,
    ego_box,
    lane_offset,
    route_offset_xy,
    route_path,
    route_pose,
    speed_limit_at,
)
from dtccl.generation.templates.scene import Scene, green_ahead
from dtccl.generation.traffic import CAR_SIZE, AgentInit, scripted_walker
from dtccl.geometry import FloatArray
from dtccl.world.routes.types import RoutePlace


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
    place = hotspot_place(ctx)
    ego_s = place.s
    ref = ctx.reference
    agents: list[AgentInit] = []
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
        agents.append(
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
        v_b = speed_limit_at(ctx, ego_s) * float(rng.uniform(0.7, 0.95))
        agent = AgentInit(
            kind=0, size=(4.6, 1.9), path=path, v0=v_b, desired_speed=v_b, role="follower"
        )
        place_vehicle(agent, boxes, agents, margin=2.0)
    draws = {
        "v": float(rng.uniform(8.0, 11.0)),
        "moving": float(rng.uniform(0.8, 2.0)),  # m/s of the departing bus at the cut-in
        "gap": float(rng.uniform(3.0, 6.0)),
        "change": float(rng.uniform(1.8, 2.6)),
        "decel": float(rng.uniform(2.5, 3.5)),
        "slow_to": float(rng.uniform(0.0, 2.0)),
    }
    lateral = overtaking_lateral(ctx, place)
    if lateral is None:
        raise unavailable(ctx, bus_stop_problem(ctx, place))
    keep_out = corridor_boxes(ctx, ego_s - 120.0, ego_s + 60.0, lateral, 2.6)
    scene = Scene(ego_s=ego_s, ego_speed=0.0, agents=tuple(agents), hold_frames=ctx.history_steps)
    scene = green_ahead(ctx, scene, ego_s, ego_s + 60.0, ctx.num_frames)
    scene = background_traffic(
        ctx, scene, rng, keep_route_clear=(ego_s - 80.0, ego_s + 30.0), keep_out=keep_out
    )
    frames = ctx.history_steps + 70

    def cue(base: Scene, ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, base.ego_s)
        speed = ego[:, 3]
        t = frame_times(ctx)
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
        car = scripted_vehicle(
            route_offset_xy(ctx, s, d),
            CAR_SIZE,
            role="overtaker",
            valid=s >= edge if slow else None,
            dt=ctx.dt,
        )
        return replace(base, agents=(*base.agents, car), place_cue=None, cue_frames=0)

    return replace(scene, place_cue=cue, cue_frames=frames)


def overtaking_lateral(ctx: SceneContext, place: RoutePlace) -> float | None:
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


def bus_stop_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    """Why the bus stop departure cannot be placed at ``place`` (None: it can)."""
    if overtaking_lateral(ctx, place) is not None:
        return None
    return (
        f"no lane to overtake the standing bus in: no left neighbour 1.5-6 m off and the road "
        f"is not a lane wider on the left between {place.s - 100.0:.0f} and {place.s + 60.0:.0f} m"
    )
