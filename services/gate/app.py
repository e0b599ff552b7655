"""The gate's web app (FastAPI): the dashboard page and the JSON it is made of.

Routes: ``/`` (the page), ``/dashboard/disengagements.png`` (the plot), ``/fleet`` (buses
with online from Zenoh liveliness and their last status), ``/fleet/versions`` (kilometres
and disengagements per version), the registry's read-only routes (``/models``,
``/models/{name}/versions``, ``/promotions``, ...: ``services.registry.api``, whose own
``/fleet`` this one replaces with a superset), ``/healthz``, ``/readyz``.

``create_app(settings, registry=, link=, monitor=)``: with a ``link`` (or a ``monitor``) the
fleet view has liveliness and statuses; without one ``online`` is ``null``. The caller owns
the link: closing it undeclares the monitor's subscription too.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_settings import NoDecode
from sqlalchemy.exc import OperationalError, ProgrammingError

from dtccl.protocol.link import Link
from dtccl.protocol.settings_util import split_csv
from services.gate import service
from services.gate.page import render_page
from services.ingest.fleet import FleetMonitor
from services.registry.api import registry_router
from services.registry.config import RegistrySettings
from services.registry.errors import SchemaMissingError
from services.registry.repository import Registry

CommaList = Annotated[list[str], NoDecode]


class GateAppSettings(RegistrySettings):
    """Plus ``DTCCL_ZENOH_CONNECT`` (empty here: no fleet link unless given) and
    ``DTCCL_FLEET_ALIVE_TIMEOUT_S`` (how long ``/fleet`` waits for liveliness replies)."""

    zenoh_connect: CommaList = Field(default_factory=list)
    # The folder of this party's TLS identity (dtccl fleet enroll): <name>.pem, <name>.key,
    # ca.pem; required with tls/ endpoints (docs/SECURITY.md)
    zenoh_tls_dir: Path | None = None
    fleet_alive_timeout_s: float = Field(default=0.5, gt=0, le=10)

    @field_validator("zenoh_connect", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_csv(v)  # comma-separated in the environment


class BusViewOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    description: str
    disabled: bool
    running_version: str | None
    last_seen_at: datetime | None
    online: bool | None  # None: this app has no Zenoh link
    km: float | None
    takeovers: int | None
    events: int | None  # clips the bus recorded (sent or still in its spool)
    clips_acked: int | None  # ... of which ingest acknowledged (stored)
    clips_dropped: int | None  # ... that its full spool had to drop
    spool_depth: int | None
    route: str | None


class VersionTallyOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    version: str
    buses: int
    km: float
    takeovers: int
    per_100km: float | None


class _State:
    def __init__(self, settings: GateAppSettings, registry: Registry, monitor: FleetMonitor | None):
        self.settings, self.registry, self.monitor = settings, registry, monitor


def _state(request: Request) -> _State:
    state: _State = request.app.state.gate
    return state


StateDep = Annotated[_State, Depends(_state)]
router = APIRouter(tags=["dashboard"])


@router.get("/fleet", response_model=list[BusViewOut], tags=["fleet"])
def fleet(state: StateDep) -> list[BusViewOut]:
    """Every bus: registry row, online now (liveliness; null without a link), last status;
    unregistered buses that are online or report appear too."""
    rows = service.fleet_buses(
        state.registry, state.monitor, timeout_s=state.settings.fleet_alive_timeout_s
    )
    return [BusViewOut.model_validate(b) for b in rows]


@router.get("/fleet/versions", response_model=list[VersionTallyOut], tags=["fleet"])
def fleet_versions(state: StateDep) -> list[VersionTallyOut]:
    """Kilometres and disengagements per running version (since this app started)."""
    return [VersionTallyOut.model_validate(t) for t in service.fleet_versions(state.monitor)]


@router.get("/", response_class=HTMLResponse)
def dashboard(state: StateDep) -> HTMLResponse:
    """The dashboard page."""
    html = render_page(
        versions=service.version_rows(state.registry),
        promotions=service.promotion_rows(state.registry),
        buses=service.fleet_buses(
            state.registry, state.monitor, timeout_s=state.settings.fleet_alive_timeout_s
        ),
        tallies=service.fleet_versions(state.monitor),
        liveliness=state.monitor is not None,
    )
    return HTMLResponse(html)


@router.get("/dashboard/disengagements.png", response_class=Response)
async def disengagements_png(state: StateDep) -> Response:
    """Disengagements per 100 km over time, one line per version (PNG)."""
    history = [] if state.monitor is None else state.monitor.snapshot()[2]
    png = await run_in_threadpool(service.disengagement_plot, history)  # matplotlib: ~50 ms
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})


@router.get("/healthz", tags=["health"])
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", tags=["health"])
def readyz(state: StateDep) -> Any:
    try:
        state.registry.ping()
    except Exception as e:  # report, do not crash: this is what readyz is for
        return JSONResponse({"status": "not ready", "detail": str(e)[:300]}, status_code=503)
    return {"status": "ready"}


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
    app.state.gate = _State(settings, registry, monitor)
    app.state.registry = registry  # the registry's read-only routes read it
    for error in (OperationalError, ProgrammingError, SchemaMissingError):
        app.add_exception_handler(error, _registry_unavailable)
    app.include_router(router)  # first: its /fleet wins over the registry's
    shadowed = {"/fleet"}
    for route in registry_router.routes:
        if getattr(route, "path", None) not in shadowed:
            app.router.routes.append(route)
    return app


__all__ = ["BusViewOut", "GateAppSettings", "VersionTallyOut", "create_app"]
