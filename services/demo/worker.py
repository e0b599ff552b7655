"""``python -m services.demo.worker QUEUES``: a Celery worker (``--pool=solo``) for the demo,
whose gate publishes promoted versions over Zenoh.

The Zenoh session is opened here, in the worker process itself (sessions do not survive
``fork``; the solo pool runs tasks in this process), before the worker starts, and closed
when it stops. With ``gate`` among the queues the publish hook is a
``services.gate.publish.ReleasePublisher`` (sign with ``DTCCL_RELEASE_KEY``, keep under the
release folder, serve the artifact and ``latest``, announce); other workers use the
settings' hook. Settings: ``DTCCL_*`` (``PipelineSettings``, ``ReleaseSettings``) and
``DTCCL_ZENOH_CONNECT``.
"""

from __future__ import annotations

import os
import sys


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    queues = args[0] if args else "replay,augment,train,gate"
    from dtccl.protocol.identity import link_identity
    from dtccl.protocol.link import ZenohLink
    from services.pipeline.celery_app import create_celery
    from services.pipeline.config import PipelineSettings

    settings = PipelineSettings()
    link = publisher = None
    if "gate" in queues.split(","):
        from services.gate.publish import ReleasePublisher, ReleaseSettings

        endpoints = [e for e in os.environ.get("DTCCL_ZENOH_CONNECT", "").split(",") if e]
        tls_dir = os.environ.get("DTCCL_ZENOH_TLS_DIR") or None
        link = ZenohLink.connect(endpoints, tls=link_identity(endpoints, tls_dir, "gate"))
        publisher = ReleasePublisher.from_settings(ReleaseSettings(), link)
    try:
        app = create_celery(settings, publisher=publisher)
        name = queues.replace(",", "-")
        app.worker_main(
            ["worker", "--pool=solo", "--concurrency=1", "-Q", queues, "-n", f"demo-{name}@%h",
             "--without-mingle", "--without-gossip", "--without-heartbeat", "-l", "INFO"]
        )  # fmt: skip
    finally:
        if publisher is not None:
            publisher.close()
        if link is not None:
            link.close()  # a declared queryable on an open session hangs the exit
    return 0


if __name__ == "__main__":
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())  # its links are closed: no interpreter finalization (see there)
