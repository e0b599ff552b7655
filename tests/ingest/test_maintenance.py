"""Housekeeping: failed enqueues are retried; orphan objects are swept, referenced ones kept."""

from __future__ import annotations

from services.ingest.maintenance import requeue_pending, sweep_unreferenced


def test_requeue_and_sweep(sqlite_api, clip_bytes):
    api = sqlite_api

    def down(clip):
        raise ConnectionError("broker down")

    api.app.state.services.enqueue = down
    clip = api.post(clip_bytes(0)).json()["clip"]
    assert requeue_pending(api.registry, down) == 0
    assert requeue_pending(api.registry, api.recorder) == 1
    assert api.recorder.clip_ids == [clip["id"]] and api.registry.clips_to_enqueue() == ()

    orphan = api.store.put_bytes(b"published, then the row insert crashed")
    artifact = api.store.put_bytes(b"a model artifact")
    api.registry.register_model_version(
        model_name="planner", artifact_sha256=artifact, config={}, metrics={}
    )
    young = sweep_unreferenced(api.registry, api.store, older_than_s=3600)
    assert young.deleted == () and young.kept == 3  # too young to be an orphan for sure
    report = sweep_unreferenced(api.registry, api.store, older_than_s=-1)
    assert report.deleted == (orphan,) and report.kept == 2
    assert api.store.exists(clip["sha256"]) and api.store.exists(artifact)
    assert not api.store.exists(orphan)
