"""The ingest ``enqueue`` hook: a stored clip goes to the ``replay`` queue by its id."""

from __future__ import annotations

from celery import Celery

from services.pipeline.task_names import TASK_REPLAY
from services.registry import ClipEntry


class CeleryEnqueue:
    """``enqueue(clip)`` sends ``replay_filter(clip.id)``; a broker error propagates, so that
    ingest leaves the clip ``enqueued_at`` NULL for ``requeue_pending`` to retry."""

    def __init__(self, app: Celery) -> None:
        self.app = app

    def __call__(self, clip: ClipEntry) -> None:
        self.app.send_task(TASK_REPLAY, args=[clip.id])


__all__ = ["CeleryEnqueue"]
