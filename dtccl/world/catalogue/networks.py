"""Registry of named road networks: ``load_network(name) -> RoadMap``.

- ``adlershof``: Berlin-Adlershof (``DRT/osm.net.xml`` of the eclipse-sumo wheel, OSM-derived)
  with the named bus stops of ``DRT/drtstops.xml``.
- ``braunschweig``: a Braunschweig research intersection with bus-only lanes
  (``fokr_bs_demo/fokr_bs.net.xml.gz``); it has no bus stops of its own, ours are annotations.
- ``ingolstadt``: an Ingolstadt research intersection (``fkk_in/ingolstadt.net.xml.gz``).
- ``corridor``: ``procedural_corridor(seed=0)``, the small test corridor.

A SUMO network is imported once and cached on disk (``dtccl.world.map.cache``) keyed by the
file's sha256 and ``IMPORTER_VERSION``; later loads unpickle it. Then the overlays declared by
the route catalogue (``dtccl/world/catalogue/data/routes.json``) are added: guardrails along the
stretches where the ``slow_lead_guardrail`` hotspot happens and bus stops annotated where the
network has none. Both are our annotations, not OSM data. Loaded maps are memoised in the
process (``clear_memory_cache`` forgets them).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from dtccl.errors import UserFacingError
from dtccl.world.map.cache import cache_key, cached, file_sha256
from dtccl.world.map.sumo_wheel import sumo_game_dir
from dtccl.world.map.types import RoadMap

OSM_ATTRIBUTION = "© OpenStreetMap contributors (ODbL), via Eclipse SUMO"
PROCEDURAL_VERSION = 2  # bump when procedural_corridor changes


class UnknownNetworkError(UserFacingError, ValueError):
    """No network of that name is registered."""


@dataclass(frozen=True)
class NetworkSpec:
    """A registered network. ``source`` and ``bus_stop_files`` are relative to the eclipse-sumo
    wheel's ``tools/game`` folder; ``source=None`` means procedural."""

    name: str
    description: str
    source: str | None = None
    bus_stop_files: tuple[str, ...] = ()
    attribution: str = ""
    seed: int = 0


NETWORKS: dict[str, NetworkSpec] = {
    spec.name: spec
    for spec in (
        NetworkSpec(
            "adlershof",
            "Berlin-Adlershof, 2.6 x 3.3 km, with the DRT demo's named bus stops",
            "DRT/osm.net.xml",
            ("DRT/drtstops.xml",),
            OSM_ATTRIBUTION,
        ),
        NetworkSpec(
            "braunschweig",
            "Braunschweig research intersection with bus-only lanes (one 46-link signal)",
            "fokr_bs_demo/fokr_bs.net.xml.gz",
            (),
            OSM_ATTRIBUTION,
        ),
        NetworkSpec(
            "ingolstadt",
            "Ingolstadt research intersection (two signals)",
            "fkk_in/ingolstadt.net.xml.gz",
            (),
            OSM_ATTRIBUTION,
        ),
        NetworkSpec("corridor", "procedural test corridor (procedural_corridor(seed=0))"),
    )
}

_LOADED: dict[str, RoadMap] = {}


def list_networks() -> list[str]:
    """Names of the registered networks."""
    return list(NETWORKS)


def network_spec(name: str) -> NetworkSpec:
    """The shipped network ``name``, else the active user world's (``world_index``)."""
    spec = NETWORKS.get(name)
    if spec is not None:
        return spec
    from dtccl.world.catalogue.user_world import active_world

    world = active_world()
    if world is not None and name in world.networks:
        # Absolute paths: ``sumo_game_dir() / source`` is then the world's file itself.
        return NetworkSpec(
            name,
            f"imported from {world.networks[name].source}",
            str(world.network_path(name)),
            tuple(str(p) for p in world.stop_paths(name)),
        )
    names = [*NETWORKS, *(world.networks if world is not None else ())]
    raise UnknownNetworkError(f"unknown network {name!r}; valid names: {', '.join(names)}")


def network_files(name: str) -> tuple[Path, ...]:
    """The files network ``name`` is built from (network first); empty when procedural."""
    spec = network_spec(name)
    if spec.source is None:
        return ()
    game = sumo_game_dir()
    return (game / spec.source, *(game / f for f in spec.bus_stop_files))


def network_key(name: str) -> str:
    """Cache key of the imported (overlay-free) network: its inputs' hashes and versions."""
    from dtccl.world.map.sumo_import import IMPORTER_VERSION

    spec = network_spec(name)
    if spec.source is None:
        return cache_key("procedural", PROCEDURAL_VERSION, spec.name, spec.seed)
    return cache_key(
        "sumo", IMPORTER_VERSION, spec.name, [file_sha256(p) for p in network_files(name)]
    )


def _build_base(name: str) -> RoadMap:
    spec = network_spec(name)
    if spec.source is None:
        from dtccl.world.map.procedural import procedural_corridor

        return procedural_corridor(spec.seed)
    from dtccl.world.map.sumo_import import import_sumo_network

    net_file, *stop_files = network_files(name)
    road_map = import_sumo_network(
        net_file, name=name, attribution=spec.attribution, bus_stop_files=stop_files
    )
    return replace(road_map)  # a fresh object: no lazily built index travels into the pickle


def load_base_network(name: str) -> RoadMap:
    """Network ``name`` as imported, without the route catalogue's overlays (disk-cached)."""
    spec = network_spec(name)
    if spec.source is None:  # builds in milliseconds: not worth a cache file
        return _build_base(name)
    return cached("maps", name, network_key(name), lambda: _build_base(name), RoadMap)


def load_network(name: str) -> RoadMap:
    """Network ``name`` with the route catalogue's overlays (guardrails, annotated stops).

    Raises ``UnknownNetworkError`` (a ``ValueError``) naming the valid names.
    """
    key = f"{name}:{network_spec(name).source}"  # a world's network of the same name differs
    hit = _LOADED.get(key)
    if hit is not None:
        return hit
    base = load_base_network(name)
    from dtccl.world.catalogue.routes import network_overlays

    edges, stops = network_overlays(name, base)
    road_map = base
    if edges or stops:
        road_map = replace(
            base, road_edges=(*base.road_edges, *edges), bus_stops=(*base.bus_stops, *stops)
        )
    _LOADED[key] = road_map
    return road_map


def clear_memory_cache() -> None:
    """Forget the maps loaded in this process (the disk cache stays)."""
    _LOADED.clear()
