"""What the ingest routes depend on: the app's ``Services`` (``app.state.services``) and the
sending bus, authenticated by its bearer token."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request

from services.ingest.config import IngestSettings
from services.ingest.intake import Enqueue
from services.ingest.limits import IntakeLimiter
from services.registry.access import FailureThrottle, refuse_if_throttled
from services.registry.errors import AuthError
from services.registry.records import BusEntry
from services.registry.repository import Registry
from services.store.objects import FilesystemObjectStore


@dataclass
class Services:
    """What the routes use; one per app (``app.state.services``)."""

    settings: IngestSettings
    registry: Registry
    store: FilesystemObjectStore
    enqueue: Enqueue
    limiter: IntakeLimiter
    throttle: FailureThrottle


def app_services(request: Request) -> Services:
    services: Services = request.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(app_services)]


def authenticated_bus(
    request: Request,
    services: ServicesDep,
    x_bus_id: Annotated[str, Header(description="the sending bus's id", max_length=128)],
    authorization: Annotated[str | None, Header(description="`Bearer <the bus's token>`")] = None,
) -> BusEntry:
    """The bus a request comes from: its ``X-Bus-Id`` with the bearer token the registry
    holds (401 / 403 otherwise); 429 for a client that failed too often of late."""
    client = refuse_if_throttled(services.throttle, request)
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


BusDep = Annotated[BusEntry, Depends(authenticated_bus)]
