"""The catalogue of templates by kind (``TEMPLATES``), and per kind whether a place can
hold its decisive cue (``cue_problem``) and whether a scene holds it (``scene_holds_cue``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dtccl.generation.templates.context import SceneContext, hotspot_place
from dtccl.generation.templates.kinds.bus_stop_departure import bus_stop_departure, bus_stop_problem
from dtccl.generation.templates.kinds.cut_in import cut_in, cut_in_problem
from dtccl.generation.templates.kinds.dense_crossing import dense_crossing, dense_crossing_problem
from dtccl.generation.templates.kinds.nominal import nominal
from dtccl.generation.templates.kinds.red_light import red_light, red_light_problem
from dtccl.generation.templates.kinds.slow_lead_guardrail import slow_lead_guardrail
from dtccl.generation.templates.kinds.unprotected_left import (
    unprotected_left,
    unprotected_left_problem,
)
from dtccl.generation.templates.scene import Scene
from dtccl.world.map.types import LIGHT_YELLOW
from dtccl.world.routes.types import (
    BUS_STOP_DEPARTURE,
    CUT_IN,
    DENSE_CROSSING,
    NOMINAL,
    RED_LIGHT,
    SLOW_LEAD_GUARDRAIL,
    UNPROTECTED_LEFT,
    RoutePlace,
)

TEMPLATES: dict[str, Callable[[SceneContext, np.random.Generator], Scene]] = {
    NOMINAL: nominal,
    RED_LIGHT: red_light,
    UNPROTECTED_LEFT: unprotected_left,
    DENSE_CROSSING: dense_crossing,
    SLOW_LEAD_GUARDRAIL: slow_lead_guardrail,
    CUT_IN: cut_in,
    BUS_STOP_DEPARTURE: bus_stop_departure,
}

_CUE_PROBLEMS: dict[str, Callable[[SceneContext, RoutePlace], str | None]] = {
    RED_LIGHT: red_light_problem,
    UNPROTECTED_LEFT: unprotected_left_problem,
    DENSE_CROSSING: dense_crossing_problem,
    CUT_IN: cut_in_problem,
    BUS_STOP_DEPARTURE: bus_stop_problem,
}


def cue_problem(ctx: SceneContext) -> str | None:
    """Why the hotspot template of ``ctx.place`` cannot place its decisive cue there, or None
    (it can, for every seed). Nominal scenes and the guardrail's cones always can."""
    place = hotspot_place(ctx)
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
