"""Replay filter of one clip: its verdict, replayed with the policy that drove it."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

from services.pipeline.context import Context
from services.pipeline.stages import TRANSIENT, StageResult, is_held_out
from services.registry import NotFoundError

log = logging.getLogger(__name__)


def read_clip_object(ctx: Context, key: str):
    """The ``ClipRecord`` stored under ``key`` (read through a temp file: the reader takes a
    path; the bytes are verified against the key first)."""
    from dtccl.clips.reader import read_clip

    data = ctx.store.get_bytes(key)
    with tempfile.TemporaryDirectory(prefix="clip-") as tmp:
        path = Path(tmp) / "clip.mcap"
        path.write_bytes(data)
        return read_clip(path)


def replay_filter(ctx: Context, clip_id: str) -> StageResult:
    """Record the clip's verdict (once: a second call returns the stored one)."""
    from services.augment.replay_filter import KEPT, ReplayConfig, unusable
    from services.trainer.round import filter_clips

    try:
        clip = ctx.registry.get_clip(clip_id)
    except NotFoundError:
        return StageResult(False, f"no clip {clip_id!r} in the registry")
    if clip.verdict is not None:
        v = clip.verdict
        return StageResult(v.verdict == KEPT, v.detail, reused=True, data=_data(ctx, clip_id, v))

    policy = ctx.resolver.for_policy_version(clip.policy_version)
    if policy is None:
        verdict = unusable(clip_id, f"unknown policy version {clip.policy_version!r}")
    else:
        try:
            record = read_clip_object(ctx, clip.object_key)
            config = ReplayConfig(runs=ctx.settings.replay_runs)
            verdict = filter_clips([record], policy, config, seed=ctx.settings.seed).verdicts[0]
        except TRANSIENT:
            raise
        except Exception as exc:  # an unreadable or unreplayable clip is a verdict, not a crash
            log.warning("clip %s: %s: %s", clip_id, type(exc).__name__, exc)
            verdict = unusable(clip_id, f"{type(exc).__name__}: {exc}"[:500])
    if verdict.clip_id != clip_id:  # the file's own id must be the row's (ingest checks it)
        verdict = unusable(clip_id, f"the clip file names itself {verdict.clip_id!r}")
    entry = ctx.registry.record_replay_verdict(verdict, policy_version=clip.policy_version)
    return StageResult(entry.verdict == KEPT, entry.detail, data=_data(ctx, clip_id, entry))


def _data(ctx: Context, clip_id: str, v) -> dict:
    return {
        "clip_id": clip_id,
        "verdict": v.verdict,
        "held_out": is_held_out(clip_id, ctx.settings.holdout_modulus),
    }


__all__ = ["read_clip_object", "replay_filter"]
