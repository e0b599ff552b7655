"""The Celery tasks: thin adapters over ``services.pipeline.stages``.

Each task takes an id (never a blob), runs its stage with the process's ``Context`` and sends
the next stage's task: replay_filter -> augment (kept clips) -> train (when enough clips are
ready, or on request) -> gate (a new candidate). Transient errors (``stages.TRANSIENT``)
retry with exponential backoff and jitter; every other outcome is recorded by the stage and
returned as a JSON-able dict.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from celery import Celery, Task

from services.pipeline.config import PipelineSettings
from services.pipeline.stages import TRANSIENT
from services.pipeline.task_names import TASK_AUGMENT, TASK_GATE, TASK_REPLAY, TASK_TRAIN

log = logging.getLogger(__name__)


def register_tasks(app: Celery, settings: PipelineSettings, *, publisher: Any = None) -> None:
    lock = threading.Lock()
    holder: dict[str, Any] = {}

    def context():
        # Built on first use inside the worker process (after any fork), then reused.
        with lock:
            if "ctx" not in holder:
                from services.pipeline.context import Context

                holder["ctx"] = Context.from_settings(settings, publisher=publisher)
            return holder["ctx"]

    # the CLI and the tests use it
    app.pipeline_context = context  # type: ignore[attr-defined]
    options: dict[str, Any] = {
        # Not "shared" (Celery's default): a shared task is also registered on every app made
        # later in the process, and the first registration wins, so a second app's tasks
        # would run on the first app's context (its settings, registry and publish hook).
        "shared": False,
        "bind": True,
        "acks_late": True,
        "reject_on_worker_lost": True,
        "autoretry_for": TRANSIENT,
        "retry_backoff": True,
        "retry_backoff_max": settings.retry_backoff_max_s,
        "retry_jitter": True,
        "max_retries": settings.max_retries,
    }

    @app.task(name=TASK_REPLAY, **options)
    def replay_filter(self: Task, clip_id: str) -> dict[str, Any]:
        from services.pipeline.stages.replay import replay_filter as stage

        result = stage(context(), clip_id)
        if result.ok and not result.data.get("held_out"):
            self.app.send_task(TASK_AUGMENT, args=[clip_id])
        return result.as_dict()

    @app.task(name=TASK_AUGMENT, **options)
    def augment(self: Task, clip_id: str) -> dict[str, Any]:
        from services.pipeline.stages.augment import augment as stage
        from services.pipeline.stages.augment import ready_clips, training_request

        ctx = context()
        result = stage(ctx, clip_id)
        request = training_request(ctx) if result.ok else None
        if request is not None:
            self.app.send_task(TASK_TRAIN, args=[request], kwargs={"clip_ids": ready_clips(ctx)[0]})
        return {**result.as_dict(), "training_request": request}

    @app.task(name=TASK_TRAIN, **options)
    def train(self: Task, request_id: str, clip_ids: list[str] | None = None) -> dict[str, Any]:
        from services.pipeline.stages.train import train as stage

        ctx = context()
        result = stage(ctx, request_id, clip_ids)
        if result.ok and ctx.settings.auto_gate:
            self.app.send_task(TASK_GATE, args=[result.data["version"]])
        return result.as_dict()

    @app.task(name=TASK_GATE, **options)
    def gate(self: Task, version: int) -> dict[str, Any]:
        from services.pipeline.stages.gate import gate as stage

        return stage(context(), int(version)).as_dict()


__all__ = ["register_tasks"]
