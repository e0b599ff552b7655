"""``no_ego_at_fault_collisions``: multiplier 0 / 0.5 / 1.

A collision is an overlap of the ego footprint with an agent's oriented box (separating-axis
test; touching is not a collision) at a frame where the agent is valid. Each track counts once,
at its first overlapping frame, whatever happens later. The collision type, decided at that
frame, in this order:

1. ``stopped_ego``: ego speed ``|v| <= stopped_speed``;
2. ``stopped_track``: track speed ``|speed| <= stopped_speed``, or a static object;
3. ``active_rear``: the track is behind the ego: the angle between the ego heading and the
   vector rear axle -> track centre is > ``behind_angle_deg`` (150 deg);
4. ``active_front``: the ego's front bumper segment (footprint corners FL-FR) intersects the
   track box (touching counts, as shapely's ``intersects``);
5. ``active_lateral`` otherwise.

At fault: ``active_front``, ``stopped_track``, and ``active_lateral`` when the ego is not within
its lane(s) at that frame (``EgoMapContext.within_lanes`` False: corners in several lanes that
are neither common nor connected, or some corner off every lane).

Per class ``c`` (vehicle; VRU = pedestrian + bicycle; object = static), with ``n_c`` at-fault
collisions and allowance ``thr_c`` (0, 0, 1): ``s_c = max(0, 1 - n_c / (thr_c + 1))``;
value = ``s_vehicle * s_vru * s_object``. One vehicle or VRU collision gives 0; one object 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from dtccl.metrics.common import agent_corners_at, agent_xy_clean, rect_overlap, relative_angle
from dtccl.metrics.config import DEFAULT_THRESHOLDS, NO_EGO_AT_FAULT_COLLISIONS, MetricThresholds
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext
from dtccl.world.scenes.types import (
    AGENT_BICYCLE,
    AGENT_KIND_NAMES,
    AGENT_PEDESTRIAN,
    AGENT_STATIC,
    AGENT_VEHICLE,
    EGO_V,
    EGO_YAW,
)

STOPPED_EGO = "stopped_ego"
STOPPED_TRACK = "stopped_track"
ACTIVE_REAR = "active_rear"
ACTIVE_FRONT = "active_front"
ACTIVE_LATERAL = "active_lateral"

VEHICLE, VRU, OBJECT = "vehicle", "vru", "object"
_CLASS_OF_KIND = {
    AGENT_VEHICLE: VEHICLE,
    AGENT_PEDESTRIAN: VRU,
    AGENT_BICYCLE: VRU,
    AGENT_STATIC: OBJECT,
}


@dataclass(frozen=True)
class CollisionEvent:
    """The first overlap of the ego with agent ``agent`` at frame ``frame``."""

    agent: int
    frame: int
    kind: int  # AGENT_*
    collision_type: str
    at_fault: bool

    @property
    def collision_class(self) -> str:
        return _CLASS_OF_KIND[self.kind]

    def as_dict(self) -> dict[str, object]:
        return {
            "agent": self.agent,
            "frame": self.frame,
            "kind": AGENT_KIND_NAMES[self.kind],
            "type": self.collision_type,
            "at_fault": self.at_fault,
        }


def first_overlaps(inp: MetricInput, ctx: EgoMapContext) -> tuple[np.ndarray, np.ndarray]:
    """Agents that ever overlap the ego and the frame of their first overlap, both ``(K,)``."""
    if inp.num_agents == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    veh = inp.vehicle
    r_ego = 0.5 * np.hypot(veh.length, veh.width)
    r_ag = 0.5 * np.hypot(inp.agent_size[:, 0], inp.agent_size[:, 1])  # (A,)
    gap = np.linalg.norm(agent_xy_clean(inp) - ctx.center_xy[None], axis=-1)  # (A, T)
    near = inp.agent_valid & (gap < r_ego + r_ag[:, None])
    a_idx, t_idx = np.nonzero(near)  # row-major: per agent, frames ascending
    if len(a_idx) == 0:
        return a_idx, t_idx
    hit = rect_overlap(
        inp.agent_xy[a_idx, t_idx] - ctx.center_xy[t_idx],
        inp.ego_states[t_idx, EGO_YAW],
        (0.5 * veh.length, 0.5 * veh.width),
        inp.agent_yaw[a_idx, t_idx],
        (0.5 * inp.agent_size[a_idx, 0], 0.5 * inp.agent_size[a_idx, 1]),
    )  # (P,) SAT, as dtccl.geometry.boxes_overlap
    a_idx, t_idx = a_idx[hit], t_idx[hit]
    agents, first = np.unique(a_idx, return_index=True)
    return agents, t_idx[first]


def find_collisions(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> tuple[CollisionEvent, ...]:
    """All collisions of the run, one per track, ordered by frame then agent."""
    agents, frames = first_overlaps(inp, ctx)
    if len(agents) == 0:
        return ()
    ego = inp.ego_states
    ego_speed = np.abs(ego[frames, EGO_V])
    kind = inp.agent_kind[agents]
    track_stopped = (np.abs(inp.agent_speed[agents, frames]) <= th.stopped_speed) | (
        kind == AGENT_STATIC
    )
    angle = relative_angle(ego[frames], inp.agent_xy[agents, frames])
    behind = angle > np.deg2rad(th.behind_angle_deg)
    bumper = shapely.linestrings(ctx.corners[frames][:, [0, 3], :])
    track_poly = shapely.polygons(agent_corners_at(inp, agents, frames))
    front = shapely.intersects(bumper, track_poly)

    events = []
    for i, (a, t) in enumerate(zip(agents.tolist(), frames.tolist(), strict=True)):
        if ego_speed[i] <= th.stopped_speed:
            ctype = STOPPED_EGO
        elif track_stopped[i]:
            ctype = STOPPED_TRACK
        elif behind[i]:
            ctype = ACTIVE_REAR
        elif front[i]:
            ctype = ACTIVE_FRONT
        else:
            ctype = ACTIVE_LATERAL
        at_fault = ctype in (ACTIVE_FRONT, STOPPED_TRACK) or (
            ctype == ACTIVE_LATERAL and not bool(ctx.within_lanes[t])
        )
        events.append(CollisionEvent(a, t, int(kind[i]), ctype, at_fault))
    return tuple(sorted(events, key=lambda e: (e.frame, e.agent)))


def class_score(count: int, allowance: int) -> float:
    """nuPlan's per-class collision score ``max(0, 1 - count / (allowance + 1))``."""
    return max(0.0, 1.0 - count / (allowance + 1))


def no_ego_at_fault_collisions(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """Product of per-class at-fault collision scores (see the module docstring)."""
    events = find_collisions(inp, ctx, th)
    allowance = {
        VEHICLE: th.max_collisions_vehicle,
        VRU: th.max_collisions_vru,
        OBJECT: th.max_collisions_object,
    }
    counts = {c: 0 for c in allowance}
    for e in events:
        if e.at_fault:
            counts[e.collision_class] += 1
    scores = {c: class_score(counts[c], allowance[c]) for c in allowance}
    value = float(np.prod(list(scores.values())))
    return MetricResult(
        NO_EGO_AT_FAULT_COLLISIONS,
        value,
        True,
        {
            "at_fault_counts": counts,
            "class_scores": scores,
            "num_collisions": len(events),
            "num_at_fault": sum(counts.values()),
            "at_fault_frames": sorted({e.frame for e in events if e.at_fault}),
            "events": [e.as_dict() for e in events],
        },
    )
