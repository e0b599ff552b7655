"""The gate web app's own routes: the dashboard page and its plot, ``/fleet``,
``/fleet/versions``, ``/healthz``, ``/readyz`` (the registry's read-only routes are
``services.registry.routes``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response

from services.gate import service
from services.gate.deps import StateDep
from services.gate.page import render_page
from services.gate.schemas import BusViewOut, VersionTallyOut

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
