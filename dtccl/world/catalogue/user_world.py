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
from dataclasses import dataclass, field
from pathlib import Path

from dtccl.errors import UserFacingError
from dtccl.world.routes.types import BusRoute, route_doc, route_from_doc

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
