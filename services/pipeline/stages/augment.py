"""Augmentation of one kept clip: its triplet shard in the object store and an augmented-set
row; and the trigger that asks for a training run once enough new clips are ready."""

from __future__ import annotations

import hashlib
import logging
import tempfile
from pathlib import Path

from services.pipeline import queries
from services.pipeline.context import Context
from services.pipeline.stages import TRANSIENT, StageResult, is_held_out
from services.pipeline.stages.replay import read_clip_object
from services.registry import NotFoundError

log = logging.getLogger(__name__)


def augment(ctx: Context, clip_id: str) -> StageResult:
    """Triplets of a kept, not held-out clip (once: a second call returns the stored set)."""
    from services.augment.triplets import write_shard
    from services.trainer.round import build_triplets

    s = ctx.settings
    try:
        clip = ctx.registry.get_clip(clip_id)
    except NotFoundError:
        return StageResult(False, f"no clip {clip_id!r} in the registry")
    if clip.verdict is None or clip.verdict.verdict != "kept":
        return StageResult(False, f"clip {clip_id} is not kept by the replay filter")
    if is_held_out(clip_id, s.holdout_modulus):
        return StageResult(False, f"clip {clip_id} is held out for the gate, never trained on")
    done = queries.augmented_sets_of_clip(ctx.registry, clip_id)
    if done:
        return StageResult(True, "augmented before", reused=True, data=_data(done[0]))

    policy = ctx.resolver.for_policy_version(clip.policy_version)
    if policy is None:
        return StageResult(False, f"unknown policy version {clip.policy_version!r}")
    try:
        record = read_clip_object(ctx, clip.object_key)
        batch = build_triplets(
            [record], policy, seed=s.seed, stride=s.augment_stride,
            negative_operators=s.negative_operators,
        )  # fmt: skip
    except TRANSIENT:
        raise
    except Exception as exc:  # a clip the augmenter cannot use: say so, do not crash
        log.warning("augment %s: %s: %s", clip_id, type(exc).__name__, exc)
        return StageResult(False, f"augmentation failed: {type(exc).__name__}: {exc}"[:500])
    if len(batch) == 0:
        return StageResult(False, f"clip {clip_id}: no usable frame gave a triplet")
    with tempfile.TemporaryDirectory(prefix="shard-", dir=_tmp(ctx)) as tmp:
        key = ctx.store.put_file(write_shard(batch, Path(tmp) / "triplets.safetensors"))
    entry = ctx.registry.add_augmented_set(
        object_sha256=key,
        clip_ids=[clip_id],
        config={
            "stage": queries.AUGMENT_STAGE,
            "policy_version": clip.policy_version,
            "seed": s.seed,
            "stride": s.augment_stride,
            "negative_operators": s.negative_operators,
        },
        counts={"triplets": len(batch), "negative_ops": _count(batch.negative_ops)},
    )
    return StageResult(True, f"{len(batch)} triplets", data=_data(entry))


def _tmp(ctx: Context) -> Path:
    path = ctx.settings.work_dir()
    path.mkdir(parents=True, exist_ok=True)
    return path


def _count(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in items:
        out[str(x)] = out.get(str(x), 0) + 1
    return out


def _data(entry) -> dict:
    return {
        "augmented_set_id": entry.id,
        "object_sha256": entry.object_sha256,
        "triplets": entry.counts.get("triplets", 0),
    }


def ready_clips(ctx: Context) -> tuple[list[str], list[str]]:
    """``(eligible, new)``: kept, augmented, not held-out clips that no running or succeeded
    training run has taken; ``new``: those no run at all has tried (failed runs' clips are
    eligible again, but do not count towards the trigger twice)."""
    runs = queries.training_runs(ctx.registry, ctx.settings.model_name)
    taken = queries.clip_ids_of_runs(r for r in runs if r.status != "failed")
    tried = queries.clip_ids_of_runs(runs)
    augmented = queries.clips_with_triplets(ctx.registry)
    eligible = [c for c in queries.kept_clip_ids(ctx.registry) if c in augmented and c not in taken]
    return eligible, [c for c in eligible if c not in tried]


def training_request(ctx: Context) -> str | None:
    """The id of the automatic training request to send now, or None (too few new clips).
    Named by its clips, so that two augment tasks seeing the same clips ask once."""
    if not ctx.settings.auto_train:
        return None
    eligible, new = ready_clips(ctx)
    if len(new) < ctx.settings.train_min_clips:
        return None
    digest = hashlib.sha256(",".join(sorted(eligible)).encode()).hexdigest()[:16]
    return f"auto-{digest}"


__all__ = ["augment", "ready_clips", "training_request"]
