"""A small adapter over zenoh-python: put, subscribe, serve, query, liveliness, close.

The rest of the code talks to a ``Link``, so it can run on ``MemoryLink`` (an in-process hub,
no network: unit tests, the offline experiment) or on ``ZenohLink`` (a real session). Both:

- run every callback behind a guard: an exception in a handler is logged and counted in
  ``Link.callback_errors``, never raised into Zenoh's threads (one bad message must not kill a
  subscriber)
- close everything they declared on ``close()`` (and as context managers), because a
  process with a callback subscriber still declared on an open session hangs at exit
  (shared/ANCHORS.md §5)

Puts with ``block=True`` use ``CongestionControl.BLOCK`` (clips: big payloads must wait for
room, not be dropped); the others ``DROP`` (status: the next one replaces a lost one).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NoReturn, Self

from dtccl.protocol.keys import key_matches
from dtccl.protocol.manifest import CHUNK_BYTES
from dtccl.protocol.messages import JSON_ENCODING

if TYPE_CHECKING:
    from dtccl.protocol.identity import Identity

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sample:
    key: str
    payload: bytes
    attachment: bytes | None = None
    encoding: str = JSON_ENCODING


Callback = Callable[[Sample], None]
# A queryable's handler: the queried key -> (payload, encoding), or None for no reply.
Handler = Callable[[str], "tuple[bytes, str] | None"]


class Handle(ABC):
    @abstractmethod
    def close(self) -> None: ...


class _Closer(Handle):
    def __init__(self, close: Callable[[], None]) -> None:
        self._close, self._done = close, False

    def close(self) -> None:
        if not self._done:
            self._done = True
            self._close()


class Link(ABC):
    """What the fleet needs from Zenoh."""

    def __init__(self) -> None:
        self.callback_errors = 0
        self._handles: list[Handle] = []
        self._lock = threading.Lock()

    @property
    def connected(self) -> bool:
        """Whether the link can reach a router now (the in-memory link always can)."""
        return True

    def _guard(self, fn: Callable[[Any], Any], what: str) -> Callable[[Any], Any]:
        def guarded(arg: Any) -> Any:
            try:
                return fn(arg)
            except Exception:  # a handler's bug: log it, keep the subscription alive
                with self._lock:
                    self.callback_errors += 1
                log.exception("%s: handler failed", what)
                return None

        return guarded

    def _keep(self, handle: Handle) -> Handle:
        with self._lock:
            self._handles.append(handle)
        return handle

    @abstractmethod
    def put(
        self,
        key: str,
        payload: bytes,
        *,
        attachment: bytes | None = None,
        encoding: str = JSON_ENCODING,
        block: bool = False,
    ) -> None: ...

    @abstractmethod
    def subscribe(self, key: str, callback: Callback) -> Handle: ...

    @abstractmethod
    def serve(self, key: str, handler: Handler) -> Handle: ...

    @abstractmethod
    def query(self, key: str, *, timeout_s: float = 5.0) -> list[Sample]: ...

    @abstractmethod
    def token(self, key: str) -> Handle: ...

    @abstractmethod
    def alive(self, key: str, *, timeout_s: float = 2.0) -> list[str]: ...

    def close(self) -> None:
        """Undeclare everything, then close the session (idempotent)."""
        with self._lock:
            handles, self._handles = self._handles[::-1], []
        for h in handles:
            with contextlib.suppress(Exception):
                h.close()
        self._close_session()

    def _close_session(self) -> None:
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- in memory ---------------------------------------------------------------------------------


@dataclass
class MemoryHub:
    """The network of ``MemoryLink``s: delivers puts synchronously to matching subscribers.
    ``online = False`` imitates a router outage: puts and queries go nowhere."""

    online: bool = True
    subscribers: list[tuple[str, Callback]] = field(default_factory=list)
    queryables: list[tuple[str, Handler]] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    lock: threading.RLock = field(default_factory=threading.RLock)

    def link(self) -> MemoryLink:
        return MemoryLink(self)


class MemoryLink(Link):
    def __init__(self, hub: MemoryHub) -> None:
        super().__init__()
        self.hub = hub

    def put(self, key, payload, *, attachment=None, encoding=JSON_ENCODING, block=False):
        with self.hub.lock:
            if not self.hub.online:
                return
            targets = [cb for pattern, cb in self.hub.subscribers if key_matches(pattern, key)]
        extra = None if attachment is None else bytes(attachment)
        sample = Sample(key, bytes(payload), extra, encoding)
        for cb in targets:
            cb(sample)

    def _register(self, items: list, item: Any) -> Handle:
        with self.hub.lock:
            items.append(item)

        def remove() -> None:
            with self.hub.lock, contextlib.suppress(ValueError):
                items.remove(item)

        return self._keep(_Closer(remove))

    def subscribe(self, key, callback):
        return self._register(self.hub.subscribers, (key, self._guard(callback, key)))

    def serve(self, key, handler):
        return self._register(self.hub.queryables, (key, self._guard(handler, key)))

    def query(self, key, *, timeout_s=5.0):
        with self.hub.lock:
            if not self.hub.online:
                return []
            targets = [h for pattern, h in self.hub.queryables if key_matches(pattern, key)]
        replies = []
        for h in targets:
            reply = h(key)
            if reply is not None:
                replies.append(Sample(key, bytes(reply[0]), None, reply[1]))
        return replies

    def token(self, key):
        return self._register(self.hub.tokens, key)

    def alive(self, key, *, timeout_s=2.0):
        with self.hub.lock:
            if not self.hub.online:
                return []
            return sorted(t for t in self.hub.tokens if key_matches(key, t))


# --- zenoh ------------------------------------------------------------------------------------


def client_config(
    endpoints: Sequence[str],
    *,
    timeout_ms: int = -1,
    multicast: bool = False,
    tls: Identity | None = None,
    max_message_bytes: int | None = None,
) -> dict[str, Any]:
    """A client of the routers at ``endpoints`` that does not give up
    (``exit_on_failure = false``). With ``timeout_ms = -1`` ``zenoh.open`` waits for a router
    as long as it takes (it blocks); ``ZenohLink.connect`` passes a finite one per attempt and
    retries in a background thread instead, so a bus starts and spools with its router down.
    Once open, the session reconnects by itself after a router restart.

    With ``tls`` (an ``identity.Identity``) the client shows that certificate to ``tls/``
    endpoints and checks the router's against the fleet CA (mutual TLS, docs/SECURITY.md);
    every endpoint must then be ``tls/``: a plain TCP fallback would skip both checks.

    ``max_message_bytes`` bounds every message this session receives: Zenoh drops a larger
    one while reassembling it (the session lives on), so no sender can make it hold more
    (a bus uses ``BUS_MAX_MESSAGE_BYTES``)."""
    if not endpoints:
        raise ValueError("a Zenoh client needs at least one endpoint, e.g. tls/127.0.0.1:7447")
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {
            "endpoints": list(endpoints),
            "timeout_ms": timeout_ms,
            "exit_on_failure": False,
        },
        "scouting": {"multicast": {"enabled": multicast}},
    }
    if tls is not None:
        from dtccl.protocol.acl import tls_connect

        plain = [e for e in endpoints if not e.startswith("tls/")]
        if plain:
            raise ValueError(f"a client with a TLS identity connects to tls/ only, not {plain}")
        config["transport"] = {"link": {"protocols": ["tls"], "tls": tls_connect(tls)}}
    if max_message_bytes is not None:
        if max_message_bytes < 1:
            raise ValueError(f"max_message_bytes must be >= 1, got {max_message_bytes}")
        rx = {"max_message_size": max_message_bytes}
        config.setdefault("transport", {}).setdefault("link", {})["rx"] = rx
    return config


def router_config(listen: Sequence[str], *, multicast: bool = False) -> dict[str, Any]:
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": multicast}, "gossip": {"enabled": False}},
    }


# What a bus receives: acks, announcements, "latest" replies and artifact pieces (at most
# ``manifest.CHUNK_BYTES`` each); the slack covers Zenoh's and the messages' own headers.
BUS_MAX_MESSAGE_BYTES = CHUNK_BYTES + (256 << 10)

_sessions_opened = False  # set by the first open_session: see ``zenoh_was_used``


def open_session(config: dict[str, Any]):
    import zenoh

    global _sessions_opened
    _sessions_opened = True  # before the call: a session that failed to open ran threads too
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def zenoh_was_used() -> bool:
    """Whether this process has opened a Zenoh session (a router included): such a process
    ends through ``exit_after_close`` once its links are closed."""
    return _sessions_opened


class _Declared(Handle):
    """A declaration that may be made later (when the session opens): ``close`` undeclares
    it if it was made and cancels it otherwise."""

    def __init__(self, declare: Callable[[Any], Any]) -> None:
        self.declare, self.entity, self.closed = declare, None, False

    def make(self, session: Any) -> None:
        if not self.closed and self.entity is None:
            self.entity = self.declare(session)

    def close(self) -> None:
        self.closed = True
        if self.entity is not None:
            entity, self.entity = self.entity, None
            entity.undeclare()


class ZenohLink(Link):
    """A ``Link`` on a zenoh session.

    ``ZenohLink(session, owned=...)`` wraps an open session (``owned``: close it with the
    link; a link over the in-process router's own session leaves that to the router).
    ``ZenohLink.connect(endpoints)`` returns at once and opens a client session in the
    background, retrying every ``retry_s`` until a router answers: until then puts are
    dropped (as Zenoh drops them with no route), queries return nothing, and subscriptions,
    queryables and tokens are declared as soon as the session is open. ``connected`` says
    whether it is.
    """

    def __init__(self, session: Any = None, *, owned: bool = True) -> None:
        super().__init__()
        import zenoh

        self._z, self.session, self._owned = zenoh, session, owned
        self._declared: list[_Declared] = []
        self._closing = threading.Event()
        self._opener: threading.Thread | None = None

    @classmethod
    def connect(
        cls,
        endpoints: Sequence[str],
        *,
        attempt_ms: int = 1000,
        retry_s: float = 0.2,
        tls: Identity | None = None,
        max_message_bytes: int | None = None,
    ) -> ZenohLink:
        link = cls(None)
        config = client_config(
            endpoints, timeout_ms=attempt_ms, tls=tls, max_message_bytes=max_message_bytes
        )
        link._opener = threading.Thread(
            target=link._open_loop, args=(config, retry_s), name="zenoh-open", daemon=True
        )
        link._opener.start()
        return link

    @property
    def connected(self) -> bool:
        return self.session is not None

    def wait_connected(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while self.session is None and time.monotonic() < end:
            time.sleep(0.01)
        return self.session is not None

    def _open_loop(self, config: dict[str, Any], retry_s: float) -> None:
        while not self._closing.is_set():
            try:
                session = open_session(config)
            except Exception as exc:  # zenoh.ZError: no router yet
                log.debug("zenoh: no router yet (%s); retrying", exc)
                self._closing.wait(retry_s)
                continue
            with self._lock:
                if self._closing.is_set():
                    session.close()
                    return
                for d in self._declared:
                    d.make(session)
                self.session = session
            log.info("zenoh: session open")
            return

    def _declare(self, make: Callable[[Any], Any]) -> Handle:
        d = _Declared(make)
        with self._lock:
            self._declared.append(d)
            if self.session is not None:
                d.make(self.session)
        return self._keep(d)

    def put(self, key, payload, *, attachment=None, encoding=JSON_ENCODING, block=False):
        session = self.session
        if session is None:
            return  # no router yet: dropped, like any put with no route
        cc = self._z.CongestionControl.BLOCK if block else self._z.CongestionControl.DROP
        session.put(
            key,
            payload,
            encoding=self._z.Encoding(encoding),
            attachment=attachment,
            congestion_control=cc,
        )

    def subscribe(self, key, callback):
        guarded = self._guard(callback, key)

        def on_sample(s) -> None:
            a = s.attachment
            guarded(
                Sample(
                    str(s.key_expr),
                    s.payload.to_bytes(),
                    None if a is None else a.to_bytes(),
                    str(s.encoding),
                )
            )

        return self._declare(lambda session: session.declare_subscriber(key, on_sample))

    def serve(self, key, handler):
        guarded = self._guard(handler, key)

        def on_query(q) -> None:
            reply = guarded(str(q.key_expr))
            if reply is not None:
                q.reply(q.key_expr, reply[0], encoding=self._z.Encoding(reply[1]))

        return self._declare(lambda session: session.declare_queryable(key, on_query))

    def query(self, key, *, timeout_s=5.0):
        session = self.session
        if session is None:
            return []
        out = []
        for reply in session.get(key, timeout=timeout_s):
            ok = reply.ok
            if ok is not None:
                a = ok.attachment
                out.append(
                    Sample(
                        str(ok.key_expr),
                        ok.payload.to_bytes(),
                        None if a is None else a.to_bytes(),
                        str(ok.encoding),
                    )
                )
        return out

    def token(self, key):
        return self._declare(lambda session: session.liveliness().declare_token(key))

    def alive(self, key, *, timeout_s=2.0):
        session = self.session
        if session is None:
            return []
        replies = session.liveliness().get(key, timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def _close_session(self) -> None:
        self._closing.set()
        if self._opener is not None and self._opener is not threading.current_thread():
            self._opener.join(timeout=5)
        with self._lock:
            session, self.session = self.session, None
        if self._owned and session is not None:
            with contextlib.suppress(Exception):
                session.close()


def exit_after_close(code: int) -> NoReturn:
    """End a process whose Zenoh links are all closed, without the interpreter's finalization.

    zenoh-python runs each callback on a Zenoh thread under ``Python::with_gil``. A sample
    that arrives as the process stops (a bus's liveliness ending, a last resend) can leave
    such a thread waiting for the GIL past the moment CPython starts finalizing; CPython then
    ends the thread with a forced unwind, Rust's panic guard catches it, and glibc aborts the
    whole process ("FATAL: exception not rethrown", SIGABRT: seen once in CI, the ingest
    bridge stopping on SIGTERM). Closing the sessions first (the callers do) and then leaving
    with ``os._exit`` gives that thread no finalizing interpreter to meet. Logs and standard
    streams are flushed first; nothing else runs at exit (no ``atexit`` handlers).
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


__all__ = [
    "BUS_MAX_MESSAGE_BYTES",
    "Handle",
    "Link",
    "MemoryHub",
    "MemoryLink",
    "Sample",
    "ZenohLink",
    "client_config",
    "exit_after_close",
    "open_session",
    "router_config",
    "zenoh_was_used",
]
