"""The Celery app, built from ``PipelineSettings``: broker, results, queues, reliability.

Reliability settings, and why (shared/ANCHORS.md §5):

- ``task_acks_late``: a task is acked when it ends, not when it is received, so a worker that
  dies mid-task leaves the message unacked and the broker hands it out again;
- ``task_reject_on_worker_lost``: a prefork child killed mid-task (OOM, SIGKILL) requeues
  its message instead of being acked as failed;
- ``worker_prefetch_multiplier = 1``: a worker holds at most one message it is not working
  on, so a long training run does not sit on tasks another worker could take;
- every task is idempotent by its id (``services.pipeline.stages``), so a redelivered or
  retried task is harmless.

Redis redelivers an unacked message only after ``visibility_timeout`` (here
``DTCCL_VISIBILITY_TIMEOUT_S``, default 4 h), which must exceed the longest task. The
``filesystem://`` broker (the embedded default; kombu's transport with atomic message files,
``services.pipeline.fs_broker``) removes a message when a worker takes it:
a worker killed mid-task loses it; ``python -m services.pipeline reconcile`` re-sends the
work such a loss leaves undone (docs/PIPELINE.md).
"""

from __future__ import annotations

from typing import Any

from celery import Celery
from kombu import Queue

from services.pipeline.config import PipelineSettings
from services.pipeline.fs_broker import TRANSPORT_PATH as FS_TRANSPORT
from services.pipeline.task_names import (
    AUGMENT,
    GATE,
    QUEUES,
    REPLAY,
    TASK_AUGMENT,
    TASK_GATE,
    TASK_QUEUE,
    TASK_REPLAY,
    TASK_TRAIN,
    TRAIN,
)


def broker_transport_options(settings: PipelineSettings) -> dict[str, Any]:
    url = settings.resolved_broker_url()
    if url.startswith("filesystem://"):
        folder = settings.broker_dir()
        for sub in ("queue", "processed", "control"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        return {
            # kombu's default control folder is ./control: keep everything under the data dir
            "control_folder": str(folder / "control"),
            "data_folder_in": str(folder / "queue"),
            "data_folder_out": str(folder / "queue"),
            "processed_folder": str(folder / "processed"),
            "store_processed": False,
            "polling_interval": settings.broker_poll_s,
        }
    if url.startswith(("redis://", "rediss://")):
        options: dict[str, Any] = {
            "visibility_timeout": settings.visibility_timeout_s,
            # Scan for expired unacked messages on every poll cycle, not every 10th: a dead
            # worker's task comes back one visibility_timeout after it died, not later.
            "unacked_restore_throttle": 1,
        }
        if settings.redis_key_prefix:
            options["global_keyprefix"] = settings.redis_key_prefix
        return options
    return {}


def create_celery(settings: PipelineSettings | None = None, *, publisher: Any = None) -> Celery:
    """The app with its four queues and tasks registered (``services.pipeline.tasks``).
    ``publisher``: the gate's publish hook in this process (default: from the settings,
    ``services.pipeline.publish.publisher_from_settings``), e.g. a
    ``services.gate.publish.ReleasePublisher`` on a Zenoh link opened in the worker."""
    settings = settings or PipelineSettings()
    app = Celery("dtccl")
    transport = broker_transport_options(settings)
    url = settings.resolved_broker_url()
    app.conf.update(
        broker_url=url,
        # filesystem://: kombu's transport with atomic message files (services.pipeline.fs_broker)
        broker_transport=FS_TRANSPORT if url.startswith("filesystem://") else None,
        result_backend=settings.resolved_result_backend(),
        broker_transport_options=transport,
        result_backend_transport_options=(
            {"global_keyprefix": settings.redis_key_prefix} if settings.redis_key_prefix else {}
        ),
        broker_connection_retry_on_startup=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_track_started=True,
        task_serializer="json",  # object keys and ids only, never blobs
        result_serializer="json",
        accept_content=["json"],
        result_extended=True,
        result_expires=7 * 24 * 3600,
        task_queues=[Queue(settings.queue(q), routing_key=settings.queue(q)) for q in QUEUES],
        task_default_queue=settings.queue(REPLAY),
        task_routes={
            name: {"queue": settings.queue(q), "routing_key": settings.queue(q)}
            for name, q in TASK_QUEUE.items()
        },
        worker_hijack_root_logger=False,
        worker_cancel_long_running_tasks_on_connection_loss=False,
    )
    from services.pipeline.tasks import register_tasks

    register_tasks(app, settings, publisher=publisher)
    return app


__all__ = [
    "AUGMENT",
    "GATE",
    "QUEUES",
    "REPLAY",
    "TASK_AUGMENT",
    "TASK_GATE",
    "TASK_QUEUE",
    "TASK_REPLAY",
    "TASK_TRAIN",
    "TRAIN",
    "broker_transport_options",
    "create_celery",
]
