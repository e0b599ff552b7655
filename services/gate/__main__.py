"""``python -m services.gate [--host H] [--port P]``: serve the gate dashboard (uvicorn) with
``GateAppSettings()`` from the environment; with ``DTCCL_ZENOH_CONNECT`` set it joins the
fleet's Zenoh routers for liveliness and bus statuses (the session is closed on exit)."""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.gate")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8080)
    args = parser.parse_args(argv)

    from dtccl.protocol.identity import link_identity
    from dtccl.protocol.link import ZenohLink
    from services.gate.app import create_app
    from services.gate.config import GateAppSettings
    from services.http_server import serve

    settings = GateAppSettings()
    link = None
    if settings.zenoh_connect:
        tls = link_identity(settings.zenoh_connect, settings.zenoh_tls_dir, "gate")
        link = ZenohLink.connect(settings.zenoh_connect, tls=tls)
    try:
        serve(
            create_app(settings, link=link), host=args.host, port=args.port
        )  # slow clients bounded
    finally:
        if link is not None:
            link.close()  # a declared subscriber on an open session hangs the exit
    return 0


if __name__ == "__main__":
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())  # its links are closed: no interpreter finalization (see there)
