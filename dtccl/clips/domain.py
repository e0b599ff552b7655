"""The lossless domain channels: a ``ClipRecord`` as one Scene message and T Frame messages.

``scene_message`` holds what does not change over the clip (identity, metadata, agent ids /
kinds / sizes, the reactive-mode behaviour, the route reference, the tracked light lanes,
``history_steps``, ``dt``, the frame count); ``frame_message`` one 10 Hz frame (the bus state,
every agent's pose / speed / valid flag, the light states, status, trigger bits, both plans).
``record_from_messages`` inverts them, checking every shape across messages, and returns a
record that ``ClipRecord.validate()`` accepts. Arrays are encoded by ``dtccl.clips.arrays``
(float64 bit for bit), so write -> read gives back the very same numbers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.clips.arrays import B1, F8, I8, ArrayDecodeError, decode_array, encode_array
from dtccl.clips.record import CLIP_FORMAT_VERSION, ClipMetadata, ClipRecord
from dtccl.errors import DtcclError
from dtccl.world.routes.types import RouteReference
from dtccl.world.scenes.serialization import LIGHT_NAMES
from dtccl.world.scenes.types import (
    AGENT_KIND_NAMES,
    EGO_STATE_DIM,
    AgentBehavior,
    AgentTracks,
    Scenario,
)

_INT_FIELDS = frozenset(f.name for f in dataclasses.fields(ClipMetadata) if f.type in ("int", int))


class DomainError(DtcclError, ValueError):
    """A domain message whose content does not fit the clip (shape, value, cross-field)."""


# --------------------------------------------------------------------------------------------
# Metadata


def metadata_dict(m: ClipMetadata) -> dict[str, Any]:
    """``ClipMetadata`` as a JSON object (ints stay ints)."""
    return {f.name: getattr(m, f.name) for f in dataclasses.fields(ClipMetadata)}


def metadata_strings(m: ClipMetadata) -> dict[str, str]:
    """``ClipMetadata`` as the string map of the MCAP metadata record ``dtccl.clip``."""
    return {k: str(v) for k, v in metadata_dict(m).items()}


def metadata_from_dict(d: Mapping[str, Any]) -> ClipMetadata:
    """From the (schema-checked) ``metadata`` object of a Scene message."""
    fields: dict[str, Any] = {k: int(v) if k in _INT_FIELDS else str(v) for k, v in d.items()}
    return ClipMetadata(**fields)


# --------------------------------------------------------------------------------------------
# Record -> messages


def check_writable(record: ClipRecord) -> None:
    """What ``ClipRecord.validate`` leaves open but the file format needs; ``ValueError``."""
    sc = record.scenario
    for name, value in (("scenario.dt", sc.dt), ("scenario.reference.step", sc.reference.step)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"clip.{name} is {value}, want a finite number > 0")
    dt_ns = sc.dt * 1e9
    if abs(dt_ns - round(dt_ns)) > 1e-3:
        raise ValueError(f"clip.scenario.dt {sc.dt} s is not a whole number of nanoseconds")
    if record.metadata.start_time_ns < 0:
        raise ValueError("clip.metadata.start_time_ns must be >= 0 (MCAP times are unsigned)")
    trigger = np.asarray(record.trigger)
    if trigger.size and (trigger.min() < 0 or trigger.max() > 255):
        raise ValueError("clip.trigger holds values outside the 8 TRIGGER_* bits")
    lights = np.asarray(sc.light_states)
    if lights.size and (lights.min() < 0 or lights.max() >= len(LIGHT_NAMES)):
        raise ValueError("clip.scenario.light_states holds an unknown light state")


def scene_message(record: ClipRecord) -> dict[str, Any]:
    """The ``dtccl.clip.Scene`` message of ``record`` (plain JSON types)."""
    sc = record.scenario
    ag, b, r = sc.agents, sc.behavior, sc.reference
    return {
        "format_version": CLIP_FORMAT_VERSION,
        "metadata": metadata_dict(record.metadata),
        "num_frames": int(record.num_frames),
        "history_steps": int(sc.history_steps),
        "dt": float(sc.dt),
        "scenario": {
            "id": str(sc.id),
            "network": str(sc.network),
            "route": str(sc.route),
            "kind": str(sc.kind),
            "place": str(sc.place),
            "seed": int(sc.seed),
        },
        "agents": {
            "ids": [str(i) for i in ag.ids],
            "kind": [AGENT_KIND_NAMES[int(k)] for k in np.asarray(ag.kind).tolist()],
            "size": encode_array(ag.size, F8),
        },
        "behavior": {
            "path_xy": encode_array(b.path_xy, F8),
            "path_len": encode_array(b.path_len, I8),
            "desired_speed": encode_array(b.desired_speed, F8),
            "reactive": encode_array(b.reactive, B1),
            "stop_s": encode_array(b.stop_s, F8),
            "stop_light": encode_array(b.stop_light, I8),
            "yield_s": encode_array(b.yield_s, F8),
        },
        "reference": {
            "route": str(r.route),
            "lane_ids": [str(i) for i in r.lane_ids],
            "step": float(r.step),
            "xy": encode_array(r.xy, F8),
            "yaw": encode_array(r.yaw, F8),
            "s": encode_array(r.s, F8),
            "lane_index": encode_array(r.lane_index, I8),
            "speed_limit": encode_array(r.speed_limit, F8),
            "left_clearance": encode_array(r.left_clearance, F8),
            "right_clearance": encode_array(r.right_clearance, F8),
            "guardrail_left": encode_array(r.guardrail_left, B1),
            "guardrail_right": encode_array(r.guardrail_right, B1),
            "stop_s": encode_array(r.stop_s, F8),
            "stop_light_lane": [str(i) for i in r.stop_light_lane],
            "crosswalk_s": encode_array(np.asarray(r.crosswalk_s).reshape(-1, 2), F8),
            "bus_stop_s": encode_array(np.asarray(r.bus_stop_s).reshape(-1, 2), F8),
        },
        "light_lane_ids": [str(i) for i in sc.light_lane_ids],
    }


def frame_message(record: ClipRecord, i: int) -> dict[str, Any]:
    """The ``dtccl.clip.Frame`` message of frame ``i``."""
    sc, ag = record.scenario, record.scenario.agents
    return {
        "index": int(i),
        "ego": encode_array(sc.ego_log[i], F8),
        "agents": {
            "xy": encode_array(ag.xy[:, i], F8),
            "yaw": encode_array(ag.yaw[:, i], F8),
            "speed": encode_array(ag.speed[:, i], F8),
            "valid": encode_array(ag.valid[:, i], B1),
        },
        "lights": [LIGHT_NAMES[int(s)] for s in np.asarray(sc.light_states)[:, i].tolist()],
        "status": int(record.status[i]),
        "trigger": int(record.trigger[i]),
        "planner_plan": encode_array(record.planner_plans[i], F8),
        "human_plan": encode_array(record.human_plans[i], F8),
    }


# --------------------------------------------------------------------------------------------
# Messages -> record


class _Shapes:
    """Decodes arrays out of messages and checks their shapes against named dimensions
    (``"A"``, ``"N"``, ...) that the first array using them fixes."""

    def __init__(self, dims: Mapping[str, int] | None = None) -> None:
        self.dims: dict[str, int] = dict(dims or {})

    def get(self, doc: Mapping[str, Any], path: str, dtype: str, *dims: int | str) -> np.ndarray:
        where, value = path, doc
        for key in path.split("."):
            value = value[key]
        try:
            arr = decode_array(value, dtype)
        except ArrayDecodeError as e:
            raise DomainError(f"{where}: {e}") from None
        if arr.ndim != len(dims):
            raise DomainError(f"{where}: {arr.ndim} dimensions, want {len(dims)}")
        for axis, (n, want) in enumerate(zip(arr.shape, dims, strict=True)):
            if isinstance(want, str):
                want = self.dims.setdefault(want, n)
            if n != want:
                label = dims[axis] if isinstance(dims[axis], str) else "fixed"
                raise DomainError(
                    f"{where}: shape {arr.shape}, axis {axis} should be {want} ({label})"
                )
        return arr


def _names(values: Sequence[str], table: Sequence[str]) -> np.ndarray:
    lookup = {n: i for i, n in enumerate(table)}
    return np.array([lookup[v] for v in values], dtype=np.int64)


def record_from_messages(
    scene: Mapping[str, Any], frames: Sequence[Mapping[str, Any]]
) -> ClipRecord:
    """The record of a schema-checked Scene message and its Frame messages (in order).

    ``len(frames)`` may be less than ``scene["num_frames"]`` (a salvaged clip): the record then
    holds those frames. Raises ``DomainError`` naming the message and field that do not fit.
    """
    a, lights = len(scene["agents"]["ids"]), len(scene["light_lane_ids"])
    ref = scene["reference"]
    shapes = _Shapes({"A": a, "L": lights})
    k_route = len(ref["stop_light_lane"])
    try:
        agents_size = shapes.get(scene, "agents.size", F8, "A", 2)
        behavior = AgentBehavior(
            path_xy=shapes.get(scene, "behavior.path_xy", F8, "A", "P", 2),
            path_len=shapes.get(scene, "behavior.path_len", I8, "A"),
            desired_speed=shapes.get(scene, "behavior.desired_speed", F8, "A"),
            reactive=shapes.get(scene, "behavior.reactive", B1, "A"),
            stop_s=shapes.get(scene, "behavior.stop_s", F8, "A", "K"),
            stop_light=shapes.get(scene, "behavior.stop_light", I8, "A", "K"),
            yield_s=shapes.get(scene, "behavior.yield_s", F8, "A"),
        )
        reference = RouteReference(
            route=ref["route"],
            lane_ids=tuple(ref["lane_ids"]),
            step=float(ref["step"]),
            xy=shapes.get(scene, "reference.xy", F8, "N", 2),
            yaw=shapes.get(scene, "reference.yaw", F8, "N"),
            s=shapes.get(scene, "reference.s", F8, "N"),
            lane_index=shapes.get(scene, "reference.lane_index", I8, "N"),
            speed_limit=shapes.get(scene, "reference.speed_limit", F8, "N"),
            left_clearance=shapes.get(scene, "reference.left_clearance", F8, "N"),
            right_clearance=shapes.get(scene, "reference.right_clearance", F8, "N"),
            guardrail_left=shapes.get(scene, "reference.guardrail_left", B1, "N"),
            guardrail_right=shapes.get(scene, "reference.guardrail_right", B1, "N"),
            stop_s=shapes.get(scene, "reference.stop_s", F8, k_route),
            stop_light_lane=tuple(ref["stop_light_lane"]),
            crosswalk_s=shapes.get(scene, "reference.crosswalk_s", F8, "C", 2),
            bus_stop_s=shapes.get(scene, "reference.bus_stop_s", F8, "S", 2),
        )
    except DomainError as e:
        raise DomainError(f"scene message: {e}") from None
    lane_index = reference.lane_index
    if lane_index.size and (lane_index.min() < 0 or lane_index.max() >= len(reference.lane_ids)):
        raise DomainError("scene message: reference.lane_index points outside lane_ids")
    stop_light = behavior.stop_light
    if stop_light.size and (stop_light.min() < -1 or stop_light.max() >= lights):
        raise DomainError("scene message: behavior.stop_light points outside light_lane_ids")

    n = len(frames)
    ego = np.empty((n, EGO_STATE_DIM))
    xy, yaw = np.empty((n, a, 2)), np.empty((n, a))
    speed, valid = np.empty((n, a)), np.empty((n, a), dtype=bool)
    light_states = np.empty((n, lights), dtype=np.int64)
    status, trigger = np.empty(n, dtype=np.uint8), np.empty(n, dtype=np.uint8)
    planner, human = np.empty((n, TRAJECTORY_STEPS, 3)), np.empty((n, TRAJECTORY_STEPS, 3))
    for i, f in enumerate(frames):
        try:
            ego[i] = shapes.get(f, "ego", F8, EGO_STATE_DIM)
            xy[i] = shapes.get(f, "agents.xy", F8, "A", 2)
            yaw[i] = shapes.get(f, "agents.yaw", F8, "A")
            speed[i] = shapes.get(f, "agents.speed", F8, "A")
            valid[i] = shapes.get(f, "agents.valid", B1, "A")
            planner[i] = shapes.get(f, "planner_plan", F8, TRAJECTORY_STEPS, 3)
            human[i] = shapes.get(f, "human_plan", F8, TRAJECTORY_STEPS, 3)
            if len(f["lights"]) != lights:
                raise DomainError(f"lights: {len(f['lights'])} states, want {lights} (L)")
        except DomainError as e:
            raise DomainError(f"frame {f['index']}: {e}") from None
        light_states[i] = _names(f["lights"], LIGHT_NAMES)
        status[i], trigger[i] = f["status"], f["trigger"]

    s = scene["scenario"]
    scenario = Scenario(
        id=s["id"],
        network=s["network"],
        route=s["route"],
        kind=s["kind"],
        place=s["place"],
        seed=int(s["seed"]),
        ego_log=ego,
        agents=AgentTracks(
            ids=tuple(scene["agents"]["ids"]),
            kind=_names(scene["agents"]["kind"], AGENT_KIND_NAMES),
            size=agents_size,
            xy=np.ascontiguousarray(xy.transpose(1, 0, 2)),
            yaw=np.ascontiguousarray(yaw.T),
            speed=np.ascontiguousarray(speed.T),
            valid=np.ascontiguousarray(valid.T),
        ),
        behavior=behavior,
        reference=reference,
        light_lane_ids=tuple(scene["light_lane_ids"]),
        light_states=np.ascontiguousarray(light_states.T),
        history_steps=int(scene["history_steps"]),
        dt=float(scene["dt"]),
    )
    return ClipRecord(
        metadata=metadata_from_dict(scene["metadata"]),
        scenario=scenario,
        status=status,
        trigger=trigger,
        planner_plans=planner,
        human_plans=human,
    )
