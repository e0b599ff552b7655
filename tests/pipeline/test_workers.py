"""Real worker processes: the whole chain through a ``filesystem://`` broker (the embedded
default) and through Redis with the registry on PostgreSQL (the compose stack), and a
worker SIGKILLed during training on Redis, whose task a fresh worker gets again (acks_late +
reject_on_worker_lost + visibility_timeout) with one model version as the result. Workers
are started by the test and stopped by their own pid."""

from __future__ import annotations

import uuid
from html import escape

import pytest
from ci_setup import tcp_answers, unavailable
from pipeline_setup import REDIS_URL, Worker, delete_redis_keys, make_pipeline, wait_for
from registry_setup import database_url, postgres_database

from services.pipeline import queries
from services.pipeline.celery_app import QUEUES, TASK_TRAIN, create_celery
from services.pipeline.enqueue import CeleryEnqueue
from services.pipeline.stages import is_held_out
from services.pipeline.stages.gate import ACTOR as GATE
from services.pipeline.stages.gate import REJECTED

pytestmark = pytest.mark.slow


def _gate_decision(reg, name):
    items = reg.promotions(model_name=name, limit=20).items
    return next((p for p in items if p.actor == GATE and p.alias in ("champion", REJECTED)), None)


def _chain(p, prepared, clip_files, tmp_path, name: str):
    """Ingest -> enqueue hook -> replay -> augment -> train (N clips ready) -> gate, all in
    one real worker process on the four queues; returns the gate's promotion-log row."""
    m = prepared.settings.holdout_modulus
    kept_before = queries.kept_clip_ids(prepared.ctx.registry)
    n_train = sum(not is_held_out(c, m) for c in kept_before)
    p = p.with_settings(train_min_clips=n_train)  # train once every trainable clip is in
    app = create_celery(p.settings)
    reg, model = p.ctx.registry, p.settings.model_name
    worker = Worker(p.env(), [p.settings.queue(q) for q in QUEUES], tmp_path / "w.log", name)
    try:
        ids = p.ingest(clip_files, enqueue=CeleryEnqueue(app))
        assert all(reg.get_clip(c).enqueued_at is not None for c in ids)
        decision = wait_for(lambda: _gate_decision(reg, model), 240, "a gate decision", worker)
    finally:
        worker.stop()
    assert all(reg.get_clip(c).verdict is not None for c in ids)
    assert queries.kept_clip_ids(reg) and sorted(queries.kept_clip_ids(reg)) == sorted(kept_before)
    versions = reg.list_model_versions(model_name=model).items
    assert len(versions) == 2 and decision.to_version == versions[0].version
    assert decision.decision["checks"] and decision.decision["sets"]["disengagement_ids"]
    assert versions[0].clip_ids and not any(is_held_out(c, m) for c in versions[0].clip_ids)
    return decision


def test_the_chain_through_a_filesystem_broker(
    prepared, tiny_policy, tiny_dataset, clip_files, tmp_path
):
    """The embedded default: the filesystem broker, SQLite, SQLite results."""
    p = make_pipeline(tmp_path / "data", tiny_policy, tiny_dataset[0],
                      holdout_modulus=prepared.settings.holdout_modulus,
                      queue_prefix="fs-")  # fmt: skip
    _chain(p, prepared, clip_files, tmp_path, "fs")


@pytest.fixture
def postgres_url(tmp_path):
    """A migrated scratch PostgreSQL database of this test (dropped afterwards)."""
    for pg in postgres_database():
        yield database_url("postgresql", pg, tmp_path)


def test_the_chain_on_redis_and_postgresql_as_compose_runs_it(
    prepared, tiny_policy, tiny_dataset, clip_files, redis_prefix, postgres_url, tmp_path
):
    """The production path: the Redis broker and result backend (this test's key prefix),
    the registry on PostgreSQL (migrated beforehand, as compose's ``migrate`` service does),
    the same chain with the same outcome as the embedded default's; then the gate app on
    that database shows the decision the worker made."""
    from fastapi.testclient import TestClient

    from services.gate.app import create_app
    from services.gate.config import GateAppSettings
    from services.gate.service import version_rows

    p = make_pipeline(
        tmp_path / "data", tiny_policy, tiny_dataset[0],
        holdout_modulus=prepared.settings.holdout_modulus, database_url=postgres_url,
        broker_url=REDIS_URL, result_backend=REDIS_URL, redis_key_prefix=redis_prefix,
        queue_prefix=redis_prefix, migrate_on_start=False,
    )  # fmt: skip
    assert p.ctx.registry.engine.url.get_backend_name() == "postgresql"
    decision = _chain(p, prepared, clip_files, tmp_path, "prod")
    assert not (tmp_path / "data" / "registry.db").exists()  # nothing fell back to SQLite
    verdict = "promoted" if decision.alias == "champion" else "rejected"
    rows = {r.version: r for r in version_rows(p.ctx.registry)}
    assert rows[decision.to_version].decision == verdict
    assert rows[decision.to_version].reason == decision.decision["reason"]
    app = create_app(GateAppSettings(data_dir=tmp_path / "gate", database_url=postgres_url))
    with TestClient(app) as client:
        assert client.get("/readyz").json() == {"status": "ready"}
        html = client.get("/").text
    assert f"id='v-planner-{decision.to_version}'" in html
    assert escape(decision.decision["reason"]) in html


@pytest.fixture
def redis_prefix():
    import redis

    server = redis.Redis.from_url(REDIS_URL).connection_pool.connection_kwargs
    problem = tcp_answers(server.get("host") or "127.0.0.1", server.get("port") or 6379)
    if problem is not None:
        unavailable(f"Redis at {REDIS_URL}", problem)
    client = redis.Redis.from_url(REDIS_URL)
    client.ping()  # a server that answers and refuses (a password) is an error, not a skip
    prefix = f"dtccl-test-{uuid.uuid4().hex[:10]}:"
    yield prefix
    delete_redis_keys(client, prefix)
    assert not list(client.scan_iter(match=f"{prefix}*"))
    client.close()


def test_a_worker_killed_during_training_hands_the_task_to_a_fresh_one(
    pipeline, redis_prefix, tmp_path
):
    reg, name = pipeline.ctx.registry, pipeline.settings.model_name
    redis_settings = {
        "broker_url": REDIS_URL,
        "redis_key_prefix": redis_prefix,
        "queue_prefix": redis_prefix,
        "visibility_timeout_s": 3,  # the longest task here is shorter; see docs/PIPELINE.md
        "auto_gate": False,
    }
    p = pipeline.with_settings(**redis_settings)
    app = create_celery(p.settings)
    queue = [p.settings.queue("train")]
    # The first worker would train for a long time: it is killed while it does.
    slow = Worker(p.env(finetune_steps=100_000), queue, tmp_path / "a.log", "a")
    try:
        task = app.send_task(TASK_TRAIN, args=["req-kill"])
        run = wait_for(
            lambda: queries.runs_of_request(reg, name, "req-kill"), 120, "the run to start", slow
        )[0]
        assert run.status == "running"
        slow.kill()  # SIGKILL: no ack, no cleanup
    finally:
        slow.stop()
    fresh = Worker(p.env(), queue, tmp_path / "b.log", "b")
    try:

        def done():
            runs = queries.runs_of_request(reg, name, "req-kill")
            return runs if any(r.status == "succeeded" for r in runs) else None

        runs = wait_for(done, 120, "the redelivered run to succeed", fresh)
    finally:
        fresh.stop()
    assert f"train[{task.id}] received" in fresh.log.read_text()  # the same message, again
    assert [r.status for r in runs] == ["failed", "succeeded"]
    assert runs[0].error.startswith("interrupted") and runs[0].output_version_id is None
    versions = [v for v in reg.list_model_versions(model_name=name).items
                if v.config.get("request_id") == "req-kill"]  # fmt: skip
    assert len(versions) == 1 and runs[1].output_version_id == versions[0].id
    assert runs[1].config["clip_ids"] == runs[0].config["clip_ids"]  # the same clips again
