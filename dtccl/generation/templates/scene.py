"""What a template returns: the initial conditions of one scenario (``Scene``) and the light
states it needs (``LightWish``); both frozen, edited by ``dataclasses.replace``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from dtccl.generation.templates.context import SceneContext
from dtccl.generation.templates.route import route_pose
from dtccl.generation.traffic import AgentInit
from dtccl.geometry import FloatArray
from dtccl.world.map.types import LIGHT_GREEN


@dataclass(frozen=True)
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


@dataclass(frozen=True)
class Scene:
    """The initial conditions of one scenario (frame 0 = 2 s before "now").

    ``place_cue``: for a hotspot whose decisive cue depends on where the bus is (a light
    turning yellow at a given stopping distance, a cut-in at a given headway), a function of
    this scene (as the generator trimmed it) and the expert's drive of it, ego states
    ``(cue_frames + 1, 6)`` from frame 0 (or fewer: the drive so far), that returns the final
    scene with the cue in place, or None while it cannot tell yet (drive on). The expert
    cannot see the future, so up to the cue it drives the final scene the same way.
    """

    ego_s: float  # route arc length of the rear axle at frame 0
    ego_speed: float
    agents: tuple[AgentInit, ...]
    hold_frames: int = 0  # the bus stands still for these first frames (bus stop)
    light_wishes: tuple[LightWish, ...] = ()
    place_cue: Callable[[Scene, FloatArray], Scene | None] | None = None
    cue_frames: int = 0

    @property
    def cue(self) -> Callable[[FloatArray], Scene | None] | None:
        """``place_cue`` of this very scene: a function of the drive alone (None: no cue)."""
        return None if self.place_cue is None else partial(self.place_cue, self)


def trim_agents(ctx: SceneContext, scene: Scene) -> Scene:
    """``scene`` with only the ``max_agents`` agents nearest to the bus (template roles
    first)."""
    if len(scene.agents) <= ctx.max_agents:
        return scene
    xy, _ = route_pose(ctx.reference, scene.ego_s + 40.0)

    def key(a: AgentInit) -> tuple[int, float]:
        p = agent_start_xy(a)
        return (0 if a.role not in ("traffic", "pedestrian") else 1, float(np.linalg.norm(p - xy)))

    return replace(scene, agents=tuple(sorted(scene.agents, key=key)[: ctx.max_agents]))


def agent_start_xy(agent: AgentInit) -> FloatArray:
    """Where ``agent``'s path or script starts ``(2,)``."""
    if agent.path is not None:
        return agent.path.xy[0]
    if agent.script_xy is None:
        raise ValueError(f"agent {agent.role!r} has neither a path nor a script")
    return agent.script_xy[0]


def green_ahead(ctx: SceneContext, scene: Scene, s0: float, s1: float, end: int) -> Scene:
    """``scene`` holding every signal on the route between arc lengths ``s0`` and ``s1``
    green over frames ``[0, end)``, so that the template's cue, not a red light, is what the
    bus meets there."""
    ref = ctx.reference
    wishes = [
        LightWish(lane, (LIGHT_GREEN,), 0, end)
        for s, lane in zip(ref.stop_s, ref.stop_light_lane, strict=True)
        if lane and s0 <= s <= s1
    ]
    return replace(scene, light_wishes=(*scene.light_wishes, *wishes))
