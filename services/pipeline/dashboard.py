"""The gate's dashboard app: the registry's read-only routes (models with lineage, aliases,
the promotion log with every gate decision's figures, the fleet) and health checks. A page
rendering them is still to come; the JSON is what it will read."""

from __future__ import annotations

from fastapi import FastAPI

from services.pipeline.config import PipelineSettings
from services.registry import Registry
from services.registry.api import registry_router


def create_dashboard(settings: PipelineSettings | None = None, *, registry: Registry | None = None):
    settings = settings or PipelineSettings()
    app = FastAPI(title="DTCCL gate dashboard")
    app.state.registry = registry or Registry(settings.resolved_database_url())
    app.include_router(registry_router)

    @app.get("/healthz")
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz")
    def readyz() -> dict[str, str]:
        app.state.registry.ping()
        return {"status": "ready"}

    return app


__all__ = ["create_dashboard"]
