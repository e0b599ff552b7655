"""Scenario templates: the nominal scene and the six hotspots, bound to places on a route.

Each template is a pure function ``(SceneContext, rng) -> Scene`` that places the bus, the
traffic and the pedestrians, and says which light states it needs. The generator then drives
the expert through the scene to record the log (``dtccl.generation.generator``).

A hotspot is hard because of one rare, decisive cue that nominal driving almost never shows
and that costs a collision (or the drivable area, or progress) when it is misread: a light
turning yellow where stopping takes 2.3-2.8 m/s^2 with cross traffic released on its green, a
car cutting in at < 1 s headway and braking, cones at the guardrail that leave exactly one
lateral offset, late pedestrians stepping out just inside the bus's stopping distance, a car
overtaking the standing bus and pulling in in front of it as it leaves, a fast oncoming car
in a gap that looks long enough. Where the cue must happen at a given point of the bus's
approach, the template returns it as ``Scene.cue``: the generator lets the expert drive the
scene without it first (the probe) and the cue is placed against that drive (see
``dtccl.generation.generator``). All of it is seeded: every random number is drawn in the template.

Layout: ``kinds`` holds the templates, one module per kind, and ``catalogue`` the table of
them (``TEMPLATES``) with the cue checks; the scene types are in ``context`` and ``scene``
(``Scene`` and ``LightWish`` are frozen: helpers return new scenes); the building blocks in
``route`` (route geometry), ``crosswalks``, ``background`` (background traffic), ``cues``
(the probe drive, scripted vehicles) and ``signals`` (light onsets, conflicting connectors).
"""

from __future__ import annotations

from dtccl.generation.templates.background import background_traffic, place_on_path, place_vehicle
from dtccl.generation.templates.catalogue import CUE_ROLES, TEMPLATES, cue_problem, scene_holds_cue
from dtccl.generation.templates.context import CueUnavailable, SceneContext
from dtccl.generation.templates.crosswalks import (
    nearby_crosswalks,
    route_crosswalk,
    walkers_at_times,
    walkers_on_crosswalk,
)
from dtccl.generation.templates.cues import (
    bus_front_s,
    first_frame,
    required_decel,
    scripted_vehicle,
    smoothstep,
    speed_profile,
    vehicle_before_lane_end,
)
from dtccl.generation.templates.kinds.bus_stop_departure import bus_stop_departure
from dtccl.generation.templates.kinds.cut_in import CUT_IN_HEADWAY, cut_in
from dtccl.generation.templates.kinds.dense_crossing import (
    DENSE_CROSSING_STOP_DECEL,
    dense_crossing,
)
from dtccl.generation.templates.kinds.nominal import nominal
from dtccl.generation.templates.kinds.red_light import RED_LIGHT_STOP_DECEL, red_light
from dtccl.generation.templates.kinds.slow_lead_guardrail import slow_lead_guardrail
from dtccl.generation.templates.kinds.unprotected_left import unprotected_left
from dtccl.generation.templates.route import (
    LANE_OFFSET_STEP,
    corridor_boxes,
    ego_box,
    lane_offset,
    route_lane_at,
    route_lane_starts,
    route_offset_xy,
    route_path,
    route_pose,
)
from dtccl.generation.templates.scene import LightWish, Scene, trim_agents
from dtccl.generation.templates.signals import (
    SignalConflict,
    idm_arrival_times,
    link_states_at,
    onset_offset,
    path_through,
    signal_conflicts,
)

__all__ = [
    "CUE_ROLES",
    "CUT_IN_HEADWAY",
    "DENSE_CROSSING_STOP_DECEL",
    "LANE_OFFSET_STEP",
    "RED_LIGHT_STOP_DECEL",
    "TEMPLATES",
    "CueUnavailable",
    "LightWish",
    "Scene",
    "SceneContext",
    "SignalConflict",
    "background_traffic",
    "bus_front_s",
    "bus_stop_departure",
    "corridor_boxes",
    "cue_problem",
    "cut_in",
    "dense_crossing",
    "ego_box",
    "first_frame",
    "idm_arrival_times",
    "lane_offset",
    "link_states_at",
    "nearby_crosswalks",
    "nominal",
    "onset_offset",
    "path_through",
    "place_on_path",
    "place_vehicle",
    "red_light",
    "required_decel",
    "route_crosswalk",
    "route_lane_at",
    "route_lane_starts",
    "route_offset_xy",
    "route_path",
    "route_pose",
    "scene_holds_cue",
    "scripted_vehicle",
    "signal_conflicts",
    "slow_lead_guardrail",
    "smoothstep",
    "speed_profile",
    "trim_agents",
    "unprotected_left",
    "vehicle_before_lane_end",
    "walkers_at_times",
    "walkers_on_crosswalk",
]
