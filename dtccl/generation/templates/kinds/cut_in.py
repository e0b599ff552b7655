"""The cut-in: a car overtakes in the adjacent lane, cuts in at < 1 s headway and brakes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl.generation.templates.background import background_traffic
from dtccl.generation.templates.context import SceneContext, frame_times, hotspot_place, unavailable
from dtccl.generation.templates.cues import bus_front_s, scripted_vehicle, smoothstep, speed_profile
from dtccl.generation.templates.route import (
    corridor_boxes,
    lane_offset,
    route_offset_xy,
    speed_limit_at,
)
from dtccl.generation.templates.scene import Scene, green_ahead
from dtccl.generation.traffic import CAR_SIZE
from dtccl.geometry import FloatArray
from dtccl.world.routes.types import RoutePlace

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
    place = hotspot_place(ctx)
    ego_s = place.s + float(rng.uniform(0.0, 10.0))
    v = speed_limit_at(ctx, ego_s) * float(rng.uniform(0.6, 0.8))
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=())
    lateral = cut_in_lateral(ctx, place)
    if lateral is None:
        raise unavailable(ctx, cut_in_problem(ctx, place))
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
    scene = green_ahead(ctx, scene, ego_s, ego_s + 120.0, ctx.num_frames)
    scene = background_traffic(
        ctx, scene, rng, keep_route_clear=(ego_s - 5.0, ego_s + 80.0), keep_out=keep_out
    )

    def cue(base: Scene, ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, base.ego_s)
        speed = ego[:, 3]
        t = frame_times(ctx)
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
        return replace(base, agents=(*base.agents, car), place_cue=None, cue_frames=0)

    return replace(scene, place_cue=cue, cue_frames=ctx.history_steps + 23)


def cut_in_lateral(ctx: SceneContext, place: RoutePlace) -> float | None:
    """Offset (m, + left) of the lane the car cuts in from, over 150 m from ``place``."""
    return lane_offset(ctx, place.lane_ids, place.s, place.s + 150.0)


def cut_in_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    """Why the cut-in cannot be placed at ``place`` (None: it can)."""
    if cut_in_lateral(ctx, place) is not None:
        return None
    lanes = ", ".join(place.lane_ids) or "none"
    return (
        f"no lane to cut in from (of {lanes}) runs 1.5-6 m beside the route between "
        f"{place.s:.0f} and {place.s + 150.0:.0f} m"
    )
