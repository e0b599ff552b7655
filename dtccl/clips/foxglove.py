"""The clip as a picture for Foxglove: JSON messages of its well-known schemas.

Nothing here is needed to replay a clip (the domain channels are); these channels exist so
that dropping the file into Foxglove shows the scene in the 3D panel:

- ``/map`` (``foxglove.SceneUpdate``, once at the clip start): lane boundaries, road edges,
  guardrails, crosswalks and stop lines near the clip, and the route's centre line
- ``/objects`` (``foxglove.SceneUpdate``, every frame): agents as cubes coloured by kind and
  the 12 m bus, with its status (cruise / off + trigger) as a text above it
- ``/plan/planner``, ``/plan/human`` (``foxglove.PosesInFrame``, every frame): the two plans
- ``/tf`` (``foxglove.FrameTransform``, every frame): ``map`` -> ``base_link`` (rear axle), so
  the 3D panel can follow the bus

Entities replace the previous ones of the same ``id`` on their topic and never expire
(``lifetime`` 0): each frame's ``/objects`` message redraws the traffic. Coordinates are
rounded to the millimetre (a picture; the domain channels keep the exact values).

Every message has every field the official schemas require (``@foxglove/schemas`` 2.x lists
all properties as required): each entity carries all eight primitive arrays, empty where it
draws nothing of that kind, and each line an empty ``colors`` (one colour for the whole line).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from dtccl.clips.record import STATUS_NAMES, STATUS_OFF, ClipRecord, trigger_names
from dtccl.clips.schemas import BUS_FRAME, MAP_FRAME
from dtccl.geometry import FloatArray

# The colours of the PNG pictures, so that a render and the Foxglove view read the same.
from dtccl.render import AGENT_COLORS, BUS_COLOR, ROUTE_COLOR
from dtccl.vehicle import BUS, VehicleParams, footprint_center
from dtccl.world.map.types import RoadMap
from dtccl.world.scenes.types import AGENT_BICYCLE, AGENT_PEDESTRIAN, AGENT_STATIC, AGENT_VEHICLE

MAP_MARGIN = 40.0  # m around the bus's path and the route window kept on /map
BUS_HEIGHT = 3.2  # m
AGENT_HEIGHTS = {AGENT_VEHICLE: 1.5, AGENT_PEDESTRIAN: 1.8, AGENT_BICYCLE: 1.7, AGENT_STATIC: 0.8}
LANE_COLOR, CONNECTOR_COLOR, EDGE_COLOR = "#ced4da", "#e9ecef", "#495057"
GUARDRAIL_COLOR, CROSSWALK_COLOR, STOP_COLOR = "#e8590c", "#f8f9fa", "#c92a2a"

_LINE_STRIP, _LINE_LOOP = 0, 1


def stamp(t_ns: int) -> dict[str, int]:
    """A Foxglove ``time``."""
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def _color(hex_rgb: str, alpha: float = 1.0) -> dict[str, float]:
    r, g, b = (int(hex_rgb[i : i + 2], 16) / 255 for i in (1, 3, 5))
    return {"r": round(r, 4), "g": round(g, 4), "b": round(b, 4), "a": alpha}


def _quat(yaw: float) -> dict[str, float]:
    """Rotation by ``yaw`` about z."""
    return {
        "x": 0.0,
        "y": 0.0,
        "z": round(float(np.sin(yaw / 2)), 6),
        "w": round(float(np.cos(yaw / 2)), 6),
    }


def _pose(x: float, y: float, z: float, yaw: float) -> dict[str, Any]:
    return {
        "position": {"x": round(float(x), 3), "y": round(float(y), 3), "z": round(float(z), 3)},
        "orientation": _quat(yaw),
    }


_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _quat(0.0)}


def _line(points: FloatArray, color: str, thickness: float, *, loop: bool = False, z: float = 0.0):
    pts = np.round(np.asarray(points, dtype=np.float64)[:, :2], 3)
    return {
        "type": _LINE_LOOP if loop else _LINE_STRIP,
        "pose": _IDENTITY,
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": float(x), "y": float(y), "z": z} for x, y in pts.tolist()],
        "color": _color(color),
        "colors": [],  # no per-point colours: ``color`` paints the whole line
        "indices": [],
    }


# A SceneEntity's primitive arrays, in the official schema's order; all are required.
PRIMITIVES = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def _entity(
    entity_id: str,
    t_ns: int,
    *,
    metadata: list[dict[str, str]] | None = None,
    **primitives: list[dict[str, Any]],
) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` in the map frame that never expires; ``primitives`` by kind
    (``cubes=[...]``), every kind not given an empty array."""
    unknown = sorted(set(primitives) - set(PRIMITIVES))
    if unknown:
        raise ValueError(f"unknown SceneEntity primitive kinds {unknown}; known: {PRIMITIVES}")
    return {
        "timestamp": stamp(t_ns),
        "frame_id": MAP_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": metadata or [],
        **{kind: primitives.get(kind, []) for kind in PRIMITIVES},
    }


# --------------------------------------------------------------------------------------------
# /map


def _bounds(record: ClipRecord) -> tuple[float, float, float, float]:
    sc = record.scenario
    pts = np.concatenate([sc.ego_log[:, :2], sc.reference.xy])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(0) - MAP_MARGIN, pts.max(0) + MAP_MARGIN
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _near(polylines: Iterable[FloatArray], bounds) -> list[FloatArray]:
    x0, y0, x1, y1 = bounds
    out = []
    for p in polylines:
        p = np.asarray(p)
        inside_x = p[:, 0].max() >= x0 and p[:, 0].min() <= x1
        if len(p) >= 2 and inside_x and p[:, 1].max() >= y0 and p[:, 1].min() <= y1:
            out.append(p)
    return out


def _reference_limits(record: ClipRecord) -> list[dict[str, Any]]:
    """The drivable limits the route reference knows (left / right clearance), for clips whose
    network is not available: the picture still shows the road the bus had."""
    r = record.scenario.reference
    normal = np.stack([-np.sin(r.yaw), np.cos(r.yaw)], axis=1)
    lines = []
    for side, clearance, rail in (
        (1.0, r.left_clearance, r.guardrail_left),
        (-1.0, r.right_clearance, r.guardrail_right),
    ):
        edge = r.xy + side * np.asarray(clearance)[:, None] * normal
        ok = np.all(np.isfinite(edge), axis=1)
        if ok.sum() >= 2:
            lines.append(_line(edge[ok], EDGE_COLOR, 0.2, z=0.01))
        rail_pts = edge[ok & np.asarray(rail, dtype=bool)]
        if len(rail_pts) >= 2:
            lines.append(_line(rail_pts, GUARDRAIL_COLOR, 0.3, z=0.02))
    return lines


def map_update(record: ClipRecord, road_map: RoadMap | None, t_ns: int) -> dict[str, Any]:
    """The ``/map`` SceneUpdate: what of ``road_map`` lies near the clip, plus the route; only
    the route and its drivable limits when ``road_map`` is ``None``."""
    bounds = _bounds(record)
    lines: list[dict[str, Any]] = []
    if road_map is not None:
        lanes = list(road_map.lanes.values())
        for lane in lanes:
            color, width = (CONNECTOR_COLOR, 0.06) if lane.is_connector else (LANE_COLOR, 0.1)
            for b in _near((lane.left_boundary, lane.right_boundary), bounds):
                lines.append(_line(b, color, width))
        for edge in road_map.road_edges:
            rail = edge.kind == "guardrail"
            for p in _near([edge.points], bounds):
                lines.append(
                    _line(p, GUARDRAIL_COLOR if rail else EDGE_COLOR, 0.3 if rail else 0.2, z=0.01)
                )
        for cw in road_map.crosswalks:
            for p in _near([cw.polygon], bounds):
                lines.append(_line(p, CROSSWALK_COLOR, 0.15, loop=True, z=0.01))
        for sl in road_map.stop_lines:
            for p in _near([sl.points], bounds):
                lines.append(_line(p, STOP_COLOR, 0.3, z=0.02))
    else:
        lines.extend(_reference_limits(record))
    lines.append(_line(record.scenario.reference.xy, ROUTE_COLOR, 0.4, z=0.03))
    meta = [
        {"key": "network", "value": record.scenario.network},
        {"key": "route", "value": record.scenario.route},
    ]
    return {"deletions": [], "entities": [_entity("map", t_ns, lines=lines, metadata=meta)]}


# --------------------------------------------------------------------------------------------
# per frame


def objects_update(
    record: ClipRecord, i: int, t_ns: int, vehicle: VehicleParams = BUS
) -> dict[str, Any]:
    """The ``/objects`` SceneUpdate of frame ``i``: the valid agents and the bus."""
    sc, ag = record.scenario, record.scenario.agents
    cubes = []
    for a in np.flatnonzero(ag.valid[:, i]).tolist():
        kind = int(ag.kind[a])
        h = AGENT_HEIGHTS.get(kind, 1.5)
        x, y = ag.xy[a, i]
        cubes.append(
            {
                "pose": _pose(x, y, h / 2, ag.yaw[a, i]),
                "size": {"x": float(ag.size[a, 0]), "y": float(ag.size[a, 1]), "z": h},
                "color": _color(AGENT_COLORS.get(kind, EDGE_COLOR), 0.9),
            }
        )
    ego = sc.ego_log[i]
    (cx, cy), yaw = footprint_center(ego, vehicle)
    bus_cube = {
        "pose": _pose(cx, cy, BUS_HEIGHT / 2, float(yaw)),
        "size": {"x": vehicle.length, "y": vehicle.width, "z": BUS_HEIGHT},
        "color": _color(BUS_COLOR, 0.95),
    }
    status = STATUS_NAMES[int(record.status[i])]
    reasons = "+".join(trigger_names(int(record.trigger[i])))
    label = status.upper() if record.status[i] == STATUS_OFF else status
    if reasons:
        label += f" · {reasons}"
    text = {
        "pose": _pose(cx, cy, BUS_HEIGHT + 1.5, 0.0),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": _color("#212529"),
        "text": label,
    }
    meta = [
        {"key": "frame", "value": str(i)},
        {"key": "status", "value": status},
        {"key": "trigger", "value": reasons},
    ]
    return {
        "deletions": [],
        "entities": [
            _entity("agents", t_ns, cubes=cubes),
            _entity("bus", t_ns, cubes=[bus_cube], texts=[text], metadata=meta),
        ],
    }


def plan_poses(plan: FloatArray, t_ns: int) -> dict[str, Any]:
    """A ``(80, 3)`` plan as PosesInFrame; no poses where the plan is missing (NaN)."""
    plan = np.asarray(plan, dtype=np.float64)
    poses = []
    if np.all(np.isfinite(plan)):
        poses = [_pose(x, y, 0.1, yaw) for x, y, yaw in plan.tolist()]
    return {"timestamp": stamp(t_ns), "frame_id": MAP_FRAME, "poses": poses}


def bus_transform(ego: FloatArray, t_ns: int) -> dict[str, Any]:
    """``map`` -> ``base_link``: the bus's rear axle, x forward."""
    x, y, yaw = (float(v) for v in ego[:3])
    pose = _pose(x, y, 0.0, yaw)
    return {
        "timestamp": stamp(t_ns),
        "parent_frame_id": MAP_FRAME,
        "child_frame_id": BUS_FRAME,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    }
