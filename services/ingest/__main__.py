"""``python -m services.ingest [--host H] [--port P]``: serve the ingest REST API (uvicorn)
with ``IngestSettings()`` from the environment (``DTCCL_*``)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.ingest")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    args = parser.parse_args(argv)

    from services.http_server import serve
    from services.ingest.app import create_app

    serve(create_app(), host=args.host, port=args.port)  # slow clients timed out
    return 0


if __name__ == "__main__":
    sys.exit(main())
