"""The Celery app's reliability settings, the ingest enqueue hook and ``reconcile``, on real
parts (no worker: messages are read back from the filesystem broker's folder)."""

from __future__ import annotations

import json

from services.pipeline.__main__ import reconcile
from services.pipeline.celery_app import (
    QUEUES,
    TASK_GATE,
    TASK_QUEUE,
    TASK_REPLAY,
    broker_transport_options,
    create_celery,
)
from services.pipeline.config import PipelineSettings
from services.pipeline.enqueue import CeleryEnqueue
from services.registry import CANDIDATE


def test_reliability_settings_and_queues(tmp_path):
    app = create_celery(PipelineSettings(data_dir=tmp_path, queue_prefix="t-"))
    conf = app.conf
    assert conf.task_acks_late and conf.task_reject_on_worker_lost
    assert conf.worker_prefetch_multiplier == 1
    assert {q.name for q in conf.task_queues} == {f"t-{q}" for q in QUEUES}
    assert conf.task_routes[TASK_REPLAY]["queue"] == "t-replay"
    assert set(TASK_QUEUE.values()) == set(QUEUES)
    assert conf.broker_url == "filesystem://"
    assert conf.result_backend == f"db+sqlite:///{(tmp_path / 'celery-results.db').resolve()}"
    train = app.tasks["dtccl.pipeline.train"]
    assert train.acks_late and train.reject_on_worker_lost and train.retry_backoff
    assert train.max_retries == 5 and train.autoretry_for


def test_each_app_runs_its_own_tasks(tmp_path):
    import warnings

    from celery.exceptions import CeleryWarning

    with warnings.catch_warnings():
        warnings.simplefilter("error", CeleryWarning)  # e.g. DuplicateTaskNameWarning
        apps = [create_celery(PipelineSettings(data_dir=tmp_path / n)) for n in "ab"]
        for app in apps:
            for name in TASK_QUEUE:
                # The task's function (Celery keeps it as ``__wrapped__``) closes over the
                # context of the app it was registered on: this app's, not the first one's.
                fn = type(app.tasks[name]).__wrapped__
                cells = dict(zip(fn.__code__.co_freevars, fn.__closure__, strict=True))
                assert cells["context"].cell_contents is app.pipeline_context, name


def test_redis_transport_options():
    s = PipelineSettings(broker_url="redis://h:6379/0", redis_key_prefix="p:",
                         visibility_timeout_s=99)  # fmt: skip
    options = broker_transport_options(s)
    assert options == {"visibility_timeout": 99, "unacked_restore_throttle": 1,
                       "global_keyprefix": "p:"}  # fmt: skip


def test_the_fine_tuning_cap_from_the_environment(monkeypatch):
    import pytest
    from pydantic import ValidationError

    assert PipelineSettings().finetune_max_epochs == 25.0
    for text, value in (("12.5", 12.5), ("none", None), ("", None)):
        monkeypatch.setenv("DTCCL_FINETUNE_MAX_EPOCHS", text)
        assert PipelineSettings().finetune_max_epochs == value
    monkeypatch.setenv("DTCCL_FINETUNE_MAX_EPOCHS", "-1")
    with pytest.raises(ValidationError, match="finetune_max_epochs"):
        PipelineSettings()


def _sent(settings: PipelineSettings) -> list[tuple[str, list]]:
    """Messages waiting in the filesystem broker (task name, args)."""
    out = []
    for f in sorted((settings.broker_dir() / "queue").iterdir()):
        msg = json.loads(f.read_text())
        body = json.loads(__import__("base64").b64decode(msg["body"]))
        out.append((msg["headers"]["task"], body[0]))
    return out


def test_the_enqueue_hook_sends_replay_filter_by_clip_id(pipeline):
    s = pipeline.settings
    app = create_celery(s)
    clip = pipeline.ctx.registry.get_clip(pipeline.ctx.registry.list_clips().items[0].id)
    CeleryEnqueue(app)(clip)
    assert _sent(s) == [(TASK_REPLAY, [clip.id])]


def test_reconcile_resends_undone_work(pipeline):
    from services.pipeline.stages.train import train

    ctx = pipeline.ctx
    v = train(ctx, "req-r").data["version"]
    assert ctx.registry.get_alias("planner", CANDIDATE).version == v
    sent: list[tuple[str, list]] = []
    counts = reconcile(ctx, lambda name, args: sent.append((name, args)), stale_after_s=3600)
    assert sent == [(TASK_GATE, [v])]  # every clip has its verdict and set; no stale run
    assert counts == {"replay": 0, "augment": 0, "train": 0, "gate": 1}
