"""The bus-route catalogue and the route reference (arc-length sampling of a route).

Routes are frozen in ``dtccl/world/catalogue/data/routes.json`` (written by
``python -m dtccl.world.catalogue.survey``): an explicit lane-id sequence per route (lane ->
connector -> lane ..., each consecutive pair linked by ``successors``), the bus stops it
serves, its hotspot ``places``, the bus-feasibility measures it passed with (informative) and
the overlays it declares:

- ``guardrails``: arc-length intervals of the route along which a guardrail stands
  ``GUARDRAIL_OFFSET`` m beyond the right edge of the route's lane. They are our annotation
  (OSM carries no guardrails here) for the ``slow_lead_guardrail`` hotspot;
  ``dtccl.world.catalogue.networks.load_network`` adds them to the map as
  ``RoadEdge(kind="guardrail")``.
- ``bus_stops`` (top level): stops we annotate (on Braunschweig and Ingolstadt, which have
  none, and on an Adlershof route that passes no DRT stop).

Lookups by name go to the catalogue first, then to the active user world
(``dtccl.world.catalogue.user_world``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from dtccl.errors import UserFacingError
from dtccl.world.catalogue.user_world import active_world
from dtccl.world.map.types import BusStop, RoadEdge, RoadMap
from dtccl.world.routes.geometry import GUARDRAIL_OFFSET, guardrail_edge
from dtccl.world.routes.types import BusRoute, route_from_doc

ROUTES_FILE = Path(__file__).with_name("data") / "routes.json"


class UnknownRouteError(UserFacingError, ValueError):
    """No route of that name is in the catalogue."""


@dataclass(frozen=True)
class GuardrailOverlay:
    """A guardrail declared along route ``route`` between arc lengths ``s_start``..``s_end``."""

    id: str
    network: str
    route: str
    s_start: float
    s_end: float
    offset: float = GUARDRAIL_OFFSET


@dataclass(frozen=True)
class Catalogue:
    """The frozen routes, the guardrails they declare, the stops annotated per network, and
    the sha256 of the file (a cache key of everything built from it)."""

    routes: dict[str, BusRoute]
    guardrails: tuple[GuardrailOverlay, ...]
    bus_stops: dict[str, tuple[BusStop, ...]]  # network -> annotated stops
    sha256: str


@cache
def catalogue() -> Catalogue:
    import hashlib

    raw = ROUTES_FILE.read_bytes()
    data = json.loads(raw)
    routes: dict[str, BusRoute] = {}
    guardrails: list[GuardrailOverlay] = []
    for r in data["routes"]:
        routes[r["name"]] = route_from_doc(r)
        for g in r.get("guardrails", ()):
            guardrails.append(
                GuardrailOverlay(
                    g["id"],
                    r["network"],
                    r["name"],
                    float(g["s_start"]),
                    float(g["s_end"]),
                    float(g.get("offset", GUARDRAIL_OFFSET)),
                )
            )
    stops: dict[str, list[BusStop]] = {}
    for s in data.get("bus_stops", ()):
        stop = BusStop(s["id"], s["name"], s["lane_id"], float(s["start_s"]), float(s["end_s"]))
        stops.setdefault(s["network"], []).append(stop)
    return Catalogue(
        routes=routes,
        guardrails=tuple(guardrails),
        bus_stops={k: tuple(v) for k, v in stops.items()},
        sha256=hashlib.sha256(raw).hexdigest(),
    )


def list_routes() -> list[BusRoute]:
    """Every route of the catalogue (real networks first, then the procedural corridor)."""
    return list(catalogue().routes.values())


def get_route(name: str) -> BusRoute:
    """The catalogue route ``name``; raises ``UnknownRouteError`` listing the valid names."""
    routes = catalogue().routes
    if name in routes:
        return routes[name]
    world = active_world()
    if world is not None and name in world.routes:
        return world.routes[name]
    names = [*routes, *(world.routes if world is not None else ())]
    raise UnknownRouteError(f"unknown route {name!r}; valid names: {', '.join(names)}")


def guardrail_overlays(network: str) -> tuple[GuardrailOverlay, ...]:
    """The guardrails the catalogue declares on ``network``."""
    return tuple(g for g in catalogue().guardrails if g.network == network)


def network_overlays(
    network: str, road_map: RoadMap
) -> tuple[tuple[RoadEdge, ...], tuple[BusStop, ...]]:
    """(guardrail road edges, annotated bus stops) the catalogue adds to ``network``."""
    cat = catalogue()
    known = {s.id for s in road_map.bus_stops}
    stops = tuple(s for s in cat.bus_stops.get(network, ()) if s.id not in known)
    edges = tuple(
        guardrail_edge(road_map, cat.routes[g.route].lane_ids, g.s_start, g.s_end, g.id, g.offset)
        for g in guardrail_overlays(network)
    )
    return edges, stops
