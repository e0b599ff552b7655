"""An in-process Zenoh router: a Python session in ``router`` mode (no zenohd needed).

The embedded default and the tests run it; the compose stack uses the ``eclipse/zenoh``
image instead. ``restart()`` closes the session and opens a new one on the same port, which
is how the tests cut the network under a running bus.
"""

from __future__ import annotations

import socket
from typing import Any

from dtccl.protocol.link import ZenohLink, open_session, router_config


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks; fine for tests)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class InProcessRouter:
    """``with InProcessRouter() as r: ... r.endpoint``; ``link()`` gives a ``Link`` on the
    router's own session (closed with the router)."""

    def __init__(self, port: int | None = None, host: str = "127.0.0.1") -> None:
        self.host, self.port = host, port or free_port(host)
        self.session: Any = None
        self._links: list[ZenohLink] = []

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.host}:{self.port}"

    def start(self) -> InProcessRouter:
        if self.session is None:
            self.session = open_session(router_config([self.endpoint]))
        return self

    def link(self) -> ZenohLink:
        if self.session is None:
            raise RuntimeError("router not started")
        link = ZenohLink(self.session, owned=False)
        self._links.append(link)
        return link

    def stop(self) -> None:
        for link in self._links:
            link.close()
        self._links = []
        if self.session is not None:
            self.session.close()
            self.session = None

    def restart(self) -> None:
        self.stop()
        self.start()

    def __enter__(self) -> InProcessRouter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


__all__ = ["InProcessRouter", "free_port"]
