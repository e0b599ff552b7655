"""The ingest test app: a FastAPI app over a given database with two registered buses
(``bus-07``, ``bus-08``), a store in a temp folder and an enqueue recorder."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class Api:
    client: Any
    app: Any
    token: str
    other_token: str
    recorder: Any
    store: Any
    registry: Any

    def post(self, body: bytes, *, bus: str = "bus-07", token: str | None = None, **headers):
        headers = {
            "X-Bus-Id": bus,
            "Authorization": f"Bearer {self.token if token is None else token}",
            "Content-Type": "application/octet-stream",
            **headers,
        }
        return self.client.post("/clips", content=body, headers=headers)


def make_api(db_url: str, tmp_path, *, max_clip_bytes: int = 4 << 20) -> Api:
    from fastapi.testclient import TestClient

    from services.ingest.app import create_app
    from services.ingest.config import IngestSettings
    from services.ingest.intake import EnqueueRecorder
    from services.registry import Registry
    from services.store import FilesystemObjectStore

    registry = Registry(db_url)
    _, token = registry.register_bus("bus-07")
    _, other = registry.register_bus("bus-08")
    store = FilesystemObjectStore(tmp_path / "store")
    recorder = EnqueueRecorder()
    settings = IngestSettings(
        data_dir=tmp_path,
        database_url=db_url,
        max_clip_bytes=max_clip_bytes,
        migrate_on_start=False,  # database_url() migrated it (test_api checks the default)
    )
    app = create_app(settings, registry=registry, store=store, enqueue=recorder)
    return Api(TestClient(app), app, token, other, recorder, store, registry)
