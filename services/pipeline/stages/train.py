"""A training request: fine-tune the champion on kept, augmented clips into a candidate.

Idempotent by ``request_id`` (stored in the run's ``config``): a request that produced a
version returns it; one that failed for a reason (too few triplets, a diverging loss)
returns that reason; a run left ``running`` by a dead worker is closed as
``interrupted`` and the request starts again on the same clips. Order of writes: version
(which links the run), ``candidate`` alias, run finished; a crash between any two is
completed by the redelivered task, so a request yields at most one version.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path
from typing import Any

from services.pipeline import queries
from services.pipeline.context import Context
from services.pipeline.policies import checkpoint_hash, ensure_champion
from services.pipeline.stages import TRANSIENT, StageResult, jsonable
from services.pipeline.stages.augment import ready_clips
from services.registry import CANDIDATE, ModelVersionEntry, TrainingRunEntry

log = logging.getLogger(__name__)

INTERRUPTED = "interrupted"
ACTOR = "trainer"


def train(ctx: Context, request_id: str, clip_ids: list[str] | None = None) -> StageResult:
    reg, name = ctx.registry, ctx.settings.model_name
    runs = queries.runs_of_request(reg, name, request_id)
    for r in runs:
        if r.output_version_id is not None:
            version = reg.get_model_version_by_id(r.output_version_id)
            if r.status == "running":  # the worker died after registering: finish its job
                _finish(ctx, r, version)
            return _done(version, r, reused=True)
    for r in runs:
        if r.status == "failed" and not r.error.startswith(INTERRUPTED):
            return StageResult(False, r.error, reused=True, data={"run_id": r.id})
    for r in runs:
        if r.status == "running":
            reg.finish_training_run(
                r.id, status="failed",
                error=f"{INTERRUPTED}: the worker was lost; the request was delivered again",
            )  # fmt: skip
    first = runs[0].config.get("clip_ids") if runs else None
    ids = list(first if first is not None else clip_ids if clip_ids else ready_clips(ctx)[0])
    return _train(ctx, request_id, ids)


def _train(ctx: Context, request_id: str, clip_ids: list[str]) -> StageResult:
    from services.trainer.finetune import FinetuneConfig

    s, reg = ctx.settings, ctx.registry
    champion = ensure_champion(reg, ctx.store, s)
    config = FinetuneConfig(
        method=s.method, steps=s.finetune_steps, batch_size=s.finetune_batch_size,
        max_epochs=s.finetune_max_epochs, min_triplets=s.finetune_min_triplets,
        lr=s.finetune_lr, seed=s.seed,
        grad_clip=s.finetune_grad_clip, warmup_fraction=s.finetune_warmup_fraction,
        threads=s.torch_threads,
    )  # fmt: skip
    augmented = queries.clips_with_triplets(reg)
    used = [c for c in clip_ids if c in augmented]
    union = _union_set(ctx, [augmented[c] for c in used]) if used else None
    run = reg.start_training_run(
        model_name=s.model_name,
        method=config.method,
        config={"request_id": request_id, "clip_ids": clip_ids, "finetune": config.to_dict(),
                "parent_version": champion.version},
        parent_version_id=champion.id,
        augmented_set_id=union.id if union else None,
    )  # fmt: skip
    if union is None:
        return _fail(ctx, run, "no kept, augmented clips to train on")
    work = s.work_dir() / f"run-{run.id}"
    try:
        result = run_finetune(ctx, champion, union.object_sha256, work, config)
    except TRANSIENT:
        raise
    except Exception as exc:  # FinetuneError (too few triplets), FloatingPointError, ...
        shutil.rmtree(work, ignore_errors=True)
        return _fail(ctx, run, f"fine-tuning stopped: {type(exc).__name__}: {exc}")
    superseded = _superseded(ctx, request_id, run)
    if superseded is not None:  # a second delivery of this request ran alongside this one
        shutil.rmtree(work, ignore_errors=True)
        return superseded
    from dtccl.protocol.artifact import pack_checkpoint

    key = ctx.store.put_bytes(pack_checkpoint(result.candidate))
    metrics = {k: result.metrics.get(k) for k in ("final", "triplets", "seconds", "device")}
    version = reg.register_model_version(
        model_name=s.model_name,
        artifact_sha256=key,
        config={"request_id": request_id, "method": config.method,
                "finetune": config.to_dict(), "parent_version": champion.version,
                "augmented_set_id": union.id,
                "checkpoint_sha256": checkpoint_hash(result.candidate)},
        metrics=jsonable(metrics),
        parent_id=champion.id,
        clip_ids=used,
        training_run_id=run.id,
        description=f"{config.method} from v{champion.version} on {len(used)} clip(s)",
    )  # fmt: skip
    shutil.rmtree(work, ignore_errors=True)
    _finish(ctx, run, version)
    return _done(version, run, reused=False)


def run_finetune(ctx: Context, champion: ModelVersionEntry, shard_key: str, work: Path, config):
    """Fine-tune the champion on the union shard ``shard_key`` in ``work`` (the task's long
    step: a test delivers the task a second time while it runs)."""
    from services.trainer.finetune import finetune

    policy = ctx.resolver.materialize(champion)
    replay = [Path(d) for d in ctx.settings.replay_data_dirs] or [_replay_data(ctx, policy)]
    shutil.rmtree(work, ignore_errors=True)  # a previous attempt's leftovers
    # The filesystem store's path is the shard itself; an S3 store would download it here.
    return finetune(policy, [ctx.store.path_of(shard_key)], replay, work, config)


def _replay_data(ctx: Context, policy: Path) -> Path:
    """The replay buffer (expert samples with the policy's features), built once."""
    from services.trainer.data import build_replay_data

    s = ctx.settings
    out = s.data_dir.resolve() / "replay-data" / checkpoint_hash(policy)[:16]
    return build_replay_data(policy, out, s.replay_samples, s.seed, s.routes)  # []: every route


def _union_set(ctx: Context, sets: list) -> Any:
    """One shard of every clip's triplets, stored, with an augmented-set row listing them all
    (the run's ``augmented_set_id``: lineage from a version back to its clips)."""
    from services.augment.triplets import TripletBatch, read_shard, write_shard

    batch = TripletBatch.concat([read_shard(ctx.store.path_of(a.object_sha256)) for a in sets])
    work = ctx.settings.work_dir()
    work.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="union-", dir=work) as tmp:
        key = ctx.store.put_file(write_shard(batch, Path(tmp) / "triplets.safetensors"))
    clip_ids = sorted({c for a in sets for c in a.clip_ids})
    return ctx.registry.add_augmented_set(
        object_sha256=key,
        clip_ids=clip_ids,
        config={"stage": queries.TRAIN_STAGE, "sources": [a.id for a in sets]},
        counts={"triplets": len(batch), "clips": len(clip_ids)},
    )


def _superseded(ctx: Context, request_id: str, run: TrainingRunEntry) -> StageResult | None:
    """Before registering: if another delivery of the request registered a version, or closed
    this run as interrupted (it took this worker for dead), this run's result is dropped, so
    a request yields one version even when a visibility timeout was too short."""
    reg, name = ctx.registry, ctx.settings.model_name
    for other in queries.runs_of_request(reg, name, request_id):
        if other.id != run.id and other.output_version_id is not None:
            if reg.get_training_run(run.id).status == "running":
                reg.finish_training_run(
                    run.id,
                    status="failed",
                    error=f"superseded: run {other.id} of the same request registered first",
                )
            return _done(reg.get_model_version_by_id(other.output_version_id), other, reused=True)
    if reg.get_training_run(run.id).status != "running":
        return StageResult(
            False,
            "superseded: another delivery of the request took over",
            reused=True,
            data={"run_id": run.id},
        )
    return None


def _finish(ctx: Context, run: TrainingRunEntry, version: ModelVersionEntry) -> None:
    ctx.registry.set_alias(
        version.model_name, CANDIDATE, version.version, actor=ACTOR,
        reason=f"fine-tuned from v{run.config.get('parent_version')} "
        f"on {len(version.clip_ids)} clip(s)",
    )  # fmt: skip
    ctx.registry.finish_training_run(run.id, status="succeeded", metrics=version.metrics)


def _fail(ctx: Context, run: TrainingRunEntry, reason: str) -> StageResult:
    reason = reason[:2000]
    log.warning("training run %d failed: %s (the champion stays)", run.id, reason)
    ctx.registry.finish_training_run(run.id, status="failed", error=reason)
    return StageResult(False, reason, data={"run_id": run.id})


def _done(version: ModelVersionEntry, run: TrainingRunEntry, *, reused: bool) -> StageResult:
    return StageResult(
        True,
        f"{version.model_name} v{version.version} is the candidate",
        reused=reused,
        data={"version": version.version, "run_id": run.id},
    )


__all__ = ["INTERRUPTED", "train"]
