"""The red light: the route's signal turns yellow inside the dilemma zone, and the cross
traffic its red releases (or pedestrians on their walk) punishes a bus that holds on."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dtccl.generation.templates.background import background_traffic, place_on_path, start_boxes
from dtccl.generation.templates.context import SceneContext, frame_times, hotspot_place, unavailable
from dtccl.generation.templates.crosswalks import nearby_crosswalks, walkers_at_times
from dtccl.generation.templates.cues import bus_front_s, first_frame, required_decel
from dtccl.generation.templates.route import (
    approach_start,
    ego_box,
    speed_limit_at,
    stop_line_near,
)
from dtccl.generation.templates.scene import LightWish, Scene
from dtccl.generation.templates.signals import (
    SignalConflict,
    idm_arrival_times,
    link_states_at,
    onset_offset,
    path_through,
    signal_conflicts,
)
from dtccl.generation.traffic import CAR_SIZE, AgentInit, LanePath
from dtccl.geometry import FloatArray
from dtccl.world.map.types import (
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_YELLOW,
    TrafficLightGroup,
    TrafficLightLink,
)
from dtccl.world.routes.types import RoutePlace
from dtccl.world.scenes.types import AGENT_VEHICLE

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
    place = hotspot_place(ctx)
    line_s, lane = stop_line_near(ctx, place.s)
    v = speed_limit_at(ctx, line_s - 60.0) * float(rng.uniform(0.8, 0.95))
    run_up = float(rng.uniform(55.0, 80.0))  # front bumper to the line at frame 0
    a_stop = float(rng.uniform(*RED_LIGHT_STOP_DECEL))
    ego_s, v = approach_start(ctx, line_s, run_up, v, a_stop, margin=0.5)
    link = red_light_link(ctx, place)
    if link is None:
        raise unavailable(ctx, red_light_problem(ctx, place))
    group = ctx.road_map.lights[link.group_id]
    first = _first_released(ctx, group, link.index, signal_conflicts(ctx, lane, line_s))
    conflict = first[int(rng.integers(len(first)))] if first else None
    through = path_through(ctx, conflict.lane_id, 260.0, rng, group.id) if conflict else None
    cars = int(rng.integers(2, 4))
    draws = _PlatoonDraws(
        lead=float(rng.uniform(-0.8, -0.1)),  # s the first car is ahead of the runner
        gaps=rng.uniform(14.0, 22.0, size=cars - 1),  # m between the platoon's cars
        v_frac=float(rng.uniform(0.9, 1.0)),
    )
    n_ped = int(rng.integers(4, 9))
    ped_delay = rng.uniform(-0.5, 1.0, size=n_ped)
    ped_speed = rng.uniform(1.1, 1.6, size=n_ped)
    ped_right = rng.random(n_ped) < 0.5
    ped_lateral = rng.uniform(-0.7, 0.7, size=n_ped)
    frames = ctx.history_steps + 55
    # The probe: green all through the window in which the light may turn.
    scene = Scene(
        ego_s=ego_s,
        ego_speed=v,
        agents=(),
        light_wishes=(LightWish(lane, (LIGHT_GREEN,), 0, frames + 1),),
    )
    cws = nearby_crosswalks(ctx, line_s - 2.0, line_s + 10.0, 12.0) if conflict is None else []
    approach_lanes: tuple[str, ...] = ()
    if through is not None and conflict is not None:
        lanes = through[0].lane_ids
        approach_lanes = lanes[: lanes.index(conflict.lane_id)]
    scene = background_traffic(
        ctx,
        scene,
        rng,
        keep_route_clear=(ego_s - 5.0, line_s + 15.0),
        keep_lanes_clear=approach_lanes,
    )

    def cue(base: Scene, ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, base.ego_s)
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
        wishes = (LightWish(lane, (LIGHT_YELLOW, LIGHT_RED), f_on, ctx.num_frames, offset=x),)
        t = frame_times(ctx)
        ours = link_states_at(group, link.index, x, t)
        red = np.nonzero((ours == LIGHT_RED) & (t > t_on))[0]
        t_red = float(t[red[0]]) if len(red) else t_on + 3.0
        added: list[AgentInit] = []
        if through is not None and conflict is not None:
            v_on = max(float(speed[f_on]), 1.0)
            t_run = t_on + (conflict.route_s - front[f_on]) / v_on
            added = _cross_platoon(
                ctx, base, group, x, conflict, through, t_run + draws.lead, draws, cars
            )
        elif cws:
            # They walk up to the kerb (appear 1.5 s before they step off): waiting there
            # from the start would slow the approach the cue was placed against.
            starts = t_red + ped_delay
            added = walkers_at_times(
                ctx,
                cws[0],
                starts,
                ped_speed,
                ped_right,
                ped_lateral,
                role="signal_pedestrian",
                appear=np.maximum(starts - 1.5, t_on),
            )
        return replace(
            base,
            agents=(*base.agents, *added),
            light_wishes=wishes,
            place_cue=None,
            cue_frames=0,
        )

    return replace(scene, place_cue=cue, cue_frames=frames)


@dataclass(frozen=True)
class _PlatoonDraws:
    """The cross platoon's random draws (made before the cue is placed)."""

    lead: float  # s the first car's front is at the crossing before a bus that held on
    gaps: FloatArray  # (cars - 1,) m between the platoon's cars
    v_frac: float  # of the approach's speed limit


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
    draws: _PlatoonDraws,
    cars: int,
) -> list[AgentInit]:
    """A platoon on the conflicting approach, its first car's front at the crossing point at
    ``t_target`` (or as early as its light allows), the simulator's IDM throughout: the cars
    placed where they do not overlap ``scene``'s agents (or the bus)."""
    path, entry = through
    t = frame_times(ctx)
    states = link_states_at(group, conflict.index, offset, t)
    stop_line = entry - 0.3  # as ``assemble`` puts it
    length = CAR_SIZE[0]
    approach = ctx.road_map.lane(path.lane_ids[0])
    v_des = max(approach.speed_limit * draws.v_frac, 5.0)
    d_max = stop_line - length / 2.0 - 0.5
    if d_max < 5.0:
        return []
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
        return []
    flying = d0 >= d0[int(np.argmin(arrive))]  # past the earliest arrival: later = farther
    cost = np.where(flying & np.isfinite(arrive), np.abs(arrive - t_target), np.inf)
    s_first = stop_line - d0[int(np.argmin(cost))] - length / 2.0
    boxes = start_boxes(scene.agents) + [ego_box(ctx, scene.ego_s, 2.0)]
    gaps = np.concatenate([[0.0], np.cumsum(draws.gaps)])[:cars]
    placed: list[AgentInit] = []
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
        if not place_on_path(car, boxes, placed) and k == 0:
            break
    return placed


def red_light_link(ctx: SceneContext, place: RoutePlace) -> TrafficLightLink | None:
    """The signal link that governs the route's stop line nearest to ``place`` (with a
    green -> yellow change in its program), or None."""
    _, lane = stop_line_near(ctx, place.s)
    link = ctx.road_map.lane(lane).traffic_light if lane else None
    if link is None or link.group_id not in ctx.road_map.lights:
        return None
    group = ctx.road_map.lights[link.group_id]
    try:
        onset_offset(group, link.index, 0.0, LIGHT_GREEN, LIGHT_YELLOW)
    except ValueError:
        return None
    return link


def red_light_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    """Why the red light cannot be placed at ``place`` (None: it can)."""
    if red_light_link(ctx, place) is not None:
        return None
    line_s, lane = stop_line_near(ctx, place.s)
    if not lane:
        return f"no signalled stop line on the route near {place.s:.0f} m"
    return f"the signal of {lane!r} (stop line at {line_s:.0f} m) never turns green to yellow"
