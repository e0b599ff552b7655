"""The ingest REST service: a thin FastAPI adapter over ``services.ingest.intake``.

``create_app(settings)`` builds the app with its registry, object store and ``enqueue`` hook
(injected, so that the Celery pipeline plugs in later and tests see what was enqueued).
Routes: ``POST /clips`` (a bus sends one MCAP file, ``Authorization: Bearer <bus token>``,
``X-Bus-Id: <bus>``), ``GET /clips``, ``GET /clips/{clip_id}``, ``/healthz``, ``/readyz``,
the registry's read-only routes (``/models``, ``/promotions``, ``/fleet``:
``services.registry.routes``); the OpenAPI document at ``/openapi.json``. Status codes:
docs/INGEST.md. The routes are ``services.ingest.routes``, what they depend on
``services.ingest.deps``.
"""

from __future__ import annotations

from fastapi import FastAPI

from services.ingest.config import IngestSettings
from services.ingest.deps import Services
from services.ingest.intake import Enqueue, EnqueueRecorder
from services.ingest.limits import IntakeLimiter, shared_limiter
from services.ingest.routes import clips, health
from services.registry.access import Access, FailureThrottle
from services.registry.migrate import upgrade_database
from services.registry.repository import Registry
from services.registry.routes import registry_router
from services.store.objects import FilesystemObjectStore


def create_app(
    settings: IngestSettings | None = None,
    *,
    registry: Registry | None = None,
    store: FilesystemObjectStore | None = None,
    enqueue: Enqueue | None = None,
    limiter: IntakeLimiter | None = None,
) -> FastAPI:
    """The ingest app. Defaults come from ``settings`` (``IngestSettings()``: env
    ``DTCCL_*``); ``enqueue`` defaults to an ``EnqueueRecorder``, ``limiter`` to the
    process's shared one of ``settings.intake_slots`` (``services.ingest.limits``)."""
    settings = settings or IngestSettings()
    if registry is None:
        url = settings.resolved_database_url()
        if url.startswith("sqlite:///"):
            settings.data_dir.mkdir(parents=True, exist_ok=True)
        registry = Registry(url)
    if settings.migrate_on_start:
        upgrade_database(registry.engine)
    app = FastAPI(
        title="DTCCL ingest",
        version="1",
        description="Disengagement clips from the fleet: intake, listing, verdicts.",
    )
    throttle = FailureThrottle(settings.auth_max_failures, settings.auth_window_s)
    app.state.services = Services(
        settings,
        registry,
        store or FilesystemObjectStore(settings.resolved_store_dir()),
        enqueue if enqueue is not None else EnqueueRecorder(),
        limiter or shared_limiter(settings.intake_slots),
        throttle,  # bus tokens and REST tokens fail into one count per client
    )
    app.state.access = Access(throttle, open_reads=settings.open_reads())
    app.state.registry = registry  # for the registry's read-only routes
    app.include_router(clips)
    app.include_router(registry_router)
    app.include_router(health)
    return app


__all__ = ["create_app"]
