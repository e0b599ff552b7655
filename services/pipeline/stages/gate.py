"""The gate for one candidate version: closed loop on the held-out sets against the champion,
the rule, the decision with its figures in the promotion log, and the publish hook.

Held-out sets: the kept clips in the held-out share (``is_held_out``, never trained on; at
most ``holdout_max_clips``, newest kept first) and ``nominal_count`` generated nominal
scenes (fixed seed). Idempotent by version: a version with a gate decision in the promotion
log (alias ``champion`` or ``rejected`` moved to it by the gate) returns that decision; a
promoted one is published again (publishers are idempotent per version).

The worker keeps each policy's figures per split (``ctx.evaluations``,
services/gate/eval_cache.py): the champion is driven through a split only when its scenes
changed since the last gate call; ``reused_evaluations`` in the decision names the splits
taken from that cache.
"""

from __future__ import annotations

import logging
from typing import Any

from services.pipeline import queries
from services.pipeline.context import Context
from services.pipeline.policies import ensure_champion
from services.pipeline.stages import TRANSIENT, StageResult, is_held_out, jsonable
from services.pipeline.stages.replay import read_clip_object
from services.registry import CANDIDATE, CHAMPION, ModelVersionEntry, NotFoundError

log = logging.getLogger(__name__)

ACTOR = "gate"
REJECTED = "rejected"  # alias: the gate's latest rejection (the log keeps every one)


def gate(ctx: Context, version: int) -> StageResult:
    reg, name = ctx.registry, ctx.settings.model_name
    try:
        candidate = reg.get_model_version(name, version)
    except NotFoundError:
        return StageResult(False, f"no version {version} of {name!r}")
    decided = gate_decision(ctx, version)
    if decided is not None:
        promoted = decided.alias == CHAMPION
        if promoted:
            _publish(ctx, candidate)
        else:  # a worker lost between the two writes of a rejection: finish it
            _drop_candidate(ctx, candidate, decided.reason)
        return StageResult(promoted, decided.reason, reused=True, data={"version": version})
    champion = ensure_champion(reg, ctx.store, ctx.settings)
    if champion.version == version:
        return StageResult(True, f"v{version} is the champion already", data={"version": version})

    sets, ids = _eval_sets(ctx, candidate)
    if not sets.disengagement:
        return _reject(ctx, candidate, "rejected: no held-out disengagement clip to judge on",
                       {"incumbent_version": champion.version})  # fmt: skip
    decision = _judge(ctx, candidate, champion, sets, ids)
    if decision["promote"]:
        reg.promote(name, version, actor=ACTOR, reason=decision["reason"], decision=decision)
        _publish(ctx, reg.get_model_version(name, version))
        return StageResult(True, decision["reason"], data={"version": version})
    return _reject(ctx, candidate, decision["reason"], decision)


def gate_decision(ctx: Context, version: int):
    """The gate's recorded decision on ``version`` (its promotion-log row), or None."""
    page = ctx.registry.promotions(model_name=ctx.settings.model_name, limit=500)
    for p in page.items:  # newest first
        if p.actor == ACTOR and p.to_version == version and p.alias in (CHAMPION, REJECTED):
            return p
    return None


def _eval_sets(ctx: Context, candidate: ModelVersionEntry):
    from services.gate.harness import EvalSets
    from services.trainer.data import nominal_set

    s = ctx.settings
    trained = set(candidate.clip_ids)
    held = [
        c for c in reversed(queries.kept_clip_ids(ctx.registry))
        if is_held_out(c, s.holdout_modulus) and c not in trained
    ][: s.holdout_max_clips]  # fmt: skip
    scenes, ids = [], []
    for clip_id in sorted(held):
        try:
            record = read_clip_object(ctx, ctx.registry.get_clip(clip_id).object_key)
        except TRANSIENT:
            raise
        except Exception as exc:  # a damaged held-out clip leaves the set, not the gate
            log.warning("held-out clip %s unreadable: %s", clip_id, exc)
            continue
        scenes.append(record.scenario)
        ids.append(clip_id)
    for path in holdout_files(s.holdout_clip_dirs):  # clip files held out elsewhere
        from dtccl.clips.reader import read_clip

        try:
            scenes.append(read_clip(path).scenario)
        except Exception as exc:
            log.warning("held-out clip file %s unreadable: %s", path, exc)
            continue
        ids.append(f"file:{path.name}")
    nominal = nominal_set(s.nominal_count, s.nominal_seed, s.routes or None)
    return EvalSets(tuple(scenes), tuple(nominal), tuple(ids)), ids


def holdout_files(folders: list[str]) -> list:
    from pathlib import Path

    return sorted(f for d in folders for f in Path(d).glob("*.mcap"))


def _judge(ctx, candidate, champion, sets, ids) -> dict[str, Any]:
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.gate.harness import evaluate_policy
    from services.gate.harness import gate as gate_candidate
    from services.gate.rules import GateConfig

    s = ctx.settings
    config = GateConfig(
        min_gain=s.gate_min_gain, max_nominal_drop=s.gate_max_nominal_drop,
        collision_tolerance=s.gate_collision_tolerance,
    )  # fmt: skip
    cache = ctx.evaluations
    incumbent_dir = ctx.resolver.materialize(champion)
    incumbent = evaluate_policy(
        LearnedPlanner.from_checkpoint(incumbent_dir), sets,
        cache=cache, policy_key=champion.artifact_sha256,
    )  # fmt: skip
    outcome = gate_candidate(
        ctx.resolver.materialize(candidate), incumbent, sets, config,
        cache=cache, policy_key=candidate.artifact_sha256,
    )  # fmt: skip
    return jsonable(
        {
            **outcome.as_dict(),
            "incumbent": incumbent.as_dict(),
            "incumbent_version": champion.version,
            "candidate_version": candidate.version,
            # splits whose figures this worker had from an earlier gate call (eval_cache.py)
            "reused_evaluations": {
                "incumbent": list(incumbent.cached),
                "candidate": list(outcome.candidate.cached) if outcome.candidate else [],
            },
            "sets": {**sets.summary(), "disengagement_ids": ids},
            "config": {"min_gain": config.min_gain, "max_nominal_drop": config.max_nominal_drop,
                       "collision_tolerance": config.collision_tolerance},
        }
    )  # fmt: skip


def _reject(ctx: Context, candidate: ModelVersionEntry, reason: str, decision: dict) -> StageResult:
    reg, name = ctx.registry, candidate.model_name
    decision = {**decision, "promote": False, "reason": reason}
    reg.set_alias(name, REJECTED, candidate.version, actor=ACTOR, reason=reason, decision=decision)
    _drop_candidate(ctx, candidate, reason)
    log.info("%s v%d rejected: %s (the champion stays)", name, candidate.version, reason)
    return StageResult(False, reason, data={"version": candidate.version})


def _drop_candidate(ctx: Context, candidate: ModelVersionEntry, reason: str) -> None:
    reg, name = ctx.registry, candidate.model_name
    try:
        if reg.get_alias(name, CANDIDATE).version == candidate.version:
            reg.remove_alias(name, CANDIDATE, actor=ACTOR, reason=reason)
    except NotFoundError:
        pass


def _publish(ctx: Context, version: ModelVersionEntry) -> None:
    ctx.publisher.publish(version, ctx.store.path_of(version.artifact_sha256))


__all__ = ["ACTOR", "REJECTED", "gate", "gate_decision"]
