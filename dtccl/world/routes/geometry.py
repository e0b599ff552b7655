"""A route's lanes on a map: checked (``check_route``), joined into one centerline
(``route_polyline``), measured, with the stops along it and a guardrail beside it. Every
function takes the ``RoadMap``: nothing here loads a network or reads the catalogue."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from dtccl.errors import UserFacingError
from dtccl.geometry import FloatArray, polyline_lengths
from dtccl.world.map.build import offset_polyline_mitred
from dtccl.world.map.types import BusStop, RoadEdge, RoadMap
from dtccl.world.routes.types import BusRoute

GUARDRAIL_OFFSET = 0.15  # m, declared guardrails stand this far beyond the lane's right edge


class RouteError(UserFacingError, ValueError):
    """A lane sequence is not a drivable route on the map (unknown lane, broken link, ...)."""


def check_route(road_map: RoadMap, lane_ids: Sequence[str]) -> None:
    """Raise ``RouteError`` unless ``lane_ids`` are map lanes, each a successor of the last."""
    if not lane_ids:
        raise RouteError("a route needs at least one lane")
    for lid in lane_ids:
        if lid not in road_map.lanes:
            raise RouteError(f"map {road_map.name!r} has no lane {lid!r}")
    for a, b in itertools.pairwise(lane_ids):
        if b not in road_map.lanes[a].successors:
            raise RouteError(f"on map {road_map.name!r}, lane {b!r} does not follow {a!r}")


def route_polyline(road_map: RoadMap, lane_ids: Sequence[str]) -> tuple[FloatArray, FloatArray]:
    """The route's centerline ``(P, 2)`` and the arc length where each lane starts ``(L + 1,)``.

    ``starts[i]`` is where ``lane_ids[i]`` begins and ``starts[-1]`` is the route length.
    Lanes are joined end to start; a gap between two lanes, if any, is bridged by a straight
    segment counted in the earlier lane.
    """
    pieces: list[FloatArray] = []
    first_index: list[int] = []
    count = 0
    for lid in lane_ids:
        c = road_map.lane(lid).centerline
        if pieces and np.linalg.norm(c[0] - pieces[-1][-1]) < 1e-6:
            first_index.append(count - 1)
            c = c[1:]
        else:
            first_index.append(count)
        pieces.append(c)
        count += len(c)
    poly = np.concatenate(pieces)
    cum = polyline_lengths(poly)
    return poly, np.append(cum[first_index], cum[-1])


def route_length(road_map: RoadMap, route: BusRoute | Sequence[str]) -> float:
    """Length (m) of ``route`` (a ``BusRoute`` or a lane-id sequence) on ``road_map``."""
    lane_ids = route.lane_ids if isinstance(route, BusRoute) else route
    return float(route_polyline(road_map, lane_ids)[1][-1])


def route_bus_stops(
    road_map: RoadMap, lane_ids: Sequence[str]
) -> list[tuple[BusStop, float, float]]:
    """Bus stops on the route's lanes as ``(stop, s_start, s_end)`` (route arc lengths), by s."""
    _, starts = route_polyline(road_map, lane_ids)
    index = {lid: i for i, lid in enumerate(lane_ids)}
    out = []
    for stop in road_map.bus_stops:
        i = index.get(stop.lane_id)
        if i is None:
            continue
        scale = (starts[i + 1] - starts[i]) / max(road_map.lanes[stop.lane_id].length, 1e-9)
        out.append((stop, starts[i] + stop.start_s * scale, starts[i] + stop.end_s * scale))
    return sorted(out, key=lambda t: t[1])


def guardrail_edge(
    road_map: RoadMap,
    lane_ids: Sequence[str],
    s_start: float,
    s_end: float,
    edge_id: str,
    offset: float = GUARDRAIL_OFFSET,
) -> RoadEdge:
    """A guardrail ``offset`` m beyond the right edge of the route's lanes, ``s_start..s_end``."""
    poly, starts = route_polyline(road_map, lane_ids)
    cum = polyline_lengths(poly)
    s = np.linspace(s_start, s_end, max(math.ceil((s_end - s_start) / 2.0), 1) + 1)
    center = np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], 1)
    idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(lane_ids) - 1)
    half = np.array([road_map.lanes[lane_ids[i]].width / 2.0 for i in idx])
    normals = offset_polyline_mitred(center, 1.0) - center  # (K, 2), left of travel
    pts = center - normals * (half + offset)[:, None]
    return RoadEdge(id=edge_id, points=pts, kind="guardrail")
