"""Find the catalogue's routes and places on the maps and freeze them in ``data/routes.json``.

Run ``python -m dtccl.world.route_survey`` after a change to a network, the importer or the
specs below; it rewrites ``routes.json`` (commit it) and prints a summary. Nothing at runtime
imports this module: routes are read from the frozen file so that they stay stable.

Each ``RouteSpec`` names the lanes a route must pass in order (``waypoints``: bus-stop ids or
lane ids); consecutive waypoints are joined by the shortest bus path over the lane graph
(``routes.plan_lane_path``: successors only, no U-turns), then the route is extended backwards
by ``lead_in`` m before its first waypoint and forwards by ``lead_out`` m after the last, so
that every place on it has room before and after. Then, on the map without overlays:

1. straight stretches where the route's lane is the rightmost one get a declared guardrail
   (``find_guardrail_stretches``; at most ``max_guardrails`` per route);
2. with the guardrails added, ``find_route_places`` finds the hotspot places.
"""

from __future__ import annotations

import itertools
import json
import sys
from dataclasses import dataclass, replace

from dtccl.world.map_types import BusStop, RoadMap
from dtccl.world.routes import (
    ROUTES_FILE,
    RouteError,
    build_route_reference,
    check_route,
    find_guardrail_stretches,
    find_route_places,
    guardrail_edge,
    plan_lane_path,
    route_bus_stops,
    route_polyline,
)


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


# Bus stops we annotate where a network has none (positions in m along the lane).
ANNOTATED_STOPS: dict[str, tuple[BusStop, ...]] = {
    "braunschweig": (BusStop("bs-south", "Süd (bus lane)", "7_2", 8.0, 26.0),),
    "ingolstadt": (BusStop("in-hindenburg", "Hindenburgstraße", "28639688#2_2", 10.0, 28.0),),
}

SPECS: tuple[RouteSpec, ...] = (
    RouteSpec(
        "adlershof-dlr-bahnhof",
        "adlershof",
        ("bs12", "bs0"),
        "DLR to S-Bahnhof Adlershof through the science park, then Rudower Chaussee",
    ),
    RouteSpec(
        "adlershof-hu-isas",
        "adlershof",
        ("bs1", "bs15", "bs20"),
        "HU (Rudower Chaussee) via KWB to ISAS",
    ),
    RouteSpec(
        "adlershof-isas-dlr",
        "adlershof",
        ("bs20", "bs11", "bs12"),
        "ISAS via BTB to DLR",
    ),
    RouteSpec(
        "braunschweig-west-south",
        "braunschweig",
        ("-4_3", "bs-south"),
        "west arm, right turn at the signal, into the bus-only lane of the south arm "
        "(the stop is our annotation)",
    ),
    RouteSpec(
        "ingolstadt-hindenburg",
        "ingolstadt",
        ("737320747#3_2", "in-hindenburg", "726514449_2"),
        "Hindenburgstraße eastbound through both signals (the stop is our annotation)",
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


def _extend_back(road_map: RoadMap, lane_ids: list[str], length: float) -> list[str]:
    """Prepend predecessors (straight ones first) until ``length`` m precede ``lane_ids[0]``."""
    lanes = road_map.lanes
    out = list(lane_ids)
    have = 0.0
    while have < length:
        preds = [
            p
            for p in lanes[out[0]].predecessors
            if lanes[p].allows_bus and lanes[p].turn != "uturn" and p not in out
        ]
        if not preds:
            break
        preds.sort(key=lambda p: (lanes[p].turn not in ("straight", "none"), -lanes[p].length))
        out.insert(0, preds[0])
        have += lanes[preds[0]].length
    return out


def _extend_forward(road_map: RoadMap, lane_ids: list[str], length: float) -> list[str]:
    """Append successors (straight ones first) until ``length`` m follow ``lane_ids[-1]``."""
    lanes = road_map.lanes
    out = list(lane_ids)
    have = 0.0
    while have < length:
        succ = [
            p
            for p in lanes[out[-1]].successors
            if lanes[p].allows_bus and lanes[p].turn != "uturn" and p not in out
        ]
        if not succ:
            break
        succ.sort(key=lambda p: (lanes[p].turn not in ("straight", "none"), -lanes[p].length))
        out.append(succ[0])
        have += lanes[succ[0]].length
    return out


def plan_route(road_map: RoadMap, spec: RouteSpec) -> tuple[list[str], list[str]]:
    """(lane ids, stop ids) of ``spec`` on ``road_map``."""
    stops = {s.id: s for s in road_map.bus_stops}
    lanes = [stops[w].lane_id if w in stops else w for w in spec.waypoints]
    for w, lid in zip(spec.waypoints, lanes, strict=True):
        if lid not in road_map.lanes:
            raise RouteError(f"{spec.name}: waypoint {w!r} is neither a stop nor a lane")
    path = [lanes[0]]
    for a, b in itertools.pairwise(lanes):
        path += plan_lane_path(road_map, a, b, avoid=frozenset(path[:-1]))[1:]
    first, last = spec.waypoints[0], spec.waypoints[-1]
    before = stops[first].start_s if first in stops else 0.0
    path = _extend_back(road_map, path, spec.lead_in - before)
    last_len = road_map.lanes[path[-1]].length
    after = last_len - stops[last].end_s if last in stops else last_len
    path = _extend_forward(road_map, path, spec.lead_out - after)
    check_route(road_map, path)
    on_route = [s.id for s, _, _ in route_bus_stops(road_map, path)]
    return path, on_route


def survey(road_map: RoadMap, spec: RouteSpec) -> dict:
    """The JSON entry of ``spec``: lanes, stops, declared guardrails and places."""
    lane_ids, stop_ids = plan_route(road_map, spec)
    ref = build_route_reference(road_map, lane_ids)
    guardrails = []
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
    return dict(
        name=spec.name,
        network=spec.network,
        description=spec.description,
        length_m=round(float(route_polyline(road_map, lane_ids)[1][-1]), 1),
        stop_ids=stop_ids,
        lane_ids=lane_ids,
        guardrails=guardrails,
        places=[
            dict(kind=p.kind, name=p.name, s=round(p.s, 2), lane_ids=list(p.lane_ids))
            for p in places
        ],
    )


def main(argv: list[str] | None = None) -> int:
    from dtccl.world.networks import load_base_network

    entries = []
    maps: dict[str, RoadMap] = {}
    for spec in SPECS:
        if spec.network not in maps:
            base = load_base_network(spec.network)
            extra = ANNOTATED_STOPS.get(spec.network, ())
            maps[spec.network] = replace(base, bus_stops=(*base.bus_stops, *extra))
        entry = survey(maps[spec.network], spec)
        entries.append(entry)
        kinds = sorted({p["kind"] for p in entry["places"]})
        print(
            f"{entry['name']:<24} {entry['network']:<13} {entry['length_m']:7.0f} m  "
            f"stops {','.join(entry['stop_ids'])}  places {len(entry['places'])} {kinds}",
            file=sys.stderr,
        )
    data = dict(
        version=1,
        note="Written by python -m dtccl.world.route_survey; guardrails and the bus_stops "
        "below are our annotations, not network data.",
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
