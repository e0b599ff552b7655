"""The slow lead at the guardrail: cones at the rail leave one way past, a small, precise
offset away from it, then a slow van or truck to follow."""

from __future__ import annotations

import numpy as np

from dtccl.generation.templates.background import background_traffic
from dtccl.generation.templates.context import SceneContext, hotspot_place
from dtccl.generation.templates.route import route_offset_xy, route_path, route_pose, speed_limit_at
from dtccl.generation.templates.scene import Scene
from dtccl.generation.traffic import CONE_SIZE, VAN_SIZE, AgentInit, static_object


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
    place = hotspot_place(ctx)
    ref = ctx.reference
    ego_s = place.s - float(rng.uniform(20.0, 40.0))
    v = speed_limit_at(ctx, ego_s) * float(rng.uniform(0.55, 0.75))
    agents: list[AgentInit] = []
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
        agents.append(static_object(xy, yaw, ctx.num_frames, size=CONE_SIZE, role="works_cone"))
    lead_s = zone_s + zone_len + float(rng.uniform(15.0, 35.0))
    v_lead = float(rng.uniform(1.5, 4.0))
    path = route_path(ctx, lead_s)
    size = VAN_SIZE if rng.random() < 0.5 else (8.0, 2.5)  # a van or a slow truck
    agents.append(
        AgentInit(kind=0, size=size, path=path, v0=v_lead, desired_speed=v_lead, role="lead")
    )
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=tuple(agents))
    return background_traffic(ctx, scene, rng, keep_route_clear=(ego_s - 5.0, lead_s + 40.0))
