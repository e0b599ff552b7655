"""A user's world: networks and bus routes a user adds by command, kept in a folder of theirs.

The shipped networks (``networks.NETWORKS``) and routes (``data/routes.json``) never change
when a user adds theirs: a *world directory* holds them instead, chosen with ``--world DIR``
or ``$DTCCL_WORLD`` (``world_root``). Layout::

    DIR/world.json                 the index (format "dtccl.world/1"): networks and routes
    DIR/networks/NAME.net.xml[.gz] copies of the imported SUMO networks (and their stop files)

Every lookup of a network or route by name goes through ``active_world()``: the catalogue
first, then the active world (``networks.network_spec``, ``routes.get_route``,
``generator.route_world``), and a split without ``routes`` covers the world's routes when a
world with routes is active (``default_route_names``), the catalogue's otherwise. So one
environment variable reaches the generator, the simulator and every worker process.

Writes are atomic (``dtccl.atomic``) and happen only after the input was read and checked:
a bad file leaves the world as it was.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dtccl.errors import UserFacingError
from dtccl.world.route_types import BusRoute

WORLD_ENV = "DTCCL_WORLD"
WORLD_FILE = "world.json"
WORLD_FORMAT = "dtccl.world/1"
_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,62}$")


class WorldError(UserFacingError, ValueError):
    """A world directory, or what is added to it, is not usable (the message says why)."""


@dataclass(frozen=True)
class WorldNetwork:
    """An imported network: ``file`` and ``stop_files`` are relative to the world root."""

    name: str
    file: str
    sha256: str
    source: str  # where it was imported from (for the record)
    stop_files: tuple[str, ...] = ()
    lines_file: str = ""  # SUMO ptlines of its bus lines (an OSM import), "" if none


@dataclass(frozen=True)
class UserWorld:
    """The contents of one world directory (empty when it has no ``world.json`` yet)."""

    root: Path
    networks: dict[str, WorldNetwork] = field(default_factory=dict)
    routes: dict[str, BusRoute] = field(default_factory=dict)

    def network_path(self, name: str) -> Path:
        return self.root / self.networks[name].file

    def stop_paths(self, name: str) -> tuple[Path, ...]:
        return tuple(self.root / f for f in self.networks[name].stop_files)


def check_name(kind: str, name: str) -> str:
    """``name`` if it is a usable network / route name, else ``WorldError``."""
    if not _NAME.match(name):
        raise WorldError(
            f"bad {kind} name {name!r}: use 1-63 of a-z, 0-9, '-', '_', '.' (starting a-z0-9)"
        )
    return name


def world_root(explicit: str | os.PathLike[str] | None = None) -> Path | None:
    """The world directory in use: ``explicit``, else ``$DTCCL_WORLD``, else None."""
    raw = explicit if explicit is not None else os.environ.get(WORLD_ENV) or None
    return None if raw is None else Path(raw).expanduser().resolve()


def world_token() -> str:
    """Changes whenever the active world (or its index) changes: a key for caches."""
    root = world_root()
    if root is None:
        return ""
    index = root / WORLD_FILE
    try:
        return f"{root}:{index.stat().st_mtime_ns}"
    except FileNotFoundError:
        return f"{root}:-"


_CACHE: dict[str, UserWorld | None] = {}


def active_world() -> UserWorld | None:
    """The world of ``world_root()``, read once per change of its index; None without one."""
    token = world_token()
    if token not in _CACHE:
        root = world_root()
        _CACHE.clear()
        _CACHE[token] = None if root is None else read_world(root)
    return _CACHE[token]


def route_doc(route: BusRoute) -> dict[str, Any]:
    """The JSON form of a route (as ``data/routes.json`` writes one)."""
    return {
        "name": route.name,
        "network": route.network,
        "description": route.description,
        "lane_ids": list(route.lane_ids),
        "stop_ids": list(route.stop_ids),
        "places": [
            {"kind": p.kind, "name": p.name, "s": round(p.s, 2), "lane_ids": list(p.lane_ids)}
            for p in route.places
        ],
    }


def read_world(root: str | os.PathLike[str]) -> UserWorld:
    """Read ``root/world.json``; a folder without one is an empty world."""
    root = Path(root)
    index = root / WORLD_FILE
    if not index.exists():
        return UserWorld(root)
    try:
        doc = json.loads(index.read_text())
        if doc.get("format") != WORLD_FORMAT:
            raise WorldError(f"{index}: format {doc.get('format')!r}, want {WORLD_FORMAT!r}")
        networks = {
            n["name"]: WorldNetwork(
                n["name"],
                n["file"],
                n["sha256"],
                n.get("source", ""),
                tuple(n.get("stops", ())),
                n.get("lines", ""),
            )
            for n in doc.get("networks", ())
        }
        from dtccl.world.routes import route_from_doc

        routes = {r["name"]: route_from_doc(r) for r in doc.get("routes", ())}
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise WorldError(f"{index}: not a world index ({type(exc).__name__}: {exc})") from exc
    return UserWorld(root, networks, routes)


def write_world(world: UserWorld) -> None:
    """Write ``world``'s index atomically (the files it names must already be in place)."""
    from dtccl.atomic import atomic_file

    doc = {
        "format": WORLD_FORMAT,
        "networks": [
            {
                "name": n.name,
                "file": n.file,
                "sha256": n.sha256,
                "source": n.source,
                "stops": list(n.stop_files),
                "lines": n.lines_file,
            }
            for n in world.networks.values()
        ],
        "routes": [route_doc(r) for r in world.routes.values()],
    }
    world.root.mkdir(parents=True, exist_ok=True)
    with atomic_file(world.root / WORLD_FILE, "w", encoding="utf-8") as f:
        f.write(json.dumps(doc, indent=1) + "\n")
    _CACHE.clear()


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
    from dtccl.world.map_cache import file_sha256
    from dtccl.world.networks import NETWORKS
    from dtccl.world.sumo_import import import_sumo_network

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
    from dtccl.world.networks import NETWORKS
    from dtccl.world.routes import list_routes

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
    from dtccl.world.routes import list_routes

    return [r.name for r in list_routes()]


__all__ = [
    "WORLD_ENV",
    "UserWorld",
    "WorldError",
    "WorldNetwork",
    "active_world",
    "add_network",
    "add_route",
    "default_route_names",
    "read_world",
    "world_root",
    "world_token",
    "write_world",
]
