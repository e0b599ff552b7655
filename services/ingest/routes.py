"""The ingest routes: ``POST /clips`` (one MCAP file from an authenticated bus), ``GET /clips``,
``GET /clips/{clip_id}``, ``/healthz``, ``/readyz``. Status codes: docs/INGEST.md."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Depends, HTTPException, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from services.ingest.deps import BusDep, ServicesDep
from services.ingest.intake import (
    CONFLICT,
    INVALID_CLIP,
    TOO_LARGE,
    UNKNOWN_BUS,
    WRONG_BUS,
    IntakeError,
    intake_clip,
)
from services.ingest.limits import IntakeBusy
from services.ingest.schemas import (
    ClipOut,
    ClipPage,
    ErrorOut,
    HealthOut,
    IntakeOut,
    ReadyOut,
)
from services.registry.access import require_viewer
from services.registry.errors import NotFoundError
from services.registry.records import BusEntry
from services.registry.repository import MAX_PAGE, PENDING
from services.registry.schemas import ValidationErrorOut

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


@clips.get(
    "/clips",
    response_model=ClipPage,
    responses={**_errors(401, 403, 429), **_UNPROCESSABLE},
    dependencies=[Depends(require_viewer)],
)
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


@clips.get(
    "/clips/{clip_id}",
    response_model=ClipOut,
    responses={**_errors(401, 403, 404, 429), **_UNPROCESSABLE},
    dependencies=[Depends(require_viewer)],
)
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


__all__ = ["STATUS_OF_KIND", "clips", "health"]
