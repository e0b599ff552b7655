"""An in-process Zenoh router: a Python session in ``router`` mode (no zenohd needed).

The embedded default and the tests run it; the compose stack uses the ``eclipse/zenoh``
image instead, with a config from the same generator (``acl.py``), and where no registry
serves that image, ``python -m dtccl.protocol.router -c router.json5`` (``main``): the same
router config, run by this package's zenoh (deploy/compose.local.yml). With ``tls`` (the
router's identity) and ``roster`` it listens on ``tls/`` only, requires client certificates
of the fleet CA and enforces the access control. ``restart()`` closes the session and opens
a new one on the same port, which is how the tests cut the network under a running bus.
"""

from __future__ import annotations

import socket
from collections.abc import Mapping
from typing import Any

from dtccl.protocol.acl import secure_router_config
from dtccl.protocol.identity import Identity
from dtccl.protocol.link import ZenohLink, open_session, router_config


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks; fine for tests)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class InProcessRouter:
    """``with InProcessRouter() as r: ... r.endpoint``; ``link()`` gives a ``Link`` on the
    router's own session (closed with the router)."""

    def __init__(
        self,
        port: int | None = None,
        host: str = "127.0.0.1",
        *,
        tls: Identity | None = None,
        roster: Mapping[str, str] | None = None,
    ) -> None:
        self.host, self.port = host, port or free_port(host)
        self.tls, self.roster = tls, dict(roster or {})
        self.session: Any = None
        self._links: list[ZenohLink] = []

    @property
    def endpoint(self) -> str:
        return f"{'tls' if self.tls is not None else 'tcp'}/{self.host}:{self.port}"

    def config(self) -> dict[str, Any]:
        """Plain TCP without ``tls``; with it mutual TLS and the roster's access control
        (``acl.secure_router_config``, the generator the compose router uses too)."""
        if self.tls is None:
            return router_config([self.endpoint])
        return secure_router_config([self.endpoint], self.tls, self.roster)

    def start(self) -> InProcessRouter:
        if self.session is None:
            self.session = open_session(self.config())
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


def main(argv: list[str] | None = None) -> int:
    """``python -m dtccl.protocol.router -c CONFIG``: a zenohd stand-in of this package's zenoh
    version; SIGTERM or SIGINT closes the session and ends the process."""
    import argparse
    import logging
    import signal
    import sys
    import threading
    from pathlib import Path

    import zenoh

    from dtccl.protocol.link import exit_after_close

    parser = argparse.ArgumentParser(prog="python -m dtccl.protocol.router")
    parser.add_argument("-c", "--config", required=True, help="zenoh router config (JSON5)")
    args = parser.parse_args(argv)
    if not Path(args.config).is_file():
        print(f"router: no config file at {args.config}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        config = zenoh.Config.from_file(args.config)
    except Exception as exc:  # zenoh's own error type names the bad field
        print(f"router: bad config {args.config}: {exc}", file=sys.stderr)
        return 2
    session = zenoh.open(config)
    logging.getLogger("dtccl.router").info("zenoh %s router up (%s)", _zenoh_version(), args.config)
    stop.wait()
    session.close()
    exit_after_close(0)


def _zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


__all__ = ["InProcessRouter", "free_port", "main"]


if __name__ == "__main__":
    raise SystemExit(main())
