"""Who may call a REST route: the bearer tokens of ``access_tokens`` checked per request.

Roles: ``viewer`` reads, ``operator`` also moves aliases; a bus's own token (ingest's
``POST /clips``) is checked by ingest itself. **Reads** need a viewer token unless the
service is reachable from this host only: ``Access.open_reads`` is set by
``services.http_server.serve`` from the address it binds (loopback: open; any other:
tokens), or forced by ``DTCCL_READ_TOKEN_REQUIRED`` (true / false). An app that was never
served (an in-process ``TestClient``, an ASGI server started elsewhere) decides per request:
open only to a loopback peer. **Writes** always need an operator token, on localhost too.

A token comes as ``Authorization: Bearer <token>`` or, for the dashboard in a browser, as the
``dtccl_token`` cookie that ``POST /login`` sets (HttpOnly, SameSite=Strict). Failed tokens
count per client in a ``FailureThrottle`` (429 + ``Retry-After`` past the limit), shared
with ingest's bus authentication.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Cookie, Depends, Header, HTTPException, Request

from services.http_server import is_loopback
from services.registry.access_tokens import role_allows
from services.registry.errors import AuthError
from services.registry.repository import Registry

COOKIE = "dtccl_token"
IN_PROCESS_CLIENT = "testclient"  # Starlette's TestClient: the app is not on any network


class FailureThrottle:
    """Failed authentications per client (its address): after ``max_failures`` within
    ``window_s`` seconds the client is refused (HTTP 429) until the oldest of them is
    ``window_s`` old, before any token is checked, so guessing costs time, not just CPU
    (issue 18: 200 bad tokens took 1.4 s). At most ``max_clients`` clients are remembered
    (the least recently failing are forgotten first), so the table cannot grow without end."""

    def __init__(
        self,
        max_failures: int = 10,
        window_s: float = 60.0,
        *,
        max_clients: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.max_failures, self.window_s, self.max_clients = max_failures, window_s, max_clients
        self._clock = clock
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()
        self._lock = threading.Lock()

    def retry_after(self, client: str) -> int | None:
        """Whole seconds ``client`` must wait, or ``None`` if it may try now."""
        now = self._clock()
        with self._lock:
            times = self._failures.get(client)
            if times is None:
                return None
            while times and times[0] <= now - self.window_s:
                times.popleft()
            if not times:
                del self._failures[client]
                return None
            if len(times) < self.max_failures:
                return None
            return max(1, math.ceil(times[0] + self.window_s - now))

    def failed(self, client: str) -> None:
        with self._lock:
            times = self._failures.pop(client, None) or deque(maxlen=self.max_failures)
            times.append(self._clock())
            self._failures[client] = times  # most recent last
            while len(self._failures) > self.max_clients:
                self._failures.popitem(last=False)


@dataclass
class Access:
    """An app's access policy (``app.state.access``): ``open_reads`` None until ``serve``
    or the settings decide (see the module docstring)."""

    throttle: FailureThrottle = field(default_factory=FailureThrottle)
    open_reads: bool | None = None

    def reads_open(self, request: Request) -> bool:
        if self.open_reads is not None:
            return self.open_reads
        peer = request.client.host if request.client else ""
        return peer == IN_PROCESS_CLIENT or is_loopback(peer)


@dataclass(frozen=True)
class Caller:
    """Who called: a token's ``name`` and ``role``; ``anonymous`` for an open read."""

    name: str
    role: str


ANONYMOUS = Caller("anonymous", "viewer")


def app_access(request: Request) -> Access:
    access: Access = request.app.state.access
    return access


def refuse_if_throttled(throttle: FailureThrottle, request: Request) -> str:
    """The request's client (its address); 429 + ``Retry-After`` if it failed too often of
    late, before any token is looked at."""
    client = request.client.host if request.client else "?"
    wait = throttle.retry_after(client)
    if wait is not None:
        raise HTTPException(
            429,
            f"too many failed authentications from this client; try again in {wait} s",
            headers={"Retry-After": str(wait)},
        )
    return client


def authenticate(
    request: Request, token: str | None, needed: str, *, always: bool = False
) -> Caller:
    """The caller of ``request`` if its ``token`` may do what ``needed`` may; else 401
    (missing, unknown, expired, revoked), 403 (a weaker role) or 429 (too many failures).
    ``always``: check the token even where reads are open (the login form)."""
    access = app_access(request)
    if needed == "viewer" and not always and access.reads_open(request):
        return ANONYMOUS
    client = refuse_if_throttled(access.throttle, request)
    challenge = {"WWW-Authenticate": "Bearer"}
    if not token:
        access.throttle.failed(client)
        raise HTTPException(
            401,
            f"this needs {'an' if needed == 'operator' else 'a'} {needed} token "
            "(Authorization: Bearer <token>)",
            headers=challenge,
        )
    registry: Registry = request.app.state.registry
    try:
        entry = registry.authenticate_api_token(token)
    except AuthError as e:
        access.throttle.failed(client)
        raise HTTPException(401, str(e), headers=challenge) from None
    if not role_allows(entry.role, needed):
        raise HTTPException(403, f"token {entry.name!r} is a {entry.role}; this needs {needed}")
    return Caller(entry.name, entry.role)


def _token(authorization: str | None, cookie: str | None) -> str | None:
    scheme, _, value = (authorization or "").partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return cookie or None


BearerHeader = Annotated[
    str | None, Header(description="`Bearer <token>`: a viewer token, or an operator's")
]
TokenCookie = Annotated[str | None, Cookie(include_in_schema=False)]


def require_viewer(
    request: Request, authorization: BearerHeader = None, dtccl_token: TokenCookie = None
) -> Caller:
    """A read: open where reads are open, else a viewer (or operator) token."""
    return authenticate(request, _token(authorization, dtccl_token), "viewer")


def require_operator(
    request: Request, authorization: BearerHeader = None, dtccl_token: TokenCookie = None
) -> Caller:
    """A write: an operator token, wherever the service runs."""
    return authenticate(request, _token(authorization, dtccl_token), "operator")


OperatorDep = Annotated[Caller, Depends(require_operator)]


__all__ = [
    "ANONYMOUS",
    "COOKIE",
    "Access",
    "Caller",
    "FailureThrottle",
    "OperatorDep",
    "authenticate",
    "refuse_if_throttled",
    "require_operator",
    "require_viewer",
]
