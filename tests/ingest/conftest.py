"""Ingest fixtures: real clip files (the clip tests' corridor clip, made once, and variants
of it with other ids), an app on SQLite or the real PostgreSQL, and a registered bus."""

from __future__ import annotations

from dataclasses import replace

import pytest
from ingest_setup import make_api
from registry_setup import BACKENDS, database_url, postgres_database


@pytest.fixture(scope="session")
def base_record():
    """The clip tests' clip: a cut-in on the corridor, 131 frames, from bus-07."""
    from clips.conftest import CLIP_FRAMES, make_record

    from dtccl.generation.generator import GeneratorConfig, generate_scenarios, split_specs

    config = GeneratorConfig(horizon_steps=CLIP_FRAMES - 1 - 20)
    specs = split_specs("cut_in", 1, seed=3, routes=["corridor-main"], config=config)
    (scenario,) = generate_scenarios(specs, config=config)
    return make_record(scenario)


@pytest.fixture(scope="session")
def clip_bytes(base_record, tmp_path_factory):
    """``clip_bytes(n, bus_id=..., clip_id=...)``: the bytes of a real clip file, a variant
    of the base record (cached per arguments)."""
    from dtccl.clips.writer import write_clip

    folder = tmp_path_factory.mktemp("ingest-clips")
    cache: dict[tuple, bytes] = {}

    def make(n: int = 0, *, bus_id: str = "bus-07", clip_id: str | None = None, **meta) -> bytes:
        key = (n, bus_id, clip_id, tuple(sorted(meta.items())))
        if key not in cache:
            m = base_record.metadata
            metadata = replace(
                m, bus_id=bus_id, clip_id=clip_id or f"{bus_id}-{m.takeover_time_ns + n}", **meta
            )
            path = write_clip(
                replace(base_record, metadata=metadata), folder / f"{len(cache)}.mcap"
            )
            cache[key] = path.read_bytes()
        return cache[key]

    return make


@pytest.fixture(scope="session")
def postgres_db():
    yield from postgres_database()


@pytest.fixture(params=BACKENDS)
def api(request, postgres_db, tmp_path):
    api = make_api(database_url(request.param, postgres_db, tmp_path), tmp_path)
    yield api
    api.client.close()
    api.registry.dispose()


@pytest.fixture
def sqlite_api(tmp_path):
    api = make_api(database_url("sqlite", None, tmp_path), tmp_path)
    yield api
    api.client.close()
    api.registry.dispose()


@pytest.fixture
def small_api(tmp_path):
    """An app whose clip cap (100 kB) is under a real clip's size."""
    api = make_api(database_url("sqlite", None, tmp_path), tmp_path, max_clip_bytes=100_000)
    yield api
    api.client.close()
    api.registry.dispose()
