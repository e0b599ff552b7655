"""Serving a REST app (ingest, the gate's dashboard) with uvicorn, bounded against slow
clients.

uvicorn times out an idle keep-alive connection (``timeout_keep_alive``), but not one that is
sending its request head: every byte that arrives cancels the keep-alive timer, so a client
that trickles header bytes (or sends none at all after connecting) holds its socket for ever
(issue 18: 1,000 slow-header sockets were never timed out). ``HeadDeadlineProtocol`` gives
every request head a deadline: ``head_timeout_s`` from the connection, or from the previous
response on a kept-alive connection, to the end of the head; past it the connection is
closed. The body has its own deadline where it is read (``POST /clips``: ``body_timeout_s``).
"""

from __future__ import annotations

import asyncio
import ipaddress
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

HEAD_TIMEOUT_S = 10.0
KEEP_ALIVE_S = 5
MAX_HEAD_BYTES = 16 << 10  # h11's cap on a request head still incomplete


class HeadDeadlineProtocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on each request head (module docstring)."""

    head_timeout_s = HEAD_TIMEOUT_S
    _head_timer: asyncio.TimerHandle | None = None
    _waiting_after: object = None  # the cycle before the head we wait for

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head()

    def _arm_head(self) -> None:
        self._cancel_head()
        self._waiting_after = self.cycle
        self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_expired)

    def _cancel_head(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_expired(self) -> None:
        self._head_timer = None
        if not self.transport.is_closing():
            self.logger.info(
                "closing a connection whose request head took over %ss", self.head_timeout_s
            )
            self.transport.close()

    def handle_events(self) -> None:
        super().handle_events()
        if self._head_timer is not None and self.cycle is not self._waiting_after:
            self._cancel_head()  # a new request's head is complete

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm_head()  # the next request on this connection gets its own deadline

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head()
        super().connection_lost(exc)


def server_options(head_timeout_s: float = HEAD_TIMEOUT_S) -> dict[str, Any]:
    """``uvicorn.Config`` keyword arguments bounding slow clients."""
    protocol = type("HeadDeadline", (HeadDeadlineProtocol,), {"head_timeout_s": head_timeout_s})
    return {
        "http": protocol,
        "timeout_keep_alive": KEEP_ALIVE_S,
        "h11_max_incomplete_event_size": MAX_HEAD_BYTES,
    }


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a bind address or a peer's) is this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bind_access(app: Any, host: str) -> None:
    """An app whose settings left its read access open (``app.state.access.open_reads``
    None) gets open reads only when it binds a loopback ``host``: on any other address
    reads need a viewer token (``services.registry.access``)."""
    access = getattr(getattr(app, "state", None), "access", None)
    if access is not None and access.open_reads is None:
        access.open_reads = is_loopback(host)


def serve(app: Any, host: str, port: int, **options: Any) -> None:
    """``uvicorn.run`` with ``server_options()`` (``options`` override them), after
    ``bind_access``."""
    import uvicorn

    bind_access(app, host)
    uvicorn.run(app, host=host, port=port, **{**server_options(), **options})


__all__ = [
    "HEAD_TIMEOUT_S",
    "HeadDeadlineProtocol",
    "bind_access",
    "is_loopback",
    "serve",
    "server_options",
]
