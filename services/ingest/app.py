"""The ingest REST service: a thin FastAPI adapter over ``services.ingest.intake``.

``create_app(settings)`` builds the app with its registry, object store and ``enqueue`` hook
(injected, so that the Celery pipeline plugs in later and tests see what was enqueued).
Routes: ``POST /clips`` (a bus sends one MCAP file, ``Authorization: Bearer <bus token>``,
``X-Bus-Id: <bus>``), ``GET /clips``, ``GET /clips/{clip_id}``, ``/healthz``, ``/readyz``,
the registry's read-only routes (``/models``, ``/promotions``, ``/fleet``:
``services.registry.api``); the OpenAPI document at ``/openapi.json``. Status codes: docs/INGEST.md.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from services.ingest.config import IngestSettings
from services.ingest.intake import (
    CONFLICT,
    INVALID_CLIP,
    TOO_LARGE,
    UNKNOWN_BUS,
    WRONG_BUS,
    Enqueue,
    EnqueueRecorder,
    IntakeError,
    intake_clip,
)
from services.ingest.limits import FailureThrottle, IntakeBusy, IntakeLimiter, shared_limiter
from services.ingest.schemas import (
    ClipOut,
    ClipPage,
    ErrorOut,
    HealthOut,
    IntakeOut,
    ReadyOut,
    ValidationErrorOut,
)
from services.registry.api import registry_router
from services.registry.errors import AuthError, NotFoundError
from services.registry.migrate import upgrade_database
from services.registry.records import BusEntry
from services.registry.repository import MAX_PAGE, PENDING, Registry
from services.store.objects import FilesystemObjectStore

STATUS_OF_KIND = {
    TOO_LARGE: 413,
    INVALID_CLIP: 422,
    WRONG_BUS: 403,
    CONFLICT: 409,
    UNKNOWN_BUS: 401,
}
CLIP_MEDIA_TYPES = ("application/octet-stream", "application/x-mcap")


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: {"model": ErrorOut} for code in codes}


# FastAPI's own 422 (a bad header or query parameter) has a list as its detail; the clip's
# 422 a sentence. The document says both (``ValidationErrorOut``).
_UNPROCESSABLE: dict[int | str, dict[str, Any]] = {422: {"model": ValidationErrorOut}}


@dataclass
class Services:
    """What the routes use; one per app (``app.state.services``)."""

    settings: IngestSettings
    registry: Registry
    store: FilesystemObjectStore
    enqueue: Enqueue
    limiter: IntakeLimiter
    throttle: FailureThrottle


def _services(request: Request) -> Services:
    services: Services = request.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(_services)]


def _bus(
    request: Request,
    services: ServicesDep,
    x_bus_id: Annotated[str, Header(description="the sending bus's id", max_length=128)],
    authorization: Annotated[str | None, Header(description="`Bearer <the bus's token>`")] = None,
) -> BusEntry:
    client = request.client.host if request.client else "?"
    wait = services.throttle.retry_after(client)
    if wait is not None:
        raise HTTPException(
            429,
            f"too many failed authentications from this client; try again in {wait} s",
            headers={"Retry-After": str(wait)},
        )
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        services.throttle.failed(client)
        raise HTTPException(
            401,
            "missing bearer token (Authorization: Bearer <bus token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    try:
        return services.registry.authenticate_bus(x_bus_id, token.strip())
    except AuthError as e:
        if not e.forbidden:  # a disabled bus knows its token: not a guess
            services.throttle.failed(client)
        code = 403 if e.forbidden else 401
        raise HTTPException(code, str(e), headers={"WWW-Authenticate": "Bearer"}) from None


BusDep = Annotated[BusEntry, Depends(_bus)]

clips = APIRouter(tags=["clips"])
_POST_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"model": IntakeOut, "description": "a resend: these bytes are stored already"},
    **_errors(400, 401, 403, 408, 409, 413),
    429: {
        "model": ErrorOut,
        "description": "too many failed authentications from this client",
        "headers": {"Retry-After": {"schema": {"type": "integer"}}},
    },
    **_UNPROCESSABLE,
    503: {
        "model": ErrorOut,
        "description": "every intake slot is busy: send again after `Retry-After` seconds",
        "headers": {"Retry-After": {"schema": {"type": "integer"}}},
    },
}


@clips.post(
    "/clips",
    status_code=201,
    response_model=IntakeOut,
    responses=_POST_RESPONSES,
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "one clip file (MCAP, dtccl.clip/1)",
            "content": {
                t: {"schema": {"type": "string", "format": "binary"}} for t in CLIP_MEDIA_TYPES
            },
        }
    },
)
async def post_clip(request: Request, services: ServicesDep, bus: BusDep) -> Any:
    """Store one clip: 201 when new, 200 when these bytes are stored already; 503 when the
    process takes in as many clips as it may at once (nothing read)."""
    try:
        with services.limiter.slot():
            return await _take_in(request, services, bus)
    except IntakeBusy as e:
        retry = str(services.settings.retry_after_s)
        raise HTTPException(503, f"{e}; send again later", headers={"Retry-After": retry}) from None


async def _take_in(request: Request, services: ServicesDep, bus: BusEntry) -> Any:
    cap = services.settings.max_clip_bytes
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.isdigit():
            raise HTTPException(400, f"bad Content-Length {declared[:40]!r}")
        if int(declared) > cap:
            raise HTTPException(413, f"clip of {declared} bytes over the limit of {cap} bytes")
    chunks, size = [], 0
    deadline = services.settings.body_timeout_s
    try:
        async with asyncio.timeout(deadline):  # a client that trickles its body holds a slot
            async for chunk in request.stream():
                size += len(chunk)
                if size > cap:
                    raise HTTPException(413, f"clip over the limit of {cap} bytes (max_clip_bytes)")
                chunks.append(chunk)
    except TimeoutError:
        raise HTTPException(408, f"the body did not arrive within {deadline} s") from None
    try:
        result = await run_in_threadpool(
            intake_clip,
            chunks,
            bus_id=bus.id,
            registry=services.registry,
            store=services.store,
            max_bytes=cap,
            enqueue=services.enqueue,
            max_inflate_bytes=services.settings.max_inflate_bytes,
        )
    except IntakeError as e:
        raise HTTPException(STATUS_OF_KIND[e.kind], e.detail) from None
    body = IntakeOut(
        status="stored" if result.created else "duplicate",
        clip=ClipOut.model_validate(result.clip),
    )
    return JSONResponse(
        body.model_dump(mode="json"),
        status_code=201 if result.created else 200,
        # the id follows the protocol's id rule (intake checked it); quoted all the same
        headers={"Location": f"/clips/{quote(result.clip.id, safe='')}"},
    )


@clips.get("/clips", response_model=ClipPage, responses=_UNPROCESSABLE)
def list_clips(
    services: ServicesDep,
    bus_id: Annotated[str | None, Query(max_length=128)] = None,
    verdict: Annotated[str | None, Query(pattern=f"^(kept|casual|unusable|{PENDING})$")] = None,
    route: Annotated[str | None, Query(max_length=200)] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 50,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> ClipPage:
    """Clips, newest first; ``verdict=pending``: not judged yet."""
    page = services.registry.list_clips(
        bus_id=bus_id, verdict=verdict, route=route, limit=limit, offset=offset
    )
    return ClipPage(
        items=[ClipOut.model_validate(c) for c in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
    )


@clips.get("/clips/{clip_id}", response_model=ClipOut, responses={**_errors(404), **_UNPROCESSABLE})
def get_clip(services: ServicesDep, clip_id: Annotated[str, Path(max_length=200)]) -> ClipOut:
    """One clip with its replay verdict and reasons (``verdict`` null until judged)."""
    try:
        return ClipOut.model_validate(services.registry.get_clip(clip_id))
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None


health = APIRouter(tags=["health"])


@health.get("/healthz", response_model=HealthOut)
def healthz() -> HealthOut:
    """The process answers."""
    return HealthOut(status="ok")


@health.get("/readyz", response_model=ReadyOut, responses={503: {"model": ReadyOut}})
def readyz(services: ServicesDep) -> Any:
    """The database answers and the object store takes writes."""
    checks: dict[str, str] = {}
    for name, probe in (
        ("database", services.registry.ping),
        ("store", services.store.check_writable),
    ):
        try:
            probe()
            checks[name] = "ok"
        except Exception as e:  # report, do not crash: this is what readyz is for
            checks[name] = f"{type(e).__name__}: {e}"[:300]
    ready = all(v == "ok" for v in checks.values())
    body = ReadyOut(status="ready" if ready else "not ready", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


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
    app.state.services = Services(
        settings,
        registry,
        store or FilesystemObjectStore(settings.resolved_store_dir()),
        enqueue if enqueue is not None else EnqueueRecorder(),
        limiter or shared_limiter(settings.intake_slots),
        FailureThrottle(settings.auth_max_failures, settings.auth_window_s),
    )
    app.state.registry = registry  # for the registry's read-only routes
    app.include_router(clips)
    app.include_router(registry_router)
    app.include_router(health)
    return app


__all__ = ["STATUS_OF_KIND", "Services", "create_app"]
