"""The crosswalks of the map as the templates use them: their axes, the one the route
crosses, those near it, and pedestrians crossing them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl.generation.templates.context import SceneContext, frame_times
from dtccl.generation.traffic import AgentInit, scripted_walker
from dtccl.geometry import FloatArray
from dtccl.world.map.crosswalks import crosswalk_axes


def walkers_on_crosswalk(
    ctx: SceneContext,
    index: int,
    count: int,
    rng: np.random.Generator,
    *,
    arrive_s: tuple[float, float],
) -> list[AgentInit]:
    """``count`` pedestrians crossing crosswalk ``index``, on it around times ``arrive_s``."""
    _, ends, halfw = crosswalk_axes(ctx.road_map)
    a, b = ends[index]
    axis = (b - a) / max(np.linalg.norm(b - a), 1e-6)
    normal = np.array([-axis[1], axis[0]])
    out = []
    for _ in range(count):
        lateral = float(rng.uniform(-0.7, 0.7)) * halfw[index]
        start, end = (a, b) if rng.random() < 0.5 else (b, a)
        d = -axis if start is a else axis
        start = start + d * 1.0 + normal * lateral  # from a metre behind the kerb
        end = end - d * 1.0 + normal * lateral
        speed = float(rng.uniform(0.9, 1.5))
        delay = max(0.0, float(rng.uniform(*arrive_s)))
        out.append(
            scripted_walker(start, end, speed, delay, ctx.num_frames, ctx.dt, role="pedestrian")
        )
    return out


def route_crosswalk(ctx: SceneContext, s0: float, s1: float) -> int | None:
    """Index (into ``road_map.crosswalks``) of the crosswalk the route crosses between route
    arc lengths ``s0`` and ``s1`` (the longest overlap), or None."""
    import shapely

    ref = ctx.reference
    sel = (ref.s >= s0 - 1.0) & (ref.s <= s1 + 1.0)
    if sel.sum() < 2 or not ctx.road_map.crosswalks:
        return None
    line = shapely.LineString(ref.xy[sel])
    polys = shapely.polygons([cw.polygon for cw in ctx.road_map.crosswalks])
    overlap = shapely.length(shapely.intersection(polys, line))
    return int(np.argmax(overlap)) if overlap.max() > 0.5 else None


def nearby_crosswalks(ctx: SceneContext, s0: float, s1: float, radius: float) -> list[int]:
    """Indices of the crosswalks whose centroid lies within ``radius`` m of the route between
    route arc lengths ``s0`` and ``s1`` (sampled every 20 points)."""
    cents, _, _ = crosswalk_axes(ctx.road_map)
    if not len(cents):
        return []
    keep = (ctx.reference.s >= s0) & (ctx.reference.s <= s1)
    pts = ctx.reference.xy[keep][::20]
    if not len(pts):
        return []
    d = np.linalg.norm(cents[:, None] - pts[None], axis=-1).min(1)
    return [int(i) for i in np.nonzero(d < radius)[0]]


def walkers_at_times(
    ctx: SceneContext,
    index: int,
    starts: FloatArray,
    speeds: FloatArray,
    from_right: np.ndarray,
    laterals: FloatArray,
    *,
    role: str,
    appear: FloatArray | None = None,
) -> list[AgentInit]:
    """Pedestrians crossing crosswalk ``index``, each stepping off at ``starts`` (s, may be
    negative: already walking at frame 0) from the end on the route's right (``from_right``)
    or left, at ``speeds``, ``laterals`` (fraction of the half-width) off the axis; each is
    invisible before ``appear`` (s) when given (stepping out from behind something)."""
    _, ends, halfw = crosswalk_axes(ctx.road_map)
    a, b = ends[index]
    axis = (b - a) / max(float(np.linalg.norm(b - a)), 1e-6)
    normal = np.array([-axis[1], axis[0]])
    cents, _, _ = crosswalk_axes(ctx.road_map)
    # Which end lies on the route's right: the side away from the route's left normal.
    i = int(np.argmin(np.linalg.norm(ctx.reference.xy - cents[index], axis=1)))
    left = np.array([-np.sin(ctx.reference.yaw[i]), np.cos(ctx.reference.yaw[i])])
    right_end, left_end = (a, b) if np.dot(a - b, left) < 0 else (b, a)
    t = frame_times(ctx)
    out = []
    for k in range(len(starts)):
        start, end = (right_end, left_end) if from_right[k] else (left_end, right_end)
        d = (end - start) / max(float(np.linalg.norm(end - start)), 1e-6)
        lateral = normal * float(laterals[k]) * halfw[index]
        p0 = start - d * 1.0 + lateral  # a metre behind the kerb
        p1 = end + d * 1.0 + lateral
        w = scripted_walker(
            p0, p1, float(speeds[k]), float(starts[k]), ctx.num_frames, ctx.dt, role=role
        )
        if appear is not None:
            assert w.script_valid is not None
            w = replace(w, script_valid=w.script_valid & (t >= appear[k]))
        out.append(w)
    return out
