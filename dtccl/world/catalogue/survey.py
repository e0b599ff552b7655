"""Find the catalogue's routes and places on the maps and freeze them in ``data/routes.json``.

Run ``python -m dtccl.world.catalogue.survey`` after a change to a network, the importer or the
specs below; it rewrites ``routes.json`` (commit it) and prints a summary. Nothing at runtime
imports this module: routes are read from the frozen file so that they stay stable.

Each ``RouteSpec`` names the lanes a route must pass in order (``waypoints``: bus-stop ids or
lane ids); consecutive waypoints are joined by the shortest path the bus can drive
(``bus_lane_path``: successors only, no U-turns, only through ``BusGraph``-feasible lanes and
junction transitions, a turn costing ``TURN_PENALTY`` m more than going straight), then the
route is extended backwards by ``lead_in`` m before its first waypoint and forwards by
``lead_out`` m after the last (feasibly, straight on where possible), so that every place on it
has room before and after. Then, on the map without overlays:

1. straight stretches where the route's lane is the rightmost one get a declared guardrail
   (``find_guardrail_stretches``; at most ``max_guardrails`` per route);
2. with the guardrails added, ``find_route_places`` finds the hotspot places;
3. ``routes.check_bus_feasible`` must pass on the whole route (else the survey fails): no bend
   tighter than ``BUS_MIN_RADIUS``, no lane narrower than ``MIN_LANE_WIDTH``, and the bus
   footprint swept along the reference stays on the drivable area.

Bus feasibility decides where routes can go. With its rear axle on the lane centre, the bus's
front overhang swings out on every bend (about 8.6² / 2R m), so in Adlershof's 3.2 m lanes a
left bend or turn is only drivable where the junction area or a lane beside takes that swing;
SUMO's right-turn connectors (radius 4-6 m) are never drivable. Routes are therefore long
straight runs with the few wide turns that pass.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import sys
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from dtccl.geometry import FloatArray, polyline_lengths
from dtccl.vehicle import BUS
from dtccl.world.catalogue.routes import ROUTES_FILE
from dtccl.world.map.types import BusStop, RoadMap
from dtccl.world.routes.geometry import (
    RouteError,
    check_route,
    guardrail_edge,
    route_bus_stops,
    route_polyline,
)
from dtccl.world.routes.reference import (
    BUS_MIN_RADIUS,
    MIN_LANE_WIDTH,
    SWEEP_SPACING,
    SWEEP_TOLERANCE,
    build_route_reference,
    check_bus_feasible,
    find_guardrail_stretches,
    find_route_places,
    footprint_excursion,
    path_radius,
    reference_line,
)
from dtccl.world.routes.types import BusRoute

CONTEXT = 30.0  # m of the lanes before and after a connector its local check looks at
# The local checks sample the footprint twice as densely and allow 5 cm less than the route
# check, so that a route of locally ok pieces does not fail it between samples.
LOCAL_SPACING = SWEEP_SPACING / 2.0
LOCAL_TOLERANCE = SWEEP_TOLERANCE - 0.05
TURN_PENALTY = 50.0  # m, what a (feasible) left or right turn costs over going straight


@dataclass(frozen=True)
class RouteSpec:
    name: str
    network: str
    waypoints: tuple[str, ...]  # bus-stop ids or lane ids, in driving order
    description: str = ""
    lead_in: float = 80.0  # m of route before the first waypoint
    lead_out: float = 160.0  # m of route after the last waypoint
    max_guardrails: int = 1
    declare_guardrails: bool = True


# Bus stops we annotate (positions in m along the lane): on Braunschweig and Ingolstadt, which
# have none, and one on Adlershof, where no DRT stop lies on the Wagner-Régeny-Straße route
# (the DRT stops sit on side streets that the bus can only leave through tight turns).
ANNOTATED_STOPS: dict[str, tuple[BusStop, ...]] = {
    "adlershof": (
        BusStop("ad-wagner-regeny", "Wagner-Régeny-Straße", "-334308447#1_1", 40.0, 58.0),
    ),
    "braunschweig": (BusStop("bs-south-arm", "Süd (after the signal)", "2_3", 10.0, 28.0),),
    "ingolstadt": (
        BusStop("in-hindenburg-west", "Hindenburgstraße (westbound)", "54169280#1_2", 10.0, 28.0),
    ),
}

# Every route is a run the bus can drive (see the module docstring). The real routes' waypoints
# pin both ends (lead_in = lead_out = 0): no lane the bus can drive continues beyond them.
SPECS: tuple[RouteSpec, ...] = (
    RouteSpec(
        "adlershof-rudower-chaussee",
        "adlershof",
        ("670062912#1_1", "bs1", "143308532#5_1"),
        "Rudower Chaussee south-westbound from S-Bahnhof Adlershof past HU, straight through "
        "every junction (the science park's side streets are reached only through turns of "
        "4-7 m radius, which the bus cannot take)",
        lead_in=0.0,
        lead_out=0.0,
    ),
    RouteSpec(
        "adlershof-adlergestell",
        "adlershof",
        ("-334308447#2_1", "ad-wagner-regeny", "40191607#1_2"),
        "Wagner-Régeny-Straße, left onto Rudower Chaussee past S-Bahnhof Adlershof, permissive "
        "left onto Adlergestell (the stop is our annotation)",
        lead_in=0.0,
        lead_out=0.0,
    ),
    RouteSpec(
        "braunschweig-east-south",
        "braunschweig",
        ("-5_6", "bs-south-arm", "7.40_3"),
        "east arm, permissive left at the signal into the south arm's general lanes (the "
        "bus-only lane beside them is 3.0 m wide and the west arm's lanes 2.6-2.9 m: too narrow "
        "for the 2.55 m bus; the stop is our annotation)",
        lead_in=0.0,
        lead_out=0.0,
    ),
    RouteSpec(
        "ingolstadt-hindenburg-west",
        "ingolstadt",
        ("30399663#1_2", "in-hindenburg-west", "54169280#2_2"),
        "Ringlerstraße, right at the signal onto Hindenburgstraße westbound (straight on from "
        "the north-east arm the bus's front sweeps over the kerb; the stop is our annotation)",
        lead_in=0.0,
        lead_out=0.0,
    ),
    RouteSpec(
        "corridor-main",
        "corridor",
        ("corridor-west", "corridor-north"),
        "the procedural corridor: stop, merge, permissive left at J1, guardrail, signalised "
        "pedestrian crossing J2, stop",
        lead_in=0.0,
        lead_out=0.0,
        declare_guardrails=False,
    ),
)


def _crop(points: FloatArray, a: float, b: float) -> FloatArray:
    """The part of the polyline ``points`` between arc lengths ``a`` and ``b``."""
    cum = polyline_lengths(points)
    a, b = max(a, 0.0), min(b, float(cum[-1]))
    inner = points[(cum > a) & (cum < b)]
    ends = [
        np.array([np.interp(x, cum, points[:, 0]), np.interp(x, cum, points[:, 1])]) for x in (a, b)
    ]
    return np.vstack([ends[0], inner, ends[1]])


def _join(pieces: list[FloatArray]) -> FloatArray:
    out = [pieces[0]]
    for p in pieces[1:]:
        out.append(p[1:] if np.linalg.norm(p[0] - out[-1][-1]) < 1e-6 else p)
    return np.concatenate(out)


class BusGraph:
    """Where on ``road_map`` the bus can drive, checked locally and memoised.

    The local checks are those of ``routes.check_bus_feasible`` on pieces of route, with the
    reference built the same way: ``lane_ok`` on a road lane alone (its width, its bends, the
    footprint swept with the bus wholly on it), ``transition_ok`` on road lane -> connector ->
    road lane with ``CONTEXT`` m of the lanes either side (the connector's width, the bends
    around it, the footprint swept from 12 m before the connector to 12 m after it). A route
    made of ok lanes and transitions is very nearly feasible; ``survey`` checks it whole.
    """

    def __init__(self, road_map: RoadMap, step: float = 0.5) -> None:
        self.road_map = road_map
        self.step = step
        self._lane: dict[str, bool] = {}
        self._transition: dict[tuple[str, str, str], bool] = {}

    def _usable(self, lid: str) -> bool:
        ln = self.road_map.lanes[lid]
        return ln.allows_bus and ln.turn != "uturn" and ln.width >= MIN_LANE_WIDTH

    def _passes(self, poly: FloatArray, sweep: tuple[float, float], bend: tuple[float, float]):
        s, xy, yaw = reference_line(poly, self.step)
        radius = path_radius(xy, yaw)
        window = (s >= bend[0]) & (s <= bend[1])
        if window.any() and radius[window].min() < BUS_MIN_RADIUS:
            return False
        at = np.arange(max(sweep[0], 0.0), min(sweep[1], s[-1]) + 1e-9, LOCAL_SPACING)
        exc = footprint_excursion(self.road_map, s, xy, yaw, at, BUS)
        return not len(exc) or float(exc.max()) <= LOCAL_TOLERANCE

    def lane_ok(self, lid: str) -> bool:
        hit = self._lane.get(lid)
        if hit is None:
            ln = self.road_map.lanes[lid]
            hit = self._usable(lid) and self._passes(
                ln.centerline,
                (BUS.rear_overhang, ln.length - BUS.front_offset),
                (0.0, ln.length),
            )
            self._lane[lid] = hit
        return hit

    def transition_ok(self, p: str, c: str, q: str) -> bool:
        """Can the bus go from road lane ``p`` through connector ``c`` into road lane ``q``?"""
        key = (p, c, q)
        hit = self._transition.get(key)
        if hit is None:
            lanes = self.road_map.lanes
            hit = self._usable(c) and self._usable(p) and self._usable(q)
            if hit:
                lp, lc = lanes[p].length, lanes[c].length
                poly = _join(
                    [
                        _crop(lanes[p].centerline, lp - CONTEXT, lp),
                        lanes[c].centerline,
                        _crop(lanes[q].centerline, 0.0, CONTEXT),
                    ]
                )
                a = min(CONTEXT, lp)  # where the connector starts on the piece
                margin = BUS.front_offset + BUS.rear_overhang
                hit = self._passes(poly, (a - margin, a + lc + margin), (a - 5.0, a + lc + 5.0))
            self._transition[key] = hit
        return hit

    def next_steps(self, lid: str) -> list[tuple[str, str]]:
        """Feasible ``(connector, road lane)`` steps forward from road lane ``lid``."""
        lanes = self.road_map.lanes
        return [
            (c, q)
            for c in lanes[lid].successors
            for q in lanes[c].successors
            if self.lane_ok(q) and self.transition_ok(lid, c, q)
        ]

    def prev_steps(self, lid: str) -> list[tuple[str, str]]:
        """Feasible ``(connector, road lane)`` steps backward from road lane ``lid``."""
        lanes = self.road_map.lanes
        return [
            (c, p)
            for c in lanes[lid].predecessors
            for p in lanes[c].predecessors
            if self.lane_ok(p) and self.transition_ok(p, c, lid)
        ]


def _step_cost(road_map: RoadMap, c: str, q: str) -> float:
    lanes = road_map.lanes
    turn = TURN_PENALTY if lanes[c].turn in ("left", "right") else 0.0
    return lanes[c].length + lanes[q].length + turn


def bus_lane_path(
    graph: BusGraph, start: str, goal: str, *, avoid: frozenset[str] = frozenset()
) -> list[str]:
    """Cheapest bus-feasible lane path ``start .. goal`` (road lanes, both included).

    Steps are ``BusGraph.next_steps``; the cost is the length driven plus ``TURN_PENALTY`` per
    turn. Raises ``RouteError`` when the bus cannot get there.
    """
    road_map = graph.road_map
    for lid in (start, goal):
        if lid not in road_map.lanes or road_map.lanes[lid].is_connector:
            raise RouteError(f"map {road_map.name!r}: {lid!r} is not a road lane")
        if not graph.lane_ok(lid):
            raise RouteError(f"map {road_map.name!r}: the bus cannot drive lane {lid!r}")
    if start == goal:
        return [start]
    dist = {start: 0.0}
    prev: dict[str, tuple[str, str]] = {}
    heap = [(0.0, start)]
    while heap:
        d, lid = heapq.heappop(heap)
        if lid == goal:
            break
        if d > dist.get(lid, math.inf):
            continue
        for c, q in graph.next_steps(lid):
            if q in avoid:
                continue
            nd = d + _step_cost(road_map, c, q)
            if nd < dist.get(q, math.inf):
                dist[q] = nd
                prev[q] = (lid, c)
                heapq.heappush(heap, (nd, q))
    if goal not in prev:
        raise RouteError(f"map {road_map.name!r}: no bus-feasible path from {start!r} to {goal!r}")
    path = [goal]
    while path[-1] != start:
        lid, c = prev[path[-1]]
        path += [c, lid]
    return path[::-1]


def _straight_first(road_map: RoadMap, steps: list[tuple[str, str]]) -> list[tuple[str, str]]:
    lanes = road_map.lanes
    return sorted(steps, key=lambda cq: (lanes[cq[0]].turn != "straight", -lanes[cq[1]].length))


def _extend_back(graph: BusGraph, lane_ids: list[str], length: float) -> list[str]:
    """Prepend feasible steps (straight ones first) until ``length`` m precede ``lane_ids[0]``."""
    out = list(lane_ids)
    have = 0.0
    while have < length:
        steps = [(c, p) for c, p in graph.prev_steps(out[0]) if p not in out]
        if not steps:
            break
        c, p = _straight_first(graph.road_map, steps)[0]
        out[:0] = [p, c]
        have += graph.road_map.lanes[c].length + graph.road_map.lanes[p].length
    return out


def _extend_forward(graph: BusGraph, lane_ids: list[str], length: float) -> list[str]:
    """Append feasible steps (straight ones first) until ``length`` m follow ``lane_ids[-1]``."""
    out = list(lane_ids)
    have = 0.0
    while have < length:
        steps = [(c, q) for c, q in graph.next_steps(out[-1]) if q not in out]
        if not steps:
            break
        c, q = _straight_first(graph.road_map, steps)[0]
        out += [c, q]
        have += graph.road_map.lanes[c].length + graph.road_map.lanes[q].length
    return out


def plan_route(
    road_map: RoadMap, spec: RouteSpec, graph: BusGraph | None = None
) -> tuple[list[str], list[str]]:
    """(lane ids, stop ids) of ``spec`` on ``road_map``."""
    graph = graph if graph is not None and graph.road_map is road_map else BusGraph(road_map)
    stops = {s.id: s for s in road_map.bus_stops}
    lanes = [stops[w].lane_id if w in stops else w for w in spec.waypoints]
    for w, lid in zip(spec.waypoints, lanes, strict=True):
        if lid not in road_map.lanes:
            raise RouteError(f"{spec.name}: waypoint {w!r} is neither a stop nor a lane")
    path = [lanes[0]]
    for a, b in itertools.pairwise(lanes):
        path += bus_lane_path(graph, a, b, avoid=frozenset(path[:-1]))[1:]
    first, last = spec.waypoints[0], spec.waypoints[-1]
    before = stops[first].start_s if first in stops else 0.0
    path = _extend_back(graph, path, spec.lead_in - before)
    last_len = road_map.lanes[path[-1]].length
    after = last_len - stops[last].end_s if last in stops else last_len
    path = _extend_forward(graph, path, spec.lead_out - after)
    check_route(road_map, path)
    on_route = [s.id for s, _, _ in route_bus_stops(road_map, path)]
    return path, on_route


def survey(road_map: RoadMap, spec: RouteSpec, graph: BusGraph | None = None) -> dict:
    """The JSON entry of ``spec``: lanes, stops, declared guardrails, places and the bus
    feasibility measures. Raises ``RouteError`` (``BusFeasibilityError``) when the planned
    route fails ``check_bus_feasible``."""
    lane_ids, stop_ids = plan_route(road_map, spec, graph)
    ref = build_route_reference(road_map, lane_ids)
    guardrails: list[dict[str, Any]] = []
    if spec.declare_guardrails:
        stretches = find_guardrail_stretches(road_map, ref)
        stretches.sort(key=lambda ab: -(ab[1] - ab[0]))
        for k, (a, b) in enumerate(sorted(stretches[: spec.max_guardrails])):
            guardrails.append(
                dict(id=f"guardrail:{spec.name}:{k}", s_start=round(a, 2), s_end=round(b, 2))
            )
    edges = tuple(
        guardrail_edge(road_map, lane_ids, g["s_start"], g["s_end"], g["id"]) for g in guardrails
    )
    overlaid = replace(road_map, road_edges=(*road_map.road_edges, *edges))
    ref = build_route_reference(overlaid, lane_ids)
    places = find_route_places(overlaid, lane_ids, ref=ref)
    route = BusRoute(spec.name, spec.network, tuple(lane_ids))
    bus = check_bus_feasible(overlaid, route, ref=ref)
    return dict(
        name=spec.name,
        network=spec.network,
        description=spec.description,
        length_m=round(float(route_polyline(road_map, lane_ids)[1][-1]), 1),
        min_radius_m=round(bus.min_radius, 1),
        min_lane_width_m=round(bus.min_width, 2),
        max_sweep_excursion_m=round(bus.max_excursion, 2),
        stop_ids=stop_ids,
        lane_ids=lane_ids,
        guardrails=guardrails,
        places=[
            dict(kind=p.kind, name=p.name, s=round(p.s, 2), lane_ids=list(p.lane_ids))
            for p in places
        ],
    )


def main(argv: list[str] | None = None) -> int:
    from dtccl.world.catalogue.networks import load_base_network

    entries = []
    maps: dict[str, RoadMap] = {}
    graphs: dict[str, BusGraph] = {}
    for spec in SPECS:
        if spec.network not in maps:
            base = load_base_network(spec.network)
            extra = ANNOTATED_STOPS.get(spec.network, ())
            maps[spec.network] = replace(base, bus_stops=(*base.bus_stops, *extra))
            graphs[spec.network] = BusGraph(maps[spec.network])
        entry = survey(maps[spec.network], spec, graphs[spec.network])
        entries.append(entry)
        kinds = sorted({p["kind"] for p in entry["places"]})
        print(
            f"{entry['name']:<28} {entry['network']:<13} {entry['length_m']:7.0f} m  "
            f"R>={entry['min_radius_m']:.1f} m  sweep {entry['max_sweep_excursion_m']:.2f} m  "
            f"stops {','.join(entry['stop_ids'])}  places {len(entry['places'])} {kinds}",
            file=sys.stderr,
        )
    data = dict(
        version=1,
        note="Written by python -m dtccl.world.catalogue.survey; guardrails and the bus_stops "
        "below are our annotations, not network data. min_radius_m, min_lane_width_m and "
        "max_sweep_excursion_m are what routes.check_bus_feasible measured (informative).",
        routes=entries,
        bus_stops=[
            dict(
                network=net,
                id=s.id,
                name=s.name,
                lane_id=s.lane_id,
                start_s=s.start_s,
                end_s=s.end_s,
            )
            for net, stops in ANNOTATED_STOPS.items()
            for s in stops
        ],
    )
    ROUTES_FILE.write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {ROUTES_FILE}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
