"""``python -m services.pipeline COMMAND``: the pipeline from the shell (settings ``DTCCL_*``).

bootstrap            migrate (if DTCCL_MIGRATE_ON_START) and register the base policy as champion
train [--request ID] [--clip ID ...]   ask for a training run now (prints the request id)
gate VERSION         ask the gate to judge a version
reconcile            re-send work a lost message left undone (see docs/PIPELINE.md)
ingest [--host --port] [--zenoh]   the ingest REST API (and the Zenoh clip bridge), with
                     the Celery enqueue hook
dashboard [--host --port]  the gate's dashboard app (``python -m services.gate``: the page,
                           models, promotions, the fleet)
"""

from __future__ import annotations

import argparse
import json
import uuid
from datetime import UTC, datetime, timedelta


def _app():
    from services.pipeline.celery_app import create_celery
    from services.pipeline.config import PipelineSettings

    settings = PipelineSettings()
    return create_celery(settings), settings


def _serve(app, host: str, port: int) -> int:
    from services.http_server import serve

    serve(app, host=host, port=port)  # slow clients timed out (services.http_server)
    return 0


def _ingest(app, settings, args) -> int:
    """The REST API and, with ``--zenoh``, the Zenoh clip bridge (``services.ingest.bridge``)
    in one process, both handing new clips to ``replay_filter``."""
    from services.ingest.app import create_app
    from services.pipeline.enqueue import CeleryEnqueue

    enqueue = CeleryEnqueue(app)
    api = create_app(settings, enqueue=enqueue)
    if not args.zenoh:
        return _serve(api, args.host, args.port)
    from dtccl.protocol.identity import link_identity
    from dtccl.protocol.link import ZenohLink
    from services.ingest.bridge import BridgeSettings, open_bridge
    from services.registry import Registry

    bridge_settings = BridgeSettings()
    endpoints = bridge_settings.zenoh_connect
    tls = link_identity(endpoints, bridge_settings.zenoh_tls_dir, "ingest")  # docs/SECURITY.md
    link = ZenohLink.connect(endpoints, tls=tls)  # opened here: no fork follows
    try:
        registry = Registry(settings.resolved_database_url())
        bridge = open_bridge(bridge_settings, link, registry=registry, enqueue=enqueue)
        try:
            return _serve(api, args.host, args.port)
        finally:
            bridge.close()  # before the session: a declared subscriber blocks exit
    finally:
        link.close()


def reconcile(ctx, send, *, stale_after_s: float) -> dict[str, int]:
    """Send again: clips without a verdict, kept clips without triplets, training runs
    running for longer than ``stale_after_s`` and candidates without a gate decision. Safe to
    run any time: every task is idempotent."""
    from services.pipeline import queries
    from services.pipeline.stages import is_held_out
    from services.pipeline.stages.gate import gate_decision
    from services.pipeline.task_names import TASK_AUGMENT, TASK_GATE, TASK_REPLAY, TASK_TRAIN
    from services.registry import CANDIDATE, NotFoundError

    reg, s, sent = ctx.registry, ctx.settings, {"replay": 0, "augment": 0, "train": 0, "gate": 0}
    offset = 0
    while True:
        page = reg.list_clips(verdict="pending", limit=500, offset=offset)
        for clip in page.items:
            send(TASK_REPLAY, [clip.id])
            sent["replay"] += 1
        offset += len(page.items)
        if offset >= page.total or not page.items:
            break
    augmented = queries.clips_with_triplets(reg)
    for clip_id in queries.kept_clip_ids(reg):
        if (
            clip_id not in augmented
            and not is_held_out(clip_id, s.holdout_modulus)
            and not queries.augmented_sets_of_clip(reg, clip_id)
        ):
            send(TASK_AUGMENT, [clip_id])
            sent["augment"] += 1
    cutoff = datetime.now(UTC) - timedelta(seconds=stale_after_s)
    for run in queries.training_runs(reg, s.model_name):
        if run.status == "running" and run.started_at < cutoff and run.config.get("request_id"):
            send(TASK_TRAIN, [run.config["request_id"]])
            sent["train"] += 1
    try:
        candidate = reg.get_alias(s.model_name, CANDIDATE)
    except NotFoundError:
        candidate = None
    if candidate is not None and gate_decision(ctx, candidate.version) is None:
        send(TASK_GATE, [candidate.version])
        sent["gate"] += 1
    return sent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.pipeline")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("bootstrap")
    t = sub.add_parser("train")
    t.add_argument("--request", default=None)
    t.add_argument("--clip", action="append", default=None)
    g = sub.add_parser("gate")
    g.add_argument("version", type=int)
    r = sub.add_parser("reconcile")
    r.add_argument("--stale-after-s", type=float, default=None)
    for name in ("ingest", "dashboard"):
        p = sub.add_parser(name)
        p.add_argument("--host", default="127.0.0.1")
        p.add_argument("--port", type=int, default=8000 if name == "ingest" else 8100)
        if name == "ingest":
            p.add_argument("--zenoh", action="store_true", help="also take clips over Zenoh")
    args = parser.parse_args(argv)

    from services.pipeline.task_names import TASK_GATE, TASK_TRAIN

    app, settings = _app()
    if args.command == "bootstrap":
        from services.pipeline.policies import ensure_champion

        ctx = app.pipeline_context()
        v = ensure_champion(ctx.registry, ctx.store, settings)
        print(json.dumps({"model": v.model_name, "champion": v.version}))
    elif args.command == "train":
        request = args.request or f"manual-{uuid.uuid4().hex[:12]}"
        app.send_task(TASK_TRAIN, args=[request], kwargs={"clip_ids": args.clip})
        print(json.dumps({"request_id": request}))
    elif args.command == "gate":
        app.send_task(TASK_GATE, args=[args.version])
    elif args.command == "reconcile":
        stale = args.stale_after_s
        if stale is None:
            stale = settings.visibility_timeout_s
        sent = reconcile(
            app.pipeline_context(), lambda n, a: app.send_task(n, args=a), stale_after_s=stale
        )
        print(json.dumps(sent))
    elif args.command == "ingest":
        return _ingest(app, settings, args)
    elif args.command == "dashboard":
        from services.gate.__main__ import main as serve_dashboard

        return serve_dashboard(["--host", args.host, "--port", str(args.port)])
    return 0


if __name__ == "__main__":
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())  # its links are closed: no interpreter finalization (see there)
