"""A catalogue route's reference by name: built on its (overlaid) network, memoised in the
process and pickled next to the map."""

from __future__ import annotations

from dtccl.world.catalogue.networks import load_network, network_key
from dtccl.world.catalogue.routes import catalogue, get_route
from dtccl.world.map.cache import cache_key, cached
from dtccl.world.routes.reference import REFERENCE_VERSION, build_route_reference
from dtccl.world.routes.types import RouteReference

_REFERENCES: dict[tuple, RouteReference] = {}


def route_reference(name: str, step: float = 0.5) -> RouteReference:
    """The reference of catalogue route ``name`` on its (overlaid) network, cached.

    Memoised in the process and pickled next to the map (``refs/`` in the cache folder), keyed
    by the network's inputs, the catalogue file and ``REFERENCE_VERSION``.
    """
    route = get_route(name)
    memo = (name, step, route.network, route.lane_ids)  # a world's route of the same name
    hit = _REFERENCES.get(memo)
    if hit is not None:
        return hit
    # A world's route is keyed by its lanes too (the catalogue's by the catalogue's digest).
    extra = () if name in catalogue().routes else (list(route.lane_ids),)
    key = cache_key(REFERENCE_VERSION, network_key(route.network), catalogue().sha256, step, *extra)
    ref = cached(
        "refs",
        f"{route.network}-{name}",
        key,
        lambda: build_route_reference(load_network(route.network), route, step),
        RouteReference,
    )
    _REFERENCES[memo] = ref
    return ref
