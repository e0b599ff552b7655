"""What a template sees (``SceneContext``), and what it raises when a place cannot hold its
decisive cue (``CueUnavailable``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.errors import UserFacingError
from dtccl.geometry import FloatArray
from dtccl.vehicle import VehicleParams
from dtccl.world.map.types import RoadMap
from dtccl.world.routes.types import BusRoute, RoutePlace, RouteReference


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


def frame_times(ctx: SceneContext) -> FloatArray:
    """Scenario time (s) of every frame ``(num_frames,)``, frame 0 at 0."""
    return np.arange(ctx.num_frames, dtype=np.float64) * ctx.dt


def hotspot_place(ctx: SceneContext) -> RoutePlace:
    """The place a hotspot template is bound to (ValueError without one)."""
    if ctx.place is None:
        raise ValueError(f"route {ctx.route.name!r}: a hotspot template needs a place")
    return ctx.place


# ---------------------------------------------------------------------------------------------
# Can a place hold its cue? A template that cannot place its decisive cue raises
# ``CueUnavailable`` instead of returning a scene that is a hotspot by name only; the split
# skips such places with the reason (``cue_problem``, the same conditions the templates use).


class CueUnavailable(UserFacingError, ValueError):
    """A hotspot template cannot place its decisive cue at this place (the message says why)."""


def unavailable(ctx: SceneContext, reason: str | None) -> CueUnavailable:
    """``CueUnavailable`` at ``ctx``'s place, for ``reason``."""
    return CueUnavailable(_where(ctx) + (reason or "its cue cannot be placed"))


def _where(ctx: SceneContext) -> str:
    return f"route {ctx.route.name!r} place {hotspot_place(ctx).name!r}: "
