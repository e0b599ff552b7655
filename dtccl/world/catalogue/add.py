"""Adding to a user's world (``dtccl world import``, ``dtccl routes add``): a network or a
route, checked first, refused if the catalogue or the world has the name. The world folder,
its index and ``active_world`` are ``dtccl.world.catalogue.user_world``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from dtccl.world.catalogue.networks import NETWORKS
from dtccl.world.catalogue.routes import list_routes
from dtccl.world.catalogue.user_world import (
    UserWorld,
    WorldError,
    WorldNetwork,
    active_world,
    check_name,
    read_world,
    write_world,
)
from dtccl.world.routes.types import BusRoute


def _copy_in(src: Path, dest: Path) -> None:
    """Copy ``src`` to ``dest`` atomically (no half-written copy)."""
    from dtccl.atomic import atomic_file

    dest.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as fin, atomic_file(dest) as fout:
        shutil.copyfileobj(fin, fout)


def add_network(
    root: Path,
    name: str,
    net_file: Path,
    stop_files: tuple[Path, ...] = (),
    *,
    lines: Path | None = None,
) -> WorldNetwork:
    """Import the SUMO network ``net_file`` (with ``<busStop>`` files, and a ptlines file of
    its bus lines) into world ``root`` as ``name``: it is read and checked first
    (``NetworkImportError`` names the file), then copied in and indexed. A name the catalogue
    or the world already uses is refused."""
    from dtccl.world.map.cache import file_sha256
    from dtccl.world.map.sumo_import import import_sumo_network

    check_name("network", name)
    world = read_world(root)
    if name in NETWORKS or name in world.networks:
        raise WorldError(f"network {name!r} exists already; pick another --name")
    import_sumo_network(net_file, name=name, bus_stop_files=stop_files)  # raises naming the file
    suffix = ".net.xml.gz" if net_file.name.endswith(".gz") else ".net.xml"
    rel = f"networks/{name}{suffix}"
    stops_rel = tuple(f"networks/{name}.stops{k}.xml" for k in range(len(stop_files)))
    for src, rel_stop in zip(stop_files, stops_rel, strict=True):
        _copy_in(src, root / rel_stop)
    lines_rel = f"networks/{name}.ptlines.xml" if lines is not None else ""
    if lines is not None:
        _copy_in(lines, root / lines_rel)
    _copy_in(net_file, root / rel)
    entry = WorldNetwork(name, rel, file_sha256(root / rel), str(net_file), stops_rel, lines_rel)
    write_world(UserWorld(root, {**world.networks, name: entry}, world.routes))
    return entry


def add_route(root: Path, route: BusRoute) -> None:
    """Index ``route`` in world ``root`` (its network must be the catalogue's or the world's)."""
    check_name("route", route.name)
    world = read_world(root)
    if route.name in world.routes or route.name in {r.name for r in list_routes()}:
        raise WorldError(f"route {route.name!r} exists already; pick another name")
    if route.network not in world.networks and route.network not in NETWORKS:
        raise WorldError(f"unknown network {route.network!r} (import it with `dtccl world import`)")
    write_world(UserWorld(root, world.networks, {**world.routes, route.name: route}))


def default_route_names() -> list[str]:
    """The routes a split covers when none are named: the active world's when it has any,
    else the catalogue's (so the shipped default splits stay exactly as they were)."""
    world = active_world()
    if world is not None and world.routes:
        return list(world.routes)
    return [r.name for r in list_routes()]


__all__ = [
    "UserWorld",
    "WorldError",
    "WorldNetwork",
    "active_world",
    "add_network",
    "add_route",
    "default_route_names",
    "read_world",
    "write_world",
]
