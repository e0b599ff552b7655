"""``intake_clip`` without HTTP: the function the Zenoh bridge calls."""

from __future__ import annotations

import pytest

from services.ingest.intake import (
    CONFLICT,
    INVALID_CLIP,
    TOO_LARGE,
    WRONG_BUS,
    EnqueueRecorder,
    IntakeError,
    intake_clip,
)


@pytest.fixture
def parts(tmp_path):
    from registry_setup import database_url

    from services.registry import Registry
    from services.store import FilesystemObjectStore

    registry = Registry(database_url("sqlite", None, tmp_path))
    registry.register_bus("bus-07")
    yield registry, FilesystemObjectStore(tmp_path / "store"), EnqueueRecorder()
    registry.dispose()


def test_intake_kinds(parts, clip_bytes):
    registry, store, recorder = parts

    def take(data, bus_id="bus-07", max_bytes=4 << 20):
        return intake_clip(
            data,
            bus_id=bus_id,
            registry=registry,
            store=store,
            max_bytes=max_bytes,
            enqueue=recorder,
        )

    body = clip_bytes(3)
    chunks = [body[i : i + 100_000] for i in range(0, len(body), 100_000)]
    first = take(chunks)  # chunked, as a Zenoh bridge may hand it over
    assert first.created and first.clip.bus_id == "bus-07"
    assert not take(body).created and recorder.clip_ids == [first.clip.id]
    for data, kwargs, kind in [
        (b"junk", {}, INVALID_CLIP),
        (body, {"max_bytes": 1024}, TOO_LARGE),
        (clip_bytes(3, software_version="x"), {}, CONFLICT),
        (body, {"bus_id": "bus-08"}, WRONG_BUS),
        (clip_bytes(4, bus_id="bus-08"), {}, WRONG_BUS),
    ]:
        with pytest.raises(IntakeError) as err:
            take(data, **kwargs)
        assert err.value.kind == kind, (kind, err.value.detail)
    assert registry.list_clips().total == 1


def test_concurrent_resends_store_once(api, clip_bytes):
    """Two copies of one clip arriving at once (two ingest replicas, a bus retrying): one
    is stored, the other acked as a duplicate; one row, one object."""
    from concurrent.futures import ThreadPoolExecutor

    body = clip_bytes(7)

    def take(_):
        return intake_clip(
            body,
            bus_id="bus-07",
            registry=api.registry,
            store=api.store,
            max_bytes=4 << 20,
            enqueue=api.recorder,
        )

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(take, range(4)))
    assert sorted(r.created for r in results) == [False, False, False, True]
    assert len({r.clip.id for r in results}) == 1
    assert api.registry.list_clips().total == 1
    assert len([p for p in (api.store.root / "objects").rglob("*") if p.is_file()]) == 1
