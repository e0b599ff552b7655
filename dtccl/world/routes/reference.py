"""The route reference (arc-length sampling of a route), bus feasibility and the places along a
route. A route's lanes on a map are ``dtccl.world.routes.geometry``; the routes by name (the
catalogue, its guardrails and annotated stops) are ``dtccl.world.catalogue.routes``.

Bus feasibility (``check_bus_feasible``): a catalogue route must be drivable by the 12 m bus.
Its reference bends no tighter than ``BUS_MIN_RADIUS`` (``route_min_radius``), its lanes are at
least ``MIN_LANE_WIDTH`` wide, and the bus footprint swept along it (rear axle on the
reference, heading along it) stays within ``SWEEP_TOLERANCE`` of the drivable area
(``swept_excursion``). The survey (``dtccl.world.catalogue.survey``) only freezes routes
that pass.

Everything here takes the ``RoadMap`` as an argument; a catalogue route's reference by name,
built on its network and cached on disk, is ``dtccl.world.catalogue.references``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from dtccl.geometry import FloatArray, polyline_lengths, wrap_angle
from dtccl.vehicle import BUS, VehicleParams, footprint_corners
from dtccl.world.map.build import map_memo
from dtccl.world.map.types import RoadMap
from dtccl.world.routes.geometry import RouteError, check_route, route_bus_stops, route_polyline
from dtccl.world.routes.types import (
    BUS_STOP_DEPARTURE,
    CUT_IN,
    DENSE_CROSSING,
    HOTSPOT_KINDS,
    RED_LIGHT,
    SLOW_LEAD_GUARDRAIL,
    UNPROTECTED_LEFT,
    BusRoute,
    RoutePlace,
    RouteReference,
)

REFERENCE_VERSION = 2  # bump when build_route_reference changes (cache key)
SMOOTH_SIGMA = 1.5  # m, Gaussian smoothing of the reference line (see build_route_reference)
CLEARANCE_CAP = 10.0  # m, clearances are capped here
GUARDRAIL_TIE = 0.3  # m, a guardrail this close behind the drivable edge is the limit
PLACE_BEFORE = 40.0  # m of route a place needs before it
PLACE_AFTER = 120.0  # m of route a place needs after it
GUARDRAIL_MIN_LENGTH = 120.0  # m
GUARDRAIL_MAX_LENGTH = 200.0  # m

# Bus feasibility (check_bus_feasible). The 12 m bus (wheelbase 5.9 m, road-wheel angle at most
# 0.61 rad) turns no tighter than 5.9 / tan(0.61) ~ 8.4 m at the rear axle, at full lock and
# with no margin for tracking errors; below 10 m a route is not one a bus line would be planned
# on (SUMO's tight right-turn connectors bend at 3.8-5 m: no bus can follow them).
BUS_MIN_RADIUS = 10.0  # m, the tightest bend a route's reference may have
RADIUS_WINDOW = 3.5  # m of arc over which the curvature is averaged (route_radius)
BUS_LANE_MARGIN = 0.3  # m of lane each side of the bus body
MIN_LANE_WIDTH = BUS.width + 2.0 * BUS_LANE_MARGIN  # 3.15 m: narrower lanes are rejected
SWEEP_TOLERANCE = 0.3  # m a footprint corner may lie outside the drivable area
SWEEP_SPACING = 1.0  # m between the rear-axle positions of the swept-footprint check
SWEEP_END_MARGIN = 15.0  # m at each end of a route the swept check leaves out (network fringe)


class BusFeasibilityError(RouteError):
    """A route the bus cannot drive: too tight a bend, too narrow a lane, or its swept
    footprint leaves the drivable area."""


# --- route reference ---------------------------------------------------------------------


def _edge_index(road_map: RoadMap):
    """Segments of all road edges ``a, b (M, 2)``, guardrail flags ``(M,)`` and an STRtree."""

    def build():
        import shapely

        a, b, guard = [], [], []
        for e in road_map.road_edges:
            p = np.asarray(e.points, dtype=np.float64)
            if len(p) < 2:
                continue
            a.append(p[:-1])
            b.append(p[1:])
            guard.append(np.full(len(p) - 1, e.kind == "guardrail"))
        if not a:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, bool), None
        a_arr, b_arr = np.concatenate(a), np.concatenate(b)
        tree = shapely.STRtree(shapely.linestrings(np.stack([a_arr, b_arr], axis=1)))
        return a_arr, b_arr, np.concatenate(guard), tree

    return map_memo(road_map, "routes.edge_index", build)


def _clearance(road_map: RoadMap, xy: FloatArray, yaw: FloatArray, side: float):
    """Perpendicular distance ``(N,)`` to the nearest road edge on one side (+1 left, -1 right)
    and whether that limit is a guardrail ``(N,)``; capped at ``CLEARANCE_CAP``."""
    import shapely

    a, b, guard, tree = _edge_index(road_map)
    n = len(xy)
    edge_d = np.full(n, CLEARANCE_CAP)
    guard_d = np.full(n, np.inf)
    if tree is None or n == 0:
        return edge_d, np.zeros(n, bool)
    normal = side * np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
    ends = xy + CLEARANCE_CAP * normal
    rays = shapely.linestrings(np.stack([xy, ends], axis=1))
    ri, si = tree.query(rays, predicate="intersects")
    if len(ri):
        p, r = xy[ri], ends[ri] - xy[ri]
        q, s = a[si], b[si] - a[si]
        denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
        qp = q - p
        ok = np.abs(denom) > 1e-9 * np.linalg.norm(s, axis=1) * CLEARANCE_CAP
        den = np.where(ok, denom, 1.0)
        t = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / den
        u = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / den
        ok &= (t >= -1e-9) & (t <= 1 + 1e-9) & (u >= -1e-9) & (u <= 1 + 1e-9)
        dist = np.clip(t, 0.0, 1.0) * CLEARANCE_CAP
        is_guard = guard[si]
        np.minimum.at(edge_d, ri[ok & ~is_guard], dist[ok & ~is_guard])
        np.minimum.at(guard_d, ri[ok & is_guard], dist[ok & is_guard])
    flagged = guard_d <= edge_d + GUARDRAIL_TIE
    return np.minimum(edge_d, guard_d), flagged


def _crosswalk_intervals(road_map: RoadMap, line) -> list[tuple[float, float, str]]:
    import shapely

    def build():
        polys = [shapely.polygons(c.polygon) for c in road_map.crosswalks]
        return shapely.STRtree(polys) if polys else None, polys

    tree, polys = map_memo(road_map, "routes.crosswalk_tree", build)
    if tree is None:
        return []
    out = []
    for i in sorted(tree.query(line, predicate="intersects")):
        inter = shapely.intersection(line, polys[i])
        coords = shapely.get_coordinates(inter)
        if len(coords) == 0:
            continue
        s = shapely.line_locate_point(line, shapely.points(coords))
        out.append((float(s.min()), float(s.max()), road_map.crosswalks[i].id))
    return sorted(out)


def _smooth(xy: FloatArray, sigma: float) -> FloatArray:
    """Gaussian smoothing ``(N, 2)`` of uniformly spaced samples, ``sigma`` in samples.

    The ends are padded by linear extrapolation, so straight lines stay exactly in place.
    """
    n = len(xy)
    if n < 3 or sigma <= 0:
        return xy
    half = max(math.ceil(3.0 * sigma), 1)
    k = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    kernel /= kernel.sum()
    steps = np.arange(1, half + 1, dtype=np.float64)[:, None]
    head = xy[0] - steps[::-1] * (xy[1] - xy[0])
    tail = xy[-1] + steps * (xy[-1] - xy[-2])
    padded = np.concatenate([head, xy, tail])
    out = np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in (0, 1)], axis=1)
    out[0], out[-1] = xy[0], xy[-1]  # the route starts and ends on its lanes
    return out


def reference_line(
    poly: FloatArray, step: float = 0.5
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(s, xy, yaw)`` of a route reference along the polyline ``poly (P, 2)``.

    ``s (N,)``: arc length along ``poly`` every ``step`` m (or a little less, so that both ends
    are samples); ``xy (N, 2)``: ``poly`` at ``s`` smoothed with a Gaussian of ``SMOOTH_SIGMA``
    m; ``yaw (N,)``: central differences of ``xy``. See ``build_route_reference``.
    """
    cum = polyline_lengths(poly)
    length = float(cum[-1])
    n = max(math.ceil(length / step), 1)
    s = np.linspace(0.0, length, n + 1)
    xy = np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=1)
    xy = _smooth(xy, SMOOTH_SIGMA / (length / n))
    d = np.gradient(xy, axis=0)
    yaw = wrap_angle(np.arctan2(d[:, 1], d[:, 0]))
    return s, xy, yaw


def build_route_reference(
    road_map: RoadMap, route: BusRoute | Sequence[str], step: float = 0.5
) -> RouteReference:
    """Sample ``route`` on ``road_map`` every ``step`` m (see ``RouteReference``).

    - ``s`` is arc length along the lanes' centerlines (the frame of ``places``, stop lines,
      crosswalks and stops); ``xy`` is the centerline at ``s`` smoothed with a Gaussian of
      ``SMOOTH_SIGMA`` m, which rounds the kinks that OSM-derived geometry has (corners
      drawn as one vertex, sub-metre hooks where SUMO lanes meet) and leaves straight and
      gently curved stretches as they are, so consecutive samples lie ``step`` m apart or a
      little less at a corner; ``yaw`` from central differences of ``xy``;
    - ``lane_index``, ``speed_limit`` from the lane each sample lies on;
    - clearances: a ray perpendicular to the route from each sample, to the first road edge
      (the drivable area's outline) or guardrail it crosses, capped at ``CLEARANCE_CAP``; a
      guardrail within ``GUARDRAIL_TIE`` m behind the edge counts as the limit;
    - ``stop_s``: the end of each route lane with a stop line that the route leaves through a
      connector, with that connector's id if it is signalled;
    - ``crosswalk_s``: first and last arc length of the route inside each crosswalk;
      ``bus_stop_s``: the stops on the route's lanes.
    """
    import shapely

    if isinstance(route, BusRoute):
        name, lane_ids = route.name, tuple(route.lane_ids)
    else:
        name, lane_ids = "", tuple(route)
    check_route(road_map, lane_ids)
    poly, starts = route_polyline(road_map, lane_ids)
    s, xy, yaw = reference_line(poly, step)
    lane_index = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(lane_ids) - 1)
    speed = np.array([road_map.lanes[lid].speed_limit for lid in lane_ids])[lane_index]
    left, guard_left = _clearance(road_map, xy, yaw, +1.0)
    right, guard_right = _clearance(road_map, xy, yaw, -1.0)

    stop_by_lane = {sl.lane_id: sl for sl in road_map.stop_lines}
    stop_s, stop_light = [], []
    for i, lid in enumerate(lane_ids[:-1]):
        nxt = road_map.lanes[lane_ids[i + 1]]
        if lid in stop_by_lane and nxt.is_connector:
            stop_s.append(float(starts[i + 1]))
            stop_light.append(nxt.id if nxt.traffic_light is not None else "")
    line = shapely.linestrings(poly)
    cw = [(a, b) for a, b, _ in _crosswalk_intervals(road_map, line)]
    bs = [(a, b) for _, a, b in route_bus_stops(road_map, lane_ids)]
    return RouteReference(
        route=name,
        lane_ids=lane_ids,
        step=float(step),
        xy=xy,
        yaw=yaw,
        s=s,
        lane_index=lane_index.astype(np.int64),
        speed_limit=speed.astype(np.float64),
        left_clearance=left,
        right_clearance=right,
        guardrail_left=guard_left,
        guardrail_right=guard_right,
        stop_s=np.asarray(stop_s, dtype=np.float64),
        stop_light_lane=tuple(stop_light),
        crosswalk_s=np.asarray(cw, dtype=np.float64).reshape(-1, 2),
        bus_stop_s=np.asarray(bs, dtype=np.float64).reshape(-1, 2),
    )


# --- bus feasibility -----------------------------------------------------------------------


def path_radius(xy: FloatArray, yaw: FloatArray, window: float = RADIUS_WINDOW) -> FloatArray:
    """Turning radius (m) ``(N,)`` along a sampled path ``xy (N, 2)`` with headings ``yaw (N,)``.

    At each sample: the arc length of the ``window`` m of path centred on it divided by the
    heading change across that window, i.e. the mean curvature over ``window`` m, which neither
    a single kinked vertex nor sample noise can spike. Near an end the window is shifted to fit
    (a path shorter than ``window`` gets one window). ``inf`` where the path is straight.
    """
    n = len(xy)
    if n < 2:
        return np.full(n, np.inf)
    arc = polyline_lengths(xy)
    total = float(arc[-1])
    width = min(window, total)
    a = np.clip(arc - width / 2.0, 0.0, total - width)
    b = a + width
    heading = np.unwrap(yaw)
    turn = np.abs(np.interp(b, arc, heading) - np.interp(a, arc, heading))
    with np.errstate(divide="ignore"):
        return np.where(turn > 1e-12, width / np.maximum(turn, 1e-300), np.inf)


def route_radius(ref: RouteReference, window: float = RADIUS_WINDOW) -> FloatArray:
    """Turning radius (m) of the reference line at each sample ``(N,)`` (see ``path_radius``)."""
    return path_radius(ref.xy, ref.yaw, window)


def route_min_radius(ref: RouteReference, window: float = RADIUS_WINDOW) -> float:
    """The tightest turning radius (m) anywhere along the reference line."""
    return float(route_radius(ref, window).min())


def footprint_excursion(
    road_map: RoadMap,
    s: FloatArray,
    xy: FloatArray,
    yaw: FloatArray,
    at: FloatArray,
    params: VehicleParams = BUS,
) -> FloatArray:
    """How far (m) the vehicle sticks out of the drivable area, ``(len(at),)``.

    The vehicle's rear axle stands on the path (``xy`` at arc lengths ``s``, headings ``yaw``) at
    each arc length of ``at``, heading along it; the result is the largest
    ``RoadMap.distance_outside_drivable`` of its four footprint corners (0 when inside).
    """
    at = np.asarray(at, dtype=np.float64)
    if len(at) == 0:
        return np.zeros(0)
    states = np.stack(
        [np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1]), np.interp(at, s, np.unwrap(yaw))],
        axis=1,
    )
    return road_map.distance_outside_drivable(footprint_corners(states, params)).max(axis=1)


def swept_excursion(
    road_map: RoadMap,
    ref: RouteReference,
    params: VehicleParams = BUS,
    spacing: float = SWEEP_SPACING,
) -> tuple[FloatArray, FloatArray]:
    """``(s, excursion)``: rear axle every ``spacing`` m along ``ref`` (see
    ``footprint_excursion``): how far the swept footprint leaves the drivable area there."""
    at = np.arange(ref.s[0], ref.s[-1] + 1e-9, spacing)
    return at, footprint_excursion(road_map, ref.s, ref.xy, ref.yaw, at, params)


@dataclass(frozen=True)
class BusFeasibility:
    """What ``check_bus_feasible`` measured on a route (arc lengths in the route's frame)."""

    min_radius: float  # m, tightest bend of the reference line
    min_radius_s: float
    min_width: float  # m, narrowest lane or connector
    narrowest_lane: str
    max_excursion: float  # m, farthest a footprint corner leaves the drivable area
    max_excursion_s: float  # rear-axle arc length where it does


def bus_feasibility(
    road_map: RoadMap,
    route: BusRoute | Sequence[str],
    *,
    ref: RouteReference | None = None,
    params: VehicleParams = BUS,
    end_margin: float = SWEEP_END_MARGIN,
) -> BusFeasibility:
    """Measure ``route`` for ``check_bus_feasible`` (``ref``: its reference, built if None).

    The swept footprint is checked with the rear axle from ``end_margin`` m after the route's
    start to ``end_margin`` m before its end: at the ends the bus overhangs the network's fringe.
    """
    lane_ids = tuple(route.lane_ids if isinstance(route, BusRoute) else route)
    if ref is None:
        ref = build_route_reference(road_map, lane_ids)
    radius = route_radius(ref)
    k = int(np.argmin(radius))
    widths = [road_map.lanes[lid].width for lid in lane_ids]
    w = int(np.argmin(widths))
    at, exc = swept_excursion(road_map, ref, params)
    inner = (at >= ref.s[0] + end_margin) & (at <= ref.s[-1] - end_margin)
    at, exc = at[inner], exc[inner]
    e = int(np.argmax(exc)) if len(exc) else 0
    return BusFeasibility(
        min_radius=float(radius[k]),
        min_radius_s=float(ref.s[k]),
        min_width=float(widths[w]),
        narrowest_lane=lane_ids[w],
        max_excursion=float(exc[e]) if len(exc) else 0.0,
        max_excursion_s=float(at[e]) if len(exc) else float(ref.s[0]),
    )


def check_bus_feasible(
    road_map: RoadMap,
    route: BusRoute | Sequence[str],
    *,
    ref: RouteReference | None = None,
    min_radius: float = BUS_MIN_RADIUS,
    min_width: float = MIN_LANE_WIDTH,
    tolerance: float = SWEEP_TOLERANCE,
    params: VehicleParams = BUS,
    end_margin: float = SWEEP_END_MARGIN,
) -> BusFeasibility:
    """Raise ``BusFeasibilityError`` unless the bus can drive ``route``; return the measures.

    The route's reference must bend no tighter than ``min_radius`` m, every lane and connector
    must be at least ``min_width`` m wide, and the bus footprint swept along the reference (see
    ``bus_feasibility``) must stay within ``tolerance`` m of the drivable area.
    """
    lane_ids = tuple(route.lane_ids if isinstance(route, BusRoute) else route)
    if ref is None:
        ref = build_route_reference(road_map, lane_ids)
    f = bus_feasibility(road_map, lane_ids, ref=ref, params=params, end_margin=end_margin)

    def lane_at(s: float) -> str:
        return lane_ids[int(ref.lane_index[np.searchsorted(ref.s, s).clip(0, len(ref.s) - 1)])]

    problems = []
    if f.min_radius < min_radius:
        problems.append(
            f"bends at radius {f.min_radius:.1f} m < {min_radius:.1f} m at s={f.min_radius_s:.0f} "
            f"m (lane {lane_at(f.min_radius_s)!r})"
        )
    if f.min_width < min_width:
        problems.append(
            f"lane {f.narrowest_lane!r} is {f.min_width:.2f} m < {min_width:.2f} m wide"
        )
    if f.max_excursion > tolerance:
        problems.append(
            f"the swept footprint leaves the drivable area by {f.max_excursion:.2f} m > "
            f"{tolerance:.2f} m at s={f.max_excursion_s:.0f} m "
            f"(lane {lane_at(f.max_excursion_s)!r})"
        )
    if problems:
        name = route.name if isinstance(route, BusRoute) else ref.route or "route"
        raise BusFeasibilityError(f"{name} on {road_map.name!r}: " + "; ".join(problems))
    return f


# --- finding routes and places (used by route_survey to write routes.json) ------------------


def max_vertex_turn(points: FloatArray) -> float:
    """Largest heading change (rad) at one vertex of a polyline ``(N, 2)``."""
    if len(points) < 3:
        return 0.0
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return float(np.abs(wrap_angle(np.diff(h))).max())


def plan_lane_path(
    road_map: RoadMap,
    start: str,
    goal: str,
    *,
    avoid: frozenset[str] = frozenset(),
    kink_penalty: float = 1000.0,
) -> list[str]:
    """Shortest lane path ``start .. goal`` (both included) over lanes that allow a bus.

    Follows ``successors`` only (no lane changes), never through a U-turn connector or a
    lane in ``avoid``. The cost is the lanes' length plus ``kink_penalty`` m for a road lane
    with a vertex that turns more than 60 degrees (OSM corners drawn as a single vertex, which
    no bus can follow). Raises ``RouteError`` when no path exists.
    """
    lanes = road_map.lanes
    sharp = math.radians(60.0)

    def cost(ln) -> float:
        kinked = not ln.is_connector and max_vertex_turn(ln.centerline) > sharp
        return ln.length + (kink_penalty if kinked else 0.0)

    if start == goal:
        return [start]
    dist = {start: 0.0}
    prev: dict[str, str] = {}
    heap = [(0.0, start)]
    while heap:
        d, lid = heapq.heappop(heap)
        if lid == goal:
            break
        if d > dist.get(lid, math.inf):
            continue
        for nxt in lanes[lid].successors:
            ln = lanes[nxt]
            if not ln.allows_bus or ln.turn == "uturn" or nxt in avoid:
                continue
            nd = d + cost(ln)
            if nd < dist.get(nxt, math.inf):
                dist[nxt] = nd
                prev[nxt] = lid
                heapq.heappush(heap, (nd, nxt))
    if goal not in prev:
        raise RouteError(f"map {road_map.name!r}: no bus path from lane {start!r} to {goal!r}")
    path = [goal]
    while path[-1] != start:
        path.append(prev[path[-1]])
    return path[::-1]


def _signal_states(road_map: RoadMap, lane_id: str) -> tuple[str, ...]:
    tl = road_map.lanes[lane_id].traffic_light
    if tl is None or tl.group_id not in road_map.lights:
        return ()
    return tuple(s[tl.index] for s in road_map.lights[tl.group_id].phase_states)


def _start_heading(points: FloatArray) -> float:
    d = points[min(len(points) - 1, 2)] - points[0]
    return math.atan2(d[1], d[0])


def oncoming_conflicts(road_map: RoadMap, connector_id: str) -> list[str]:
    """Connectors of the same junction that come from the opposite approach, go straight or
    right, and cross connector ``connector_id``'s path (its oncoming traffic)."""
    import shapely

    me = road_map.lanes[connector_id]
    my_line = shapely.linestrings(me.centerline)
    my_h = _start_heading(me.centerline)
    out = []
    for lid, ln in road_map.lanes.items():
        if not ln.is_connector or ln.junction_id != me.junction_id or lid == connector_id:
            continue
        if ln.turn not in ("straight", "right"):
            continue
        if abs(float(wrap_angle(_start_heading(ln.centerline) - my_h))) < math.radians(135):
            continue
        if shapely.intersects(my_line, shapely.linestrings(ln.centerline)):
            out.append(lid)
    return out


def _permissive_with(road_map: RoadMap, left_id: str, oncoming: list[str]) -> list[str]:
    """The oncoming connectors that can be green while ``left_id`` shows a yielding green."""
    mine = _signal_states(road_map, left_id)
    out = []
    for lid in oncoming:
        theirs = _signal_states(road_map, lid)
        if not theirs or len(theirs) != len(mine):
            continue
        if any(a == "g" and b in "Gg" for a, b in zip(mine, theirs, strict=True)):
            out.append(lid)
    return out


def find_guardrail_stretches(
    road_map: RoadMap, ref: RouteReference, *, max_heading_change: float = math.radians(8.0)
) -> list[tuple[float, float]]:
    """Straight stretches of ``ref`` where a guardrail along the right edge makes sense.

    A stretch: ≥ ``GUARDRAIL_MIN_LENGTH`` m (the longest ≤ ``GUARDRAIL_MAX_LENGTH`` m is
    kept), heading within ``max_heading_change`` of its mean, the route's lane the rightmost
    one there (the drivable edge at the lane's right boundary, nothing joining from the right),
    no stop line, crosswalk or bus stop inside, and room for a place (``PLACE_BEFORE``,
    ``PLACE_AFTER``). Returns ``(s_start, s_end)`` pairs.
    """
    half = np.array([road_map.lanes[ref.lane_ids[i]].width / 2.0 for i in ref.lane_index])
    ok = (ref.right_clearance >= half - 0.1) & (ref.right_clearance <= half + 0.35)
    for a, b in (*((s, s) for s in ref.stop_s), *ref.crosswalk_s, *ref.bus_stop_s):
        ok &= ~((ref.s >= a - 15.0) & (ref.s <= b + 15.0))
    ok &= (ref.s >= PLACE_BEFORE) & (ref.s <= ref.s[-1] - PLACE_AFTER)
    out: list[tuple[float, float]] = []
    i, n = 0, len(ref.s)
    while i < n:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and ok[j + 1]:
            j += 1
        # grow a straight window from i
        k = i
        while k < j:
            end = k
            yaw0 = ref.yaw[k]
            while end + 1 <= j and abs(float(wrap_angle(ref.yaw[end + 1] - yaw0))) <= (
                2 * max_heading_change
            ):
                end += 1
            seg = ref.yaw[k : end + 1]
            mean = math.atan2(np.sin(seg).mean(), np.cos(seg).mean())
            straight = np.abs(wrap_angle(seg - mean)) <= max_heading_change
            if straight.all() and ref.s[end] - ref.s[k] >= GUARDRAIL_MIN_LENGTH:
                s0 = float(ref.s[k])
                out.append((s0, float(min(ref.s[end], s0 + GUARDRAIL_MAX_LENGTH))))
                break
            k = max(end, k + 1)
        i = j + 1
    return out


def _spread(places: list[RoutePlace], max_per_kind: int, min_gap: float) -> list[RoutePlace]:
    out: list[RoutePlace] = []
    for p in sorted(places, key=lambda p: p.s):
        if any(q.kind == p.kind and abs(q.s - p.s) < min_gap for q in out):
            continue
        if sum(q.kind == p.kind for q in out) >= max_per_kind:
            continue
        out.append(p)
    return out


def find_route_places(
    road_map: RoadMap,
    lane_ids: Sequence[str],
    *,
    ref: RouteReference | None = None,
    max_per_kind: int = 4,
    min_gap: float = 60.0,
) -> tuple[RoutePlace, ...]:
    """The hotspot places on a route, found from the map (see ``RoutePlace`` for ``s``).

    - ``unprotected_left``: a left-turn connector crossed by oncoming straight/right traffic
      that may be green at the same time (a ``g`` link) or is unsignalled (the incoming lane
      has a stop line: it must yield); ``s`` = the stop line, ``lane_ids`` = the oncoming
      connectors and the lanes feeding them.
    - ``red_light``: a signalled connector (straight ones first); ``s`` = its stop line,
      ``lane_ids`` = (the connector,).
    - ``dense_crossing``: a crosswalk on the route; ``s`` = where the route enters it.
    - ``slow_lead_guardrail``: the start of a ≥ 120 m run with a guardrail on the right.
    - ``cut_in``: a route lane with a same-direction left neighbour; ``s`` = 20 m into the
      run of such lanes (≥ 60 m of adjacent lane left); ``lane_ids`` = the neighbours.
    - ``bus_stop_departure``: a bus stop on the route; ``s`` = its start.

    Every place has ``PLACE_BEFORE`` m of route before and ``PLACE_AFTER`` m after it; at most
    ``max_per_kind`` per kind, ``min_gap`` m apart.
    """
    lane_ids = tuple(lane_ids)
    if ref is None:
        ref = build_route_reference(road_map, lane_ids)
    _, starts = route_polyline(road_map, lane_ids)
    length = float(starts[-1])
    lanes = road_map.lanes
    stop_lanes = {sl.lane_id for sl in road_map.stop_lines}

    def fits(s: float) -> bool:
        return PLACE_BEFORE <= s <= length - PLACE_AFTER

    found: list[RoutePlace] = []
    for i, lid in enumerate(lane_ids):
        ln = lanes[lid]
        if not ln.is_connector or i == 0:
            continue
        s_stop = float(starts[i])
        into = lane_ids[i - 1]
        if ln.turn == "left" and fits(s_stop):
            oncoming = oncoming_conflicts(road_map, lid)
            if ln.traffic_light is not None:
                oncoming = _permissive_with(road_map, lid, oncoming)
            elif into not in stop_lanes:
                oncoming = []
            if oncoming:
                feeders = [p for c in oncoming for p in lanes[c].predecessors]
                found.append(
                    RoutePlace(
                        UNPROTECTED_LEFT,
                        f"{UNPROTECTED_LEFT}@{ln.junction_id}",
                        s_stop,
                        tuple(dict.fromkeys([*oncoming, *feeders])),
                    )
                )
        if ln.traffic_light is not None and fits(s_stop):
            found.append(RoutePlace(RED_LIGHT, f"{RED_LIGHT}@{ln.junction_id}", s_stop, (lid,)))
    # straight signalled connectors first for red_light
    red = sorted(
        (p for p in found if p.kind == RED_LIGHT),
        key=lambda p: (lanes[p.lane_ids[0]].turn != "straight", p.s),
    )
    found = [p for p in found if p.kind != RED_LIGHT]
    chosen_red: list[RoutePlace] = []
    for p in red:
        if len(chosen_red) < max_per_kind and all(abs(q.s - p.s) >= min_gap for q in chosen_red):
            chosen_red.append(p)
    found += chosen_red

    for a, _, cid in _crosswalk_intervals(road_map, _line(road_map, lane_ids)):
        if fits(a):
            found.append(RoutePlace(DENSE_CROSSING, f"{DENSE_CROSSING}@{cid}", a))

    run_start = None
    for k in range(len(ref.s) + 1):
        g = k < len(ref.s) and bool(ref.guardrail_right[k])
        if g and run_start is None:
            run_start = k
        elif not g and run_start is not None:
            s0, s1 = float(ref.s[run_start]), float(ref.s[k - 1])
            if s1 - s0 >= GUARDRAIL_MIN_LENGTH - 1.0 and fits(s0):
                found.append(
                    RoutePlace(
                        SLOW_LEAD_GUARDRAIL,
                        f"{SLOW_LEAD_GUARDRAIL}@{s0:.0f}m",
                        s0,
                        (lane_ids[int(ref.lane_index[run_start])],),
                    )
                )
            run_start = None

    # cut-in: runs of lanes with a left neighbour (short connectors between them allowed)
    runs: list[tuple[float, float, list[str]]] = []
    cur: tuple[float, float, list[str]] | None = None
    for i, lid in enumerate(lane_ids):
        ln = lanes[lid]
        if ln.left_neighbor is not None:
            if cur is None:
                cur = (float(starts[i]), float(starts[i + 1]), [ln.left_neighbor])
            else:
                cur = (cur[0], float(starts[i + 1]), [*cur[2], ln.left_neighbor])
        elif ln.is_connector and cur is not None and ln.length < 40.0:
            continue
        elif cur is not None:
            runs.append(cur)
            cur = None
    if cur is not None:
        runs.append(cur)
    for s0, s1, neigh in runs:
        s = max(s0 + 20.0, PLACE_BEFORE)
        if s1 - s >= 60.0 and fits(s):
            found.append(RoutePlace(CUT_IN, f"{CUT_IN}@{neigh[0]}", s, tuple(neigh)))

    for stop, a, _ in route_bus_stops(road_map, lane_ids):
        if fits(a):
            found.append(RoutePlace(BUS_STOP_DEPARTURE, f"{BUS_STOP_DEPARTURE}@{stop.id}", a))
    places = _spread(found, max_per_kind, min_gap)
    places.sort(key=lambda p: (p.s, HOTSPOT_KINDS.index(p.kind)))
    # Names an operator can read: the kind and where it is on the route (a bus stop keeps its
    # stop id). Map element ids (SUMO cluster names run to 150 characters) stay in lane_ids.
    places = [
        p if p.kind == BUS_STOP_DEPARTURE else replace(p, name=f"{p.kind}@{p.s:.0f}m")
        for p in places
    ]
    seen: dict[str, int] = {}
    unique = []
    for p in places:  # a route that passes a junction twice: name the second visit apart
        seen[p.name] = seen.get(p.name, 0) + 1
        unique.append(p if seen[p.name] == 1 else replace(p, name=f"{p.name}#{seen[p.name]}"))
    return tuple(unique)


def _line(road_map: RoadMap, lane_ids: Sequence[str]):
    import shapely

    return shapely.linestrings(route_polyline(road_map, lane_ids)[0])
