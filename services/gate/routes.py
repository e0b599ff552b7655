"""The gate web app's own routes: the dashboard page and its plot, ``/fleet``,
``/fleet/versions``, ``/login`` / ``/logout`` (the browser's token cookie), ``/healthz``,
``/readyz`` (the registry's routes are ``services.registry.routes``). Every read needs a
viewer token where reads are not open (``services.registry.access``); the page sends a
browser without one to ``/login``."""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import parse_qs

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

from services.gate import service
from services.gate.deps import StateDep
from services.gate.page import render_login, render_page
from services.gate.schemas import BusViewOut, VersionTallyOut
from services.registry.access import COOKIE, authenticate, require_viewer

router = APIRouter(tags=["dashboard"])
READ = [Depends(require_viewer)]
MAX_LOGIN_BYTES = 4096


@router.get("/fleet", response_model=list[BusViewOut], tags=["fleet"], dependencies=READ)
def fleet(state: StateDep) -> list[BusViewOut]:
    """Every bus: registry row, online now (liveliness; null without a link), last status;
    unregistered buses that are online or report appear too."""
    rows = service.fleet_buses(
        state.registry, state.monitor, timeout_s=state.settings.fleet_alive_timeout_s
    )
    return [BusViewOut.model_validate(b) for b in rows]


@router.get(
    "/fleet/versions", response_model=list[VersionTallyOut], tags=["fleet"], dependencies=READ
)
def fleet_versions(state: StateDep) -> list[VersionTallyOut]:
    """Kilometres and disengagements per running version (since this app started)."""
    return [VersionTallyOut.model_validate(t) for t in service.fleet_versions(state.monitor)]


def _page_caller(request: Request) -> bool:
    """Whether the page may be shown: reads open, or a viewer token (header or cookie)."""
    try:
        require_viewer(
            request,
            request.headers.get("authorization"),
            request.cookies.get(COOKIE),
        )
    except HTTPException as e:
        if e.status_code == 429:
            raise
        return False
    return True


@router.get("/", response_class=HTMLResponse)
def dashboard(state: StateDep, allowed: Annotated[bool, Depends(_page_caller)]) -> Response:
    """The dashboard page (a browser without a token is sent to ``/login``)."""
    if not allowed:
        return RedirectResponse("/login", status_code=303)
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


@router.get("/dashboard/disengagements.png", response_class=Response, dependencies=READ)
async def disengagements_png(state: StateDep) -> Response:
    """Disengagements per 100 km over time, one line per version (PNG)."""
    history = [] if state.monitor is None else state.monitor.snapshot()[2]
    png = await run_in_threadpool(service.disengagement_plot, history)  # matplotlib: ~50 ms
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})


@router.get("/login", response_class=HTMLResponse, include_in_schema=False)
def login_page() -> HTMLResponse:
    """A form for a viewer (or operator) token; the browser keeps it as a cookie."""
    return HTMLResponse(render_login())


@router.post("/login", include_in_schema=False)
async def login(request: Request) -> Response:
    """Check the posted token (a form field ``token``) and keep it in an HttpOnly,
    SameSite=Strict cookie: what the page's own requests then send."""
    body = await request.body()
    if len(body) > MAX_LOGIN_BYTES:
        raise HTTPException(413, f"a login form is at most {MAX_LOGIN_BYTES} bytes")
    token = (parse_qs(body.decode("utf-8", "replace")).get("token") or [""])[0].strip()
    try:  # checked even where reads are open: the cookie must hold a real token
        await run_in_threadpool(authenticate, request, token or None, "viewer", always=True)
    except HTTPException as e:
        if e.status_code != 401:
            raise
        return HTMLResponse(render_login(str(e.detail)), status_code=401)
    response = RedirectResponse("/", status_code=303)
    secure = request.url.scheme == "https"  # behind TLS the cookie never travels in clear
    response.set_cookie(COOKIE, token, httponly=True, samesite="strict", path="/", secure=secure)
    return response


@router.post("/logout", include_in_schema=False)
def logout() -> Response:
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(COOKIE, path="/")
    return response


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
