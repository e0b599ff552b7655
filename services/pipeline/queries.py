"""Read-only questions the pipeline asks of the registry tables that ``Registry`` has no
method for (which augmented sets hold a clip, which runs a request made, which kept clips
are ready to train on). Reads only: every write still goes through ``Registry``."""

from __future__ import annotations

from collections.abc import Iterable

from sqlalchemy import select
from sqlalchemy.orm import Session

from services.registry.models import AugmentedSet, TrainingRun, Verdict, augmented_set_clips
from services.registry.records import AugmentedSetEntry, TrainingRunEntry
from services.registry.repository import Registry

AUGMENT_STAGE = "augment"  # config["stage"] of a clip's own augmented set
TRAIN_STAGE = "train"  # config["stage"] of the union set a training run learned from


def augmented_sets_of_clip(
    registry: Registry, clip_id: str, *, stage: str = AUGMENT_STAGE
) -> list[AugmentedSetEntry]:
    """The augmented sets made from ``clip_id`` at ``stage``, newest first."""
    with Session(registry.engine) as s:
        ids = s.scalars(
            select(AugmentedSet.id)
            .join(augmented_set_clips, augmented_set_clips.c.set_id == AugmentedSet.id)
            .where(augmented_set_clips.c.clip_id == clip_id)
            .order_by(AugmentedSet.id.desc())
        ).all()
    sets = [registry.get_augmented_set(i) for i in ids]
    return [a for a in sets if a.config.get("stage") == stage]


def clips_with_triplets(registry: Registry) -> dict[str, AugmentedSetEntry]:
    """clip id -> its newest own augmented set that holds at least one triplet."""
    with Session(registry.engine) as s:
        rows = s.execute(
            select(augmented_set_clips.c.clip_id, AugmentedSet.id)
            .join(AugmentedSet, augmented_set_clips.c.set_id == AugmentedSet.id)
            .order_by(AugmentedSet.id)
        ).all()
    out: dict[str, AugmentedSetEntry] = {}
    for set_id in sorted({set_id for _, set_id in rows}):
        entry = registry.get_augmented_set(set_id)
        if entry.config.get("stage") == AUGMENT_STAGE and entry.counts.get("triplets", 0) > 0:
            for clip_id in entry.clip_ids:
                out[clip_id] = entry  # ascending ids: the newest wins
    return out


def kept_clip_ids(registry: Registry) -> list[str]:
    """Clips the replay filter kept, oldest decision first."""
    with Session(registry.engine) as s:
        return list(
            s.scalars(
                select(Verdict.clip_id)
                .where(Verdict.verdict == "kept")
                .order_by(Verdict.decided_at, Verdict.clip_id)
            )
        )


def training_runs(registry: Registry, model_name: str) -> list[TrainingRunEntry]:
    """Every training run of ``model_name``, oldest first."""
    with Session(registry.engine) as s:
        ids = s.scalars(
            select(TrainingRun.id)
            .where(TrainingRun.model_name == model_name)
            .order_by(TrainingRun.id)
        ).all()
    return [registry.get_training_run(i) for i in ids]


def runs_of_request(registry: Registry, model_name: str, request_id: str) -> list[TrainingRunEntry]:
    runs = training_runs(registry, model_name)
    return [r for r in runs if r.config.get("request_id") == request_id]


def clip_ids_of_runs(runs: Iterable[TrainingRunEntry]) -> set[str]:
    return {c for r in runs for c in r.config.get("clip_ids", ())}


__all__ = [
    "AUGMENT_STAGE",
    "TRAIN_STAGE",
    "augmented_sets_of_clip",
    "clip_ids_of_runs",
    "clips_with_triplets",
    "kept_clip_ids",
    "runs_of_request",
    "training_runs",
]
