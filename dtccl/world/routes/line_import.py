"""Bus routes from what a user has: a SUMO bus line (``.rou.xml`` / ptlines, by line id), a
list of edges, or a list of stops; and a feasibility check per segment with the reason.

SUMO describes a line by its *edges* (roads); a ``BusRoute`` is a chain of *lanes* (lane ->
connector -> lane ...). ``lanes_for_edges`` picks, edge by edge, the lanes the bus may use
that connect to the next edge without a lane change inside an edge (routes cannot change
lanes), preferring the rightmost; ``lanes_for_stops`` joins the stops' lanes by the shortest
bus path. ``route_segments`` measures each lane of a route against the 12 m bus
(``routes.check_bus_feasible``'s rules, located: which lane, where, why).
"""

from __future__ import annotations

import gzip
import heapq
import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtccl.errors import UserFacingError
from dtccl.vehicle import BUS, VehicleParams
from dtccl.world.map.types import RoadMap
from dtccl.world.routes.geometry import RouteError, route_bus_stops
from dtccl.world.routes.reference import (
    BUS_MIN_RADIUS,
    MIN_LANE_WIDTH,
    SWEEP_END_MARGIN,
    SWEEP_TOLERANCE,
    build_route_reference,
    find_route_places,
    plan_lane_path,
    route_radius,
    swept_excursion,
)
from dtccl.world.routes.types import BusRoute


class LineError(UserFacingError, ValueError):
    """A bus line cannot be read or turned into a route (the message names what and where)."""


@dataclass(frozen=True)
class LineSpec:
    """What a SUMO file says of one line: its edges and the stops it serves, in order."""

    line_id: str
    edges: tuple[str, ...]
    stops: tuple[str, ...]


def _xml_root(path: Path) -> ET.Element:
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as f:
                return ET.parse(f).getroot()
        return ET.parse(path).getroot()
    except FileNotFoundError:
        raise LineError(f"{path}: no such file") from None
    except (ET.ParseError, OSError, EOFError) as exc:
        raise LineError(f"{path}: not a readable SUMO XML file ({exc})") from exc


_LINE_TAGS = ("ptLine", "vehicle", "flow", "trip", "route")


def read_line(path: str | Path, line_id: str) -> LineSpec:
    """Line ``line_id`` of a SUMO routes (``.rou.xml``) or ptlines file: the first
    ``ptLine`` / ``vehicle`` / ``flow`` / ``trip`` / ``route`` whose ``line`` or ``id`` it is.
    Raises ``LineError`` naming the file and the ids it holds when there is none."""
    path = Path(path)
    root = _xml_root(path)
    named_routes = {r.get("id"): r.get("edges", "") for r in root.iter("route") if r.get("id")}
    seen: list[str] = []
    for el in root.iter():
        if el.tag not in _LINE_TAGS:
            continue
        ids = [x for x in (el.get("line"), el.get("id")) if x]
        seen.extend(x for x in ids if x not in seen)
        if line_id not in ids:
            continue
        edges = el.get("edges") or ""
        if not edges:
            child = el.find("route")
            if child is not None:
                edges = child.get("edges", "")
            elif el.get("route") in named_routes:
                edges = named_routes[el.get("route")]
        stops = [s.get("busStop", "") for s in el.iter("stop") if s.get("busStop")]
        stops += [s.get("id", "") for s in el.iter("busStop") if s.get("id")]
        if not edges and not stops:
            raise LineError(f"{path}: line {line_id!r} names neither edges nor stops")
        return LineSpec(line_id, tuple(edges.split()), tuple(stops))
    shown = ", ".join(seen[:20]) + (" ..." if len(seen) > 20 else "")
    raise LineError(f"{path}: no line {line_id!r} (lines: {shown or 'none'})")


def lanes_for_edges(road_map: RoadMap, edges: Sequence[str]) -> list[str]:
    """The lane chain of a bus driving ``edges`` in order (see the module docstring).

    Raises ``LineError`` naming the edge that is not on the map, the edge with no lane the
    bus may use, or the first pair of edges the bus cannot get from one to the other."""
    if not edges:
        raise LineError("a route needs at least one edge")
    lanes_of: dict[str, list[str]] = {}
    for lid, ln in road_map.lanes.items():
        if not ln.is_connector:
            lanes_of.setdefault(ln.road_id, []).append(lid)
    for e in edges:
        if e not in lanes_of:
            raise LineError(f"edge {e!r} is not a road of network {road_map.name!r}")
        if not any(road_map.lanes[x].allows_bus for x in lanes_of[e]):
            raise LineError(
                f"edge {e!r}: no lane the bus may use (lanes {', '.join(sorted(lanes_of[e]))})"
            )
    n = len(edges)

    def cost(lid: str) -> float:  # length, and a little for every lane away from the kerb
        ln = road_map.lanes[lid]
        return ln.length + 0.5 * ln.lane_index

    # Dijkstra over (lane, index of the edge it is on / leaves).
    heap = [(cost(x), x, 0) for x in lanes_of[edges[0]] if road_map.lanes[x].allows_bus]
    heapq.heapify(heap)
    best: dict[tuple[str, int], float] = {(x, k): c for c, x, k in heap}
    prev: dict[tuple[str, int], tuple[str, int]] = {}
    reached = 0
    goal = None
    while heap:
        c, lid, k = heapq.heappop(heap)
        if c > best.get((lid, k), math.inf):
            continue
        ln = road_map.lanes[lid]
        if not ln.is_connector:
            reached = max(reached, k)
            if k == n - 1:
                goal = (lid, k)
                break
        for nxt in ln.successors:
            nl = road_map.lanes.get(nxt)
            if nl is None or not nl.allows_bus or nl.turn == "uturn":
                continue
            if nl.is_connector:
                state = (nxt, k)
            elif k + 1 < n and nl.road_id == edges[k + 1]:
                state = (nxt, k + 1)
            else:
                continue
            nc = c + cost(nxt)
            if nc < best.get(state, math.inf):
                best[state], prev[state] = nc, (lid, k)
                heapq.heappush(heap, (nc, *state))
    if goal is None:
        a, b = edges[reached], edges[min(reached + 1, n - 1)]
        raise LineError(
            f"no bus connection from edge {a!r} to edge {b!r} without a lane change inside an "
            f"edge (bus lanes of {a!r}: "
            f"{', '.join(x for x in sorted(lanes_of[a]) if road_map.lanes[x].allows_bus)})"
        )
    chain = [goal]
    while chain[-1] in prev:
        chain.append(prev[chain[-1]])
    return [lid for lid, _ in reversed(chain)]


def lanes_for_stops(road_map: RoadMap, stop_ids: Sequence[str]) -> list[str]:
    """The lane chain through the stops ``stop_ids`` in order (shortest bus path between
    consecutive stops' lanes). Raises ``LineError`` naming an unknown stop or a gap."""
    by_id = {s.id: s for s in road_map.bus_stops}
    if len(stop_ids) < 2:
        raise LineError("a route from stops needs at least two stops")
    for sid in stop_ids:
        if sid not in by_id:
            raise LineError(f"stop {sid!r} is not a bus stop of network {road_map.name!r}")
    lanes: list[str] = []
    for a, b in itertools.pairwise(stop_ids):
        la, lb = by_id[a].lane_id, by_id[b].lane_id
        if not road_map.lanes[la].allows_bus:
            raise LineError(f"stop {a!r} lies on lane {la!r}, which the bus may not use")
        try:
            part = plan_lane_path(road_map, la, lb)
        except RouteError:
            raise LineError(
                f"no bus path from stop {a!r} (lane {la!r}) to {b!r} ({lb!r})"
            ) from None
        lanes.extend(part[1:] if lanes and part[0] == lanes[-1] else part)
    return lanes


def make_route(
    road_map: RoadMap, name: str, network: str, lane_ids: Sequence[str], description: str = ""
) -> BusRoute:
    """A ``BusRoute`` over ``lane_ids`` with the stops on it and its hotspot places."""
    from dtccl.world.routes.geometry import check_route

    try:
        check_route(road_map, lane_ids)
    except RouteError as exc:
        raise LineError(str(exc)) from exc
    for lid in lane_ids:
        if not road_map.lanes[lid].allows_bus:
            raise LineError(f"lane {lid!r} does not allow a bus")
    ref = build_route_reference(road_map, lane_ids)
    stops = tuple(stop.id for stop, _, _ in route_bus_stops(road_map, lane_ids))
    places = find_route_places(road_map, lane_ids, ref=ref)
    return BusRoute(name, network, tuple(lane_ids), stops, places, description)


@dataclass(frozen=True)
class SegmentCheck:
    """One lane of a route against the 12 m bus: ``s0..s1`` its route arc lengths; ``ok``
    unless ``reasons`` (each names the measure, the limit and where)."""

    lane_id: str
    s0: float
    s1: float
    is_connector: bool
    reasons: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.reasons


def route_segments(
    road_map: RoadMap, lane_ids: Sequence[str], params: VehicleParams = BUS
) -> list[SegmentCheck]:
    """Per lane of the route: may a bus use it, is it wide enough, does the route bend
    tighter than ``BUS_MIN_RADIUS`` there, and does the bus's swept footprint leave the
    drivable area by more than ``SWEEP_TOLERANCE`` (rear axle ``SWEEP_END_MARGIN`` m from
    either end of the route checked, as ``routes.bus_feasibility`` does)."""
    ref = build_route_reference(road_map, lane_ids)
    radius = route_radius(ref)
    at, exc = swept_excursion(road_map, ref, params)
    inner = (at >= ref.s[0] + SWEEP_END_MARGIN) & (at <= ref.s[-1] - SWEEP_END_MARGIN)
    at_lane = ref.lane_index[np.clip(np.searchsorted(ref.s, at), 0, len(ref.s) - 1)]
    out = []
    for k, lid in enumerate(lane_ids):
        ln = road_map.lanes[lid]
        on = ref.lane_index == k
        s0 = float(ref.s[on][0]) if on.any() else math.nan
        s1 = float(ref.s[on][-1]) if on.any() else math.nan
        reasons = []
        if not ln.allows_bus:
            reasons.append("the bus may not use this lane")
        if ln.width < MIN_LANE_WIDTH:
            reasons.append(f"{ln.width:.2f} m wide < {MIN_LANE_WIDTH:.2f} m")
        if on.any():
            j = int(np.argmin(np.where(on, radius, np.inf)))
            if radius[j] < BUS_MIN_RADIUS:
                reasons.append(
                    f"bends at radius {radius[j]:.1f} m < {BUS_MIN_RADIUS:.1f} m "
                    f"at s={ref.s[j]:.0f} m"
                )
        mine = inner & (at_lane == k)
        if mine.any():
            j = int(np.argmax(np.where(mine, exc, -np.inf)))
            if exc[j] > SWEEP_TOLERANCE:
                reasons.append(
                    f"the swept footprint leaves the drivable area by {exc[j]:.2f} m > "
                    f"{SWEEP_TOLERANCE:.2f} m at s={at[j]:.0f} m"
                )
        out.append(SegmentCheck(lid, s0, s1, ln.is_connector, tuple(reasons)))
    return out


__all__ = [
    "LineError",
    "LineSpec",
    "SegmentCheck",
    "lanes_for_edges",
    "lanes_for_stops",
    "make_route",
    "read_line",
    "route_segments",
]
