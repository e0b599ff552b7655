"""The ingest REST service on SQLite and the real PostgreSQL: store, resend, list, get."""

from __future__ import annotations

import hashlib


def test_post_stores_then_resend_is_acked_not_stored_twice(api, clip_bytes):
    body = clip_bytes(0)
    sha = hashlib.sha256(body).hexdigest()
    r = api.post(body)
    assert r.status_code == 201, r.text
    out = r.json()
    clip = out["clip"]
    assert out["status"] == "stored"
    assert r.headers["location"] == f"/clips/{clip['id']}"
    assert clip["sha256"] == sha and clip["size_bytes"] == len(body)
    assert (clip["bus_id"], clip["frames"], clip["takeover_frame"]) == ("bus-07", 131, 50)
    assert clip["verdict"] is None and clip["enqueued_at"] is not None
    assert api.store.get_bytes(sha) == body
    assert api.recorder.clip_ids == [clip["id"]]

    again = api.post(body)
    assert again.status_code == 200
    assert again.json() == {"status": "duplicate", "clip": clip}
    assert api.recorder.clip_ids == [clip["id"]]  # not enqueued twice
    assert api.client.get("/clips").json()["total"] == 1


def test_get_clip_with_verdict_and_filters(api, clip_bytes):
    ids = [api.post(clip_bytes(n)).json()["clip"]["id"] for n in range(2)]
    api.registry.record_verdict(
        clip_id=ids[0],
        verdict="kept",
        reasons={"collision": 4, "ttc": 2},
        failures=4,
        runs=5,
        detail="planner failed in 4 of 5 replays: collision (4), ttc (2)",
        policy_version="base-0.1.0",
    )
    got = api.client.get(f"/clips/{ids[0]}").json()
    assert got["verdict"]["verdict"] == "kept"
    assert got["verdict"]["reasons"] == {"collision": 4, "ttc": 2}
    assert got["verdict"]["detail"].startswith("planner failed in 4 of 5")
    assert api.client.get(f"/clips/{ids[1]}").json()["verdict"] is None

    def listed(**params):
        page = api.client.get("/clips", params=params)
        assert page.status_code == 200, page.text
        return [c["id"] for c in page.json()["items"]]

    assert sorted(listed()) == sorted(ids)
    assert listed(verdict="kept") == [ids[0]]
    assert listed(verdict="pending") == [ids[1]]
    assert listed(bus_id="bus-08") == []
    assert len(listed(limit=1)) == 1 and len(listed(limit=1, offset=1)) == 1
    missing = api.client.get("/clips/nope")
    assert missing.status_code == 404 and missing.json() == {"detail": "no clip 'nope'"}
    bad = api.client.get("/clips", params={"verdict": "maybe"})
    assert bad.status_code == 422


def test_health_and_openapi(sqlite_api):
    c = sqlite_api.client
    assert c.get("/healthz").json() == {"status": "ok"}
    ready = c.get("/readyz")
    assert ready.status_code == 200
    assert ready.json() == {"status": "ready", "checks": {"database": "ok", "store": "ok"}}
    doc = c.get("/openapi.json").json()
    assert {"/clips", "/clips/{clip_id}", "/healthz", "/readyz"} <= set(doc["paths"])
    post = doc["paths"]["/clips"]["post"]
    assert "application/octet-stream" in post["requestBody"]["content"]
    assert {"201", "200", "401", "403", "409", "413", "422"} <= set(post["responses"])


def test_readyz_reports_an_unwritable_store(tmp_path, sqlite_api):
    from services.store import FilesystemObjectStore

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    sqlite_api.app.state.services.store = FilesystemObjectStore(blocker)
    r = sqlite_api.client.get("/readyz")
    assert r.status_code == 503
    assert r.json()["status"] == "not ready" and r.json()["checks"]["database"] == "ok"
    assert r.json()["checks"]["store"] != "ok"


def test_default_app_on_the_embedded_default(tmp_path, monkeypatch):
    """``create_app()`` from the environment alone: SQLite and the store under the data dir."""
    from fastapi.testclient import TestClient

    from services.ingest.app import create_app

    monkeypatch.delenv("DTCCL_DATABASE_URL", raising=False)
    monkeypatch.setenv("DTCCL_DATA_DIR", str(tmp_path / "data"))
    app = create_app()
    with TestClient(app) as c:
        assert c.get("/readyz").status_code == 200
    assert (tmp_path / "data" / "registry.db").is_file()
    assert (tmp_path / "data" / "store" / "tmp").is_dir()
    app.state.services.registry.dispose()
