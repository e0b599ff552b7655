"""Bridge fixtures: real Zenoh on loopback (an in-process router), a SQLite registry with
registered buses, a filesystem object store, and real clip files (tests/protocol's helpers)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "protocol"))


@pytest.fixture(scope="session")
def clip_files(tmp_path_factory):
    """``clip_files(bus_id, n)``: paths of ``n`` real clips of ``bus_id`` (made once)."""
    from link_testing import write_clips

    cache: dict[tuple[str, int], list[Path]] = {}

    def make(bus_id: str = "bus-07", n: int = 1) -> list[Path]:
        if (bus_id, n) not in cache:
            folder = tmp_path_factory.mktemp(f"clips-{bus_id}")
            cache[(bus_id, n)] = write_clips(folder, bus_id, n)
        return cache[(bus_id, n)]

    return make


@dataclass
class Cloud:
    registry: Any
    store: Any
    recorder: Any
    tokens: dict[str, str]

    def objects(self) -> list[str]:
        return [k for k, _ in self.store.iter_keys()]

    def rows(self) -> list[str]:
        return sorted(c.id for c in self.registry.list_clips(limit=500).items)


@pytest.fixture
def cloud(tmp_path):
    from services.ingest.intake import EnqueueRecorder
    from services.registry import Registry, upgrade_database
    from services.store import FilesystemObjectStore

    url = f"sqlite:///{tmp_path / 'registry.db'}"
    upgrade_database(url)
    registry = Registry(url)
    tokens = {b: registry.register_bus(b)[1] for b in ("bus-07", "bus-08", "bus-09")}
    registry.set_bus_disabled("bus-09", True)
    yield Cloud(registry, FilesystemObjectStore(tmp_path / "store"), EnqueueRecorder(), tokens)
    registry.dispose()
