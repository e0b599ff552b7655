"""Building blocks of traffic: lane-graph paths, agent initial conditions, scripted walkers.

Pure functions of (map, parameters, ``numpy.random.Generator``): the same seed gives the same
traffic. Used by the scenario templates (``dtccl.generation.templates``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dtccl.geometry import (
    FloatArray,
    box_corners,
    boxes_overlap,
    polyline_lengths,
    resample_polyline,
)
from dtccl.world.map.types import Lane, RoadMap
from dtccl.world.scenes.types import AGENT_PEDESTRIAN, AGENT_STATIC, AGENT_VEHICLE, PATH_STEP

# Agent sizes [length, width] (m): a car, a van, a pedestrian, a cone.
CAR_SIZE = (4.6, 1.9)
VAN_SIZE = (5.8, 2.1)
PEDESTRIAN_SIZE = (0.6, 0.6)
CONE_SIZE = (0.5, 0.5)


@dataclass(frozen=True)
class LanePath:
    """A path along the lane graph: ``xy (P, 2)`` every ``PATH_STEP`` m, the lanes it uses,
    and ``(s, lane_id)`` where it enters each connector (arc length along the path, m)."""

    xy: FloatArray
    lane_ids: tuple[str, ...]
    connector_entries: tuple[tuple[float, str], ...]

    @property
    def length(self) -> float:
        return (len(self.xy) - 1) * PATH_STEP


@dataclass
class AgentInit:
    """One agent before the log exists (mutable while a template builds the scene).

    Reactive vehicles start at ``s0`` on ``path`` with speed ``v0``; scripted agents
    (pedestrians, static objects, vehicles with a fixed script) carry ``script_xy (T, 2)``,
    ``script_yaw (T,)``, ``script_speed (T,)`` and ``script_valid (T,)``.
    """

    kind: int
    size: tuple[float, float]
    path: LanePath | None = None
    s0: float = 0.0
    v0: float = 0.0
    desired_speed: float = 0.0
    reactive: bool = True
    yield_at: float = float("nan")
    role: str = "traffic"  # lead, oncoming, cut_in, pedestrian, parked, ...
    script_xy: FloatArray | None = None
    script_yaw: FloatArray | None = None
    script_speed: FloatArray | None = None
    script_valid: np.ndarray | None = None
    tags: dict[str, str] = field(default_factory=dict)


def lane_path_from(
    road_map: RoadMap,
    lane_ids: list[str] | tuple[str, ...],
    start_s: float = 0.0,
) -> LanePath:
    """Join lanes (each the successor of the previous) into a path starting ``start_s`` m into
    the first lane."""
    pieces: list[FloatArray] = []
    entries: list[tuple[float, str]] = []
    total = 0.0
    for k, lid in enumerate(lane_ids):
        lane = road_map.lane(lid)
        pts = lane.centerline
        if k == 0 and start_s > 0:
            cum = polyline_lengths(pts)
            start_s = min(start_s, cum[-1] - 0.01)
            keep = cum > start_s
            x0 = np.interp(start_s, cum, pts[:, 0])
            y0 = np.interp(start_s, cum, pts[:, 1])
            pts = np.concatenate([[[x0, y0]], pts[keep]])
        if pieces and np.linalg.norm(pieces[-1][-1] - pts[0]) < 1e-6:
            pts = pts[1:]
        if lane.is_connector:
            entries.append((total, lid))
        if len(pts):
            seg = np.concatenate([pieces[-1][-1:], pts]) if pieces else pts
            total += float(polyline_lengths(seg)[-1])
            pieces.append(pts)
    xy = np.concatenate(pieces) if pieces else np.zeros((1, 2))
    if len(xy) < 2:
        xy = np.concatenate([xy, xy + [[0.1, 0.0]]])
    return LanePath(resample_polyline(xy, PATH_STEP), tuple(lane_ids), tuple(entries))


def random_lane_walk(
    road_map: RoadMap,
    lane_id: str,
    length: float,
    rng: np.random.Generator,
    *,
    prefer: str | None = None,
) -> list[str]:
    """Lanes from ``lane_id`` following random successors until ``length`` m (or a dead end).

    U-turns are never taken; ``prefer`` ("straight", "left", "right") picks that turn when a
    junction offers it.
    """
    out = [lane_id]
    total = road_map.lane(lane_id).length
    while total < length:
        succ = [s for s in road_map.lane(out[-1]).successors if s in road_map.lanes]
        succ = [s for s in succ if road_map.lanes[s].turn != "uturn"]
        if not succ:
            break
        if prefer is not None:
            preferred = [s for s in succ if road_map.lanes[s].turn == prefer]
            succ = preferred or succ
        nxt = succ[int(rng.integers(len(succ)))]
        if nxt in out:  # loops on small networks
            break
        out.append(nxt)
        total += road_map.lanes[nxt].length
    return out


def lane_point(lane: Lane, s: float) -> tuple[FloatArray, float]:
    """Point and heading ``s`` m along a lane's centerline."""
    cum = polyline_lengths(lane.centerline)
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2))
    seg = lane.centerline[i + 1] - lane.centerline[i]
    f = (s - cum[i]) / max(cum[i + 1] - cum[i], 1e-9)
    return lane.centerline[i] + f * seg, float(np.arctan2(seg[1], seg[0]))


def footprint_of(xy: FloatArray, yaw: float, size: tuple[float, float], margin: float = 0.0):
    """Box corners ``(4, 2)`` of an agent, grown by ``margin`` on every side."""
    return box_corners(
        np.asarray(xy[0]),
        np.asarray(xy[1]),
        np.asarray(yaw),
        size[0] + 2 * margin,
        size[1] + 2 * margin,
    )


def overlaps_any(corners: FloatArray, others: list[FloatArray]) -> bool:
    if not others:
        return False
    return bool(boxes_overlap(corners[None], np.stack(others)).any())


def vehicle_on_lane(
    road_map: RoadMap,
    lane_id: str,
    s: float,
    rng: np.random.Generator,
    *,
    path_length: float = 260.0,
    speed_fraction: tuple[float, float] = (0.6, 1.0),
    prefer: str | None = None,
    role: str = "traffic",
) -> AgentInit:
    """A reactive IDM vehicle ``s`` m along ``lane_id`` driving a random lane walk."""
    lane = road_map.lane(lane_id)
    lanes = random_lane_walk(road_map, lane_id, path_length + s, rng, prefer=prefer)
    path = lane_path_from(road_map, lanes, start_s=s)
    size = VAN_SIZE if rng.random() < 0.15 else CAR_SIZE
    v_des = lane.speed_limit * float(rng.uniform(0.85, 1.05))
    v0 = v_des * float(rng.uniform(*speed_fraction))
    return AgentInit(
        kind=AGENT_VEHICLE,
        size=size,
        path=path,
        s0=0.0,
        v0=v0,
        desired_speed=v_des,
        reactive=True,
        role=role,
    )


def scripted_walker(
    start: FloatArray,
    end: FloatArray,
    speed: float,
    delay_s: float,
    num_frames: int,
    dt: float,
    *,
    size: tuple[float, float] = PEDESTRIAN_SIZE,
    kind: int = AGENT_PEDESTRIAN,
    role: str = "pedestrian",
    linger_s: float = 3.0,
) -> AgentInit:
    """A pedestrian that waits ``delay_s`` at ``start``, walks to ``end`` at ``speed`` and
    lingers ``linger_s`` before leaving the scene (open loop, as in nuPlan)."""
    t = np.arange(num_frames) * dt
    d = end - start
    dist = float(np.linalg.norm(d))
    yaw = float(np.arctan2(d[1], d[0]))
    walked = np.clip((t - delay_s) * speed, 0.0, dist)
    xy = start + (walked / max(dist, 1e-9))[:, None] * d
    moving = (t >= delay_s) & (walked < dist)
    spd = np.where(moving, speed, 0.0)
    valid = t <= delay_s + dist / max(speed, 1e-6) + linger_s
    return AgentInit(
        kind=kind,
        size=size,
        reactive=False,
        role=role,
        script_xy=xy,
        script_yaw=np.full(num_frames, yaw),
        script_speed=spd,
        script_valid=valid,
    )


def static_object(
    xy: FloatArray, yaw: float, num_frames: int, *, size=CONE_SIZE, role: str = "static"
) -> AgentInit:
    """A parked vehicle or a cone: the same pose at every frame."""
    return AgentInit(
        kind=AGENT_STATIC,
        size=size,
        reactive=False,
        role=role,
        script_xy=np.repeat(np.asarray(xy, float)[None], num_frames, 0),
        script_yaw=np.full(num_frames, yaw),
        script_speed=np.zeros(num_frames),
        script_valid=np.ones(num_frames, bool),
    )


def blend_paths(a: FloatArray, b: FloatArray, start: float, length: float) -> FloatArray:
    """A lane change: follow path ``a`` until ``start`` m, then blend into path ``b`` (both
    ``(P, 2)`` at ``PATH_STEP``, roughly parallel) over ``length`` m with a smooth step."""
    n = min(len(a), len(b))
    s = np.arange(n) * PATH_STEP
    u = np.clip((s - start) / max(length, 1e-6), 0.0, 1.0)
    w = u * u * (3.0 - 2.0 * u)
    mixed = (1.0 - w)[:, None] * a[:n] + w[:, None] * b[:n]
    return resample_polyline(mixed, PATH_STEP)
