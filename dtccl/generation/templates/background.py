"""Background traffic of the templates: IDM vehicles on the lanes around the route window,
pedestrians at the crosswalks and now and then mid-block, parked vehicles and cones; and
placing a vehicle where it does not overlap what is there."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import replace

import numpy as np

from dtccl.generation.templates.context import SceneContext
from dtccl.generation.templates.crosswalks import nearby_crosswalks, walkers_on_crosswalk
from dtccl.generation.templates.route import ego_box, route_lane_starts, route_pose
from dtccl.generation.templates.scene import Scene
from dtccl.generation.traffic import (
    CAR_SIZE,
    CONE_SIZE,
    AgentInit,
    footprint_of,
    lane_point,
    overlaps_any,
    scripted_walker,
    static_object,
    vehicle_on_lane,
)
from dtccl.geometry import FloatArray
from dtccl.world.map.types import Lane


def place_vehicle(
    agent: AgentInit, boxes: list[FloatArray], agents: list[AgentInit], margin: float = 1.5
) -> bool:
    """Add ``agent`` (a reactive vehicle at the start of its path) to ``agents`` unless its
    footprint (``margin`` m larger) overlaps one of ``boxes``; its box joins ``boxes``."""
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
) -> Scene:
    """``scene`` with IDM vehicles on lanes around the route window and pedestrians at
    crosswalks added.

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
            if a.script_xy is not None and a.script_yaw is not None
        ]
        + [footprint_of(a.path.xy[0], 0.0, a.size, 1.5) for a in scene.agents if a.path is not None]
        + list(keep_out)
    )
    agents = list(scene.agents)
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
            place_vehicle(agent, boxes, agents)
    # Pedestrians: a few at the crosswalks near the route.
    for idx in nearby_crosswalks(ctx, s0 - 20, s0 + 200, 40.0):
        if rng.random() < 0.45 and idx not in skip_crosswalks:
            agents.extend(
                walkers_on_crosswalk(ctx, idx, int(rng.integers(1, 3)), rng, arrive_s=(0.0, 14.0))
            )
    # Some pedestrians do not use a crosswalk.
    if rng.random() < 0.15:
        jaywalker = _jaywalker(ctx, s0, rng)
        if jaywalker is not None:
            agents.append(jaywalker)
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
            _place_static(ctx, agents, boxes, lane, rng, size=CAR_SIZE, role="parked")
    if others and rng.random() < 0.15:
        lane = ctx.road_map.lanes[others[int(rng.integers(len(others)))]]
        for _ in range(int(rng.integers(2, 5))):
            _place_static(ctx, agents, boxes, lane, rng, size=CONE_SIZE, role="cone")
    return replace(scene, agents=tuple(agents))


def _place_static(
    ctx: SceneContext,
    agents: list[AgentInit],
    boxes: list[FloatArray],
    lane: Lane,
    rng: np.random.Generator,
    *,
    size: tuple[float, float],
    role: str,
) -> None:
    """A static object at the right edge of ``lane``, half on the lane, half on the kerb,
    added to ``agents`` where it does not overlap one of ``boxes``."""
    xy, yaw = lane_point(lane, float(rng.uniform(5.0, lane.length - 5.0)))
    right = np.array([np.sin(yaw), -np.cos(yaw)])
    xy = xy + right * (lane.width / 2.0 - size[1] / 2.0 + 0.3)
    box = footprint_of(xy, yaw, size, 0.5)
    if overlaps_any(box, boxes):
        return
    boxes.append(box)
    agents.append(static_object(xy, yaw, ctx.num_frames, size=size, role=role))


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


def place_on_path(agent: AgentInit, boxes: list[FloatArray], agents: list[AgentInit]) -> bool:
    """``place_vehicle`` for a reactive vehicle that starts ``agent.s0`` m along its path."""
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


def start_boxes(agents: Sequence[AgentInit]) -> list[FloatArray]:
    """Footprints of ``agents`` at frame 0."""
    from dtccl.sim.agents import path_pose

    out = []
    for a in agents:
        if a.script_xy is not None and a.script_yaw is not None:
            out.append(footprint_of(a.script_xy[0], float(a.script_yaw[0]), a.size))
        elif a.path is not None:
            pts = a.path.xy
            (xy,), (yaw,) = path_pose(pts[None], np.array([len(pts)]), np.array([a.s0]))
            out.append(footprint_of(xy, float(yaw), a.size))
    return out
