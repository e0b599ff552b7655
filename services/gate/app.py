"""The gate's web app (FastAPI): the dashboard page and the JSON it is made of.

Routes: ``/`` (the page), ``/dashboard/disengagements.png`` (the plot), ``/fleet`` (buses
with online from Zenoh liveliness and their last status), ``/fleet/versions`` (kilometres
and disengagements per version), the registry's read-only routes (``/models``,
``/models/{name}/versions``, ``/promotions``, ...: ``services.registry.routes``, whose own
``/fleet`` this one replaces with a superset), ``/healthz``, ``/readyz``.

``create_app(settings, registry=, link=, monitor=)``: with a ``link`` (or a ``monitor``) the
fleet view has liveliness and statuses; without one ``online`` is ``null``. The caller owns
the link: closing it undeclares the monitor's subscription too.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError, ProgrammingError

from dtccl.protocol.link import Link
from services.fleet.monitor import FleetMonitor
from services.gate.config import GateAppSettings
from services.gate.deps import GateState
from services.gate.routes import router
from services.registry.access import Access, FailureThrottle
from services.registry.errors import SchemaMissingError
from services.registry.repository import Registry
from services.registry.routes import registry_router


async def _registry_unavailable(request: Request, exc: Exception) -> JSONResponse:
    """A database that is down or was never migrated: 503 with the reason, not a 500."""
    detail = str(exc) if isinstance(exc, SchemaMissingError) else None
    if detail is None:
        try:
            await run_in_threadpool(request.app.state.registry.ping)
            detail = str(getattr(exc, "orig", exc)).splitlines()[0]
        except Exception as e:  # the clearer reason: down, or not migrated
            detail = str(e).splitlines()[0]
    return JSONResponse({"detail": f"registry unavailable: {detail}"}, status_code=503)


def create_app(
    settings: GateAppSettings | None = None,
    *,
    registry: Registry | None = None,
    link: Link | None = None,
    monitor: FleetMonitor | None = None,
) -> FastAPI:
    settings = settings or GateAppSettings()
    if registry is None:
        url = settings.resolved_database_url()
        if url.startswith("sqlite:///"):
            settings.data_dir.mkdir(parents=True, exist_ok=True)
        registry = Registry(url)
    if monitor is None and link is not None:
        monitor = FleetMonitor(link)  # reads only: the ingest bridge records bus reports
    app = FastAPI(
        title="DTCCL gate dashboard",
        version="1",
        description="Model versions with lineage and gate figures, promotions, the fleet.",
    )
    app.state.gate = GateState(settings, registry, monitor)
    app.state.registry = registry  # the registry's routes read it
    app.state.access = Access(
        FailureThrottle(settings.auth_max_failures, settings.auth_window_s),
        open_reads=settings.open_reads(),
    )
    for error in (OperationalError, ProgrammingError, SchemaMissingError):
        app.add_exception_handler(error, _registry_unavailable)
    app.include_router(router)  # first: its /fleet wins over the registry's
    shadowed = {"/fleet"}
    for route in registry_router.routes:
        if getattr(route, "path", None) not in shadowed:
            app.router.routes.append(route)
    return app


__all__ = ["create_app"]
