"""Route helpers of the templates: route arc length <-> lanes, poses and lateral offsets,
the bus's footprint and keep-out corridors, speed limits, stop lines and the approach."""

from __future__ import annotations

from collections.abc import Collection

import numpy as np

from dtccl.generation.templates.context import SceneContext
from dtccl.generation.traffic import LanePath, footprint_of, lane_path_from
from dtccl.geometry import FloatArray, interpolate_polyline
from dtccl.vehicle import footprint_corners
from dtccl.world.routes.types import RouteReference


def route_lane_starts(reference: RouteReference) -> FloatArray:
    """Route arc length where each of ``reference.lane_ids`` starts ``(len(lane_ids),)``."""
    starts = np.full(len(reference.lane_ids), np.nan)
    for k in range(len(reference.lane_ids)):
        hit = np.nonzero(reference.lane_index == k)[0]
        if len(hit):
            starts[k] = reference.s[hit[0]]
    # Lanes too short to own a sample inherit the next lane's start.
    for k in range(len(starts) - 2, -1, -1):
        if np.isnan(starts[k]):
            starts[k] = starts[k + 1]
    return starts


def route_lane_at(reference: RouteReference, s: float) -> tuple[int, float]:
    """(index into ``reference.lane_ids``, offset into that lane) at route arc length ``s``."""
    i = int(np.clip(np.searchsorted(reference.s, s), 0, len(reference.s) - 1))
    k = int(reference.lane_index[i])
    return k, float(s - route_lane_starts(reference)[k])


def route_path(ctx: SceneContext, s: float, length: float = 300.0) -> LanePath:
    """The route itself as an agent path, starting at route arc length ``s``."""
    k, off = route_lane_at(ctx.reference, s)
    lanes = []
    total = -off
    for lid in ctx.route.lane_ids[k:]:
        lanes.append(lid)
        total += ctx.road_map.lane(lid).length
        if total > length:
            break
    return lane_path_from(ctx.road_map, lanes, start_s=max(off, 0.0))


def route_pose(reference: RouteReference, s: float) -> tuple[FloatArray, float]:
    xy, yaw = interpolate_polyline(reference.xy, reference.s - reference.s[0], s - reference.s[0])
    return xy, float(yaw)


def ego_box(ctx: SceneContext, s: float, margin: float) -> FloatArray:
    xy, yaw = route_pose(ctx.reference, s)
    state = np.array([xy[0], xy[1], yaw, 0, 0, 0])
    corners = footprint_corners(state, ctx.vehicle)
    centre = corners.mean(0)
    return centre + (corners - centre) * (1 + margin / ctx.vehicle.length * 2)


def route_offset_xy(ctx: SceneContext, s: FloatArray, d: FloatArray) -> FloatArray:
    """Points ``(T, 2)`` at route arc lengths ``s (T,)`` and lateral offsets ``d`` (+ left)."""
    ref = ctx.reference
    xy, yaw = interpolate_polyline(ref.xy, ref.s - ref.s[0], np.asarray(s) - ref.s[0])
    left = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    return xy + left * np.asarray(d)[..., None]


LANE_OFFSET_STEP = 2.0  # m between the centreline points ``lane_offset`` projects


def lane_offset(ctx: SceneContext, lane_ids: Collection[str], s0: float, s1: float) -> float | None:
    """Signed lateral offset (m, + left) of the first of ``lane_ids`` from the route between
    route arc lengths ``s0`` and ``s1`` (median over its centreline, densified to a point
    every ``LANE_OFFSET_STEP`` m: a long straight lane has only its two end vertices, both
    outside the window), or None."""
    from dtccl.geometry import densify_polyline, project_to_polyline

    ref = ctx.reference
    sel = (ref.s >= s0) & (ref.s <= s1)
    if sel.sum() < 2:
        return None
    for lid in lane_ids:
        if lid not in ctx.road_map.lanes:
            continue
        pts = densify_polyline(ctx.road_map.lanes[lid].centerline, LANE_OFFSET_STEP)
        s, d = project_to_polyline(pts, ref.xy[sel])
        s = s + ref.s[sel][0]
        ok = (np.abs(d) < 6.0) & (np.abs(d) > 1.5) & (s > s0 + 0.5) & (s < s1 - 0.5)
        if ok.any():
            return float(np.median(d[ok]))
    return None


def corridor_boxes(
    ctx: SceneContext, s0: float, s1: float, d: float, width: float
) -> list[FloatArray]:
    """Keep-out boxes ``(4, 2)`` every 6 m along the route between ``s0`` and ``s1`` at
    lateral offset ``d`` (a lane a scripted car will use)."""
    out = []
    for s in np.arange(s0, s1, 6.0):
        xy = route_offset_xy(ctx, np.array([s]), np.array([d]))[0]
        _, yaw = route_pose(ctx.reference, float(s))
        out.append(footprint_of(xy, yaw, (7.0, width)))
    return out


def speed_limit_at(ctx: SceneContext, s: float) -> float:
    """The route's speed limit (m/s) at route arc length ``s``."""
    return float(np.interp(s, ctx.reference.s, ctx.reference.speed_limit))


def stop_line_near(ctx: SceneContext, s: float) -> tuple[float, str]:
    """Route arc length and governing connector ("" if unsignalled) of the stop line nearest
    to route arc length ``s``."""
    ref = ctx.reference
    if not len(ref.stop_s):
        return s, ""
    k = int(np.argmin(np.abs(ref.stop_s - s)))
    return float(ref.stop_s[k]), ref.stop_light_lane[k]


def approach_start(
    ctx: SceneContext, target_s: float, run_up: float, v: float, decel: float, margin: float
) -> tuple[float, float]:
    """Rear-axle start (route arc length) and speed for a bus whose front is ``run_up`` m
    before ``target_s`` at frame 0. Near the route's start the run-up is shorter; the speed is
    then capped so that the point where stopping ``margin`` m before the target takes
    ``decel`` still comes after "now" + 0.5 s: v^2 / (2 decel) + margin + 2.5 v <= run-up."""
    ego_s = max(target_s - ctx.vehicle.front_offset - run_up, float(ctx.reference.s[0]) + 1.0)
    room = max(target_s - ctx.vehicle.front_offset - ego_s - margin, 0.0)
    t_min = (ctx.history_steps + 5) * ctx.dt
    v_max = decel * (-t_min + np.sqrt(t_min * t_min + 2.0 * room / decel))
    return ego_s, float(min(v, v_max))
