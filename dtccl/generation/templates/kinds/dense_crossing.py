"""The dense crossing: a crowd has just crossed; the stragglers step out when the bus can
only just stop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl.generation.templates.background import background_traffic
from dtccl.generation.templates.context import SceneContext, hotspot_place, unavailable
from dtccl.generation.templates.crosswalks import route_crosswalk, walkers_at_times
from dtccl.generation.templates.cues import bus_front_s, first_frame, required_decel
from dtccl.generation.templates.route import approach_start, speed_limit_at
from dtccl.generation.templates.scene import Scene, green_ahead
from dtccl.geometry import FloatArray
from dtccl.world.routes.types import RoutePlace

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
    place = hotspot_place(ctx)
    cw_enter, cw_exit = crossing_span(ctx, place)
    run_up = float(rng.uniform(55.0, 75.0))  # front bumper to the crosswalk at frame 0
    v = speed_limit_at(ctx, cw_enter - run_up) * float(rng.uniform(0.65, 0.85))
    a_stop = float(rng.uniform(*DENSE_CROSSING_STOP_DECEL))
    ego_s, v = approach_start(ctx, cw_enter, run_up, v, a_stop, margin=1.0)
    scene = Scene(ego_s=ego_s, ego_speed=v, agents=())
    idx = route_crosswalk(ctx, cw_enter, cw_exit)
    if idx is None:
        raise unavailable(ctx, dense_crossing_problem(ctx, place))
    n_crowd = int(rng.integers(6, 13))
    crowd_start = rng.uniform(-8.0, -5.0, size=n_crowd)
    crowd_speed = rng.uniform(1.1, 1.5, size=n_crowd)
    crowd_lateral = rng.uniform(-0.7, 0.7, size=n_crowd)
    n_late = int(rng.integers(2, 5))
    late_stagger = np.concatenate([[0.0], rng.uniform(0.0, 0.4, size=n_late - 1)])
    late_depth = rng.uniform(0.8, 2.6, size=n_late)  # m from the kerb when the bus arrives
    late_lateral = rng.uniform(-0.7, 0.7, size=n_late)
    frames = ctx.history_steps + 55
    scene = green_ahead(ctx, scene, ego_s, cw_exit + 10.0, frames + 40)
    crowd = walkers_at_times(
        ctx,
        idx,
        crowd_start,
        crowd_speed,
        np.ones(n_crowd, bool),
        crowd_lateral,
        role="pedestrian_crowd",
    )
    scene = replace(scene, agents=(*scene.agents, *crowd))
    # Nobody else on that crosswalk: the crowd and the stragglers are the scene.
    scene = background_traffic(
        ctx, scene, rng, density=float(rng.uniform(0.5, 2.0)), skip_crosswalks=(idx,)
    )

    def cue(base: Scene, ego: FloatArray) -> Scene | None:
        front = bus_front_s(ctx, ego, base.ego_s)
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
        starts = t_step + late_stagger
        pace = (1.0 + late_depth) / np.maximum(t_arrive - starts, 0.3)
        late = walkers_at_times(
            ctx,
            idx,
            starts,
            np.clip(pace, 0.8, 3.0),
            np.ones(n_late, bool),
            late_lateral,
            role="late_pedestrian",
            appear=starts - 0.3,
        )
        return replace(base, agents=(*base.agents, *late), place_cue=None, cue_frames=0)

    return replace(scene, place_cue=cue, cue_frames=frames)


def crossing_span(ctx: SceneContext, place: RoutePlace) -> tuple[float, float]:
    """Route arc lengths where the route enters and leaves the crosswalk at ``place``."""
    ref = ctx.reference
    if not len(ref.crosswalk_s):
        return place.s, place.s + 4.0
    k = int(np.argmin(np.abs(ref.crosswalk_s.min(1) - place.s)))
    return float(ref.crosswalk_s[k].min()), float(ref.crosswalk_s[k].max())


def dense_crossing_problem(ctx: SceneContext, place: RoutePlace) -> str | None:
    """Why the dense crossing cannot be placed at ``place`` (None: it can)."""
    enter, leave = crossing_span(ctx, place)
    if route_crosswalk(ctx, enter, leave) is not None:
        return None
    return f"the route crosses no crosswalk between {enter:.0f} and {leave:.0f} m"
