"""Lineage: augmented sets, training runs and model versions."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import func, insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from services.registry._common import (
    RegistryBase,
    absent,
    check_model_name,
    check_page,
    check_text,
    existing_clip_ids,
    run_entry,
    version_entry,
    version_row,
)
from services.registry.errors import ConflictError, NotFoundError
from services.registry.models import (
    RUN_STATUSES,
    AugmentedSet,
    ModelVersion,
    TrainingRun,
    augmented_set_clips,
    model_version_clips,
    utcnow,
)
from services.registry.records import (
    AugmentedSetEntry,
    ModelVersionEntry,
    Page,
    TrainingRunEntry,
    aware,
)


class LineageOps(RegistryBase):
    """Augmented sets, training runs, model versions."""

    def add_augmented_set(
        self,
        *,
        object_sha256: str,
        clip_ids: Sequence[str],
        config: Mapping[str, Any],
        counts: Mapping[str, Any],
    ) -> AugmentedSetEntry:
        check_text(object_sha256=object_sha256)
        with self._tx() as s:
            ids = existing_clip_ids(s, clip_ids)
            row = AugmentedSet(
                object_sha256=object_sha256, config=dict(config), counts=dict(counts)
            )
            s.add(row)
            s.flush()
            if ids:
                s.execute(
                    insert(augmented_set_clips), [{"set_id": row.id, "clip_id": c} for c in ids]
                )
            return self._augmented_set(s, row)

    def get_augmented_set(self, set_id: int) -> AugmentedSetEntry:
        with self._tx() as s:
            row = s.get(AugmentedSet, set_id)
            if row is None:
                raise NotFoundError(f"no augmented set {set_id}")
            return self._augmented_set(s, row)

    @staticmethod
    def _augmented_set(s: Session, row: AugmentedSet) -> AugmentedSetEntry:
        clips = s.scalars(
            select(augmented_set_clips.c.clip_id)
            .where(augmented_set_clips.c.set_id == row.id)
            .order_by(augmented_set_clips.c.clip_id)
        )
        return AugmentedSetEntry(
            id=row.id,
            object_sha256=row.object_sha256,
            clip_ids=tuple(clips),
            config=dict(row.config),
            counts=dict(row.counts),
            created_at=aware(row.created_at),  # type: ignore[arg-type]
        )

    def start_training_run(
        self,
        *,
        model_name: str,
        method: str,
        config: Mapping[str, Any],
        parent_version_id: int | None = None,
        augmented_set_id: int | None = None,
    ) -> TrainingRunEntry:
        check_model_name(model_name)
        check_text(method=method)
        with self._tx() as s:
            if parent_version_id is not None and s.get(ModelVersion, parent_version_id) is None:
                raise NotFoundError(f"no model version with id {parent_version_id}")
            if augmented_set_id is not None and s.get(AugmentedSet, augmented_set_id) is None:
                raise NotFoundError(f"no augmented set {augmented_set_id}")
            row = TrainingRun(
                model_name=model_name,
                method=method,
                status="running",
                parent_version_id=parent_version_id,
                augmented_set_id=augmented_set_id,
                config=dict(config),
                metrics={},
            )
            s.add(row)
            s.flush()
            return run_entry(row)

    def finish_training_run(
        self,
        run_id: int,
        *,
        status: str,
        metrics: Mapping[str, Any] | None = None,
        error: str = "",
    ) -> TrainingRunEntry:
        if status not in RUN_STATUSES[1:]:
            raise ValueError(f"a run finishes as 'succeeded' or 'failed', not {status!r}")
        check_text(error=error)
        with self._tx() as s:
            row = s.get(TrainingRun, run_id)
            if row is None:
                raise NotFoundError(f"no training run {run_id}")
            if row.status != "running":
                raise ConflictError(f"training run {run_id} finished already ({row.status})")
            row.status, row.error, row.finished_at = status, error, utcnow()
            row.metrics = dict(metrics or {})
            return run_entry(row)

    def get_training_run(self, run_id: int) -> TrainingRunEntry:
        with self._tx() as s:
            row = s.get(TrainingRun, run_id)
            if row is None:
                raise NotFoundError(f"no training run {run_id}")
            return run_entry(row)

    def register_model_version(
        self,
        *,
        model_name: str,
        artifact_sha256: str,
        config: Mapping[str, Any],
        metrics: Mapping[str, Any],
        parent_id: int | None = None,
        clip_ids: Sequence[str] = (),
        training_run_id: int | None = None,
        description: str = "",
    ) -> ModelVersionEntry:
        """A new version of ``model_name``, numbered max + 1 (from 1). With
        ``training_run_id`` the run is linked to it as its output."""
        check_model_name(model_name)
        check_text(artifact_sha256=artifact_sha256, description=description)
        for _ in range(3):
            try:
                with self._tx() as s:
                    return self._insert_version(
                        s,
                        model_name=model_name,
                        artifact_sha256=artifact_sha256,
                        config=config,
                        metrics=metrics,
                        parent_id=parent_id,
                        clip_ids=clip_ids,
                        training_run_id=training_run_id,
                        description=description,
                    )
            except IntegrityError:
                continue  # another writer took this version number: count again
        raise ConflictError(f"could not number a new version of {model_name!r}")

    def _insert_version(
        self,
        s: Session,
        *,
        model_name: str,
        artifact_sha256: str,
        config: Mapping[str, Any],
        metrics: Mapping[str, Any],
        parent_id: int | None,
        clip_ids: Sequence[str],
        training_run_id: int | None,
        description: str,
    ) -> ModelVersionEntry:
        if parent_id is not None and s.get(ModelVersion, parent_id) is None:
            raise NotFoundError(f"no model version with id {parent_id}")
        run = None
        if training_run_id is not None:
            run = s.get(TrainingRun, training_run_id)
            if run is None:
                raise NotFoundError(f"no training run {training_run_id}")
            if run.output_version_id is not None:
                raise ConflictError(f"training run {training_run_id} has a version already")
        ids = existing_clip_ids(s, clip_ids)
        last = s.scalar(
            select(func.max(ModelVersion.version)).where(ModelVersion.model_name == model_name)
        )
        row = ModelVersion(
            model_name=model_name,
            version=(last or 0) + 1,
            parent_id=parent_id,
            artifact_sha256=artifact_sha256,
            config=dict(config),
            metrics=dict(metrics),
            description=description,
        )
        s.add(row)
        s.flush()
        if ids:
            s.execute(
                insert(model_version_clips), [{"version_id": row.id, "clip_id": c} for c in ids]
            )
        if run is not None:
            run.output_version_id = row.id
            s.flush()
        return version_entry(s, row)

    def get_model_version(self, model_name: str, version: int) -> ModelVersionEntry:
        with self._tx() as s:
            return version_entry(s, version_row(s, model_name, version))

    def get_model_version_by_id(self, version_id: int) -> ModelVersionEntry:
        with self._tx() as s:
            row = s.get(ModelVersion, version_id)
            if row is None:
                raise NotFoundError(f"no model version with id {version_id}")
            return version_entry(s, row)

    def list_model_versions(
        self, *, model_name: str | None = None, limit: int = 50, offset: int = 0
    ) -> Page[ModelVersionEntry]:
        """Newest first."""
        check_page(limit, offset)
        if absent(model_name):
            return Page((), 0, limit, offset)
        query = select(ModelVersion)
        if model_name is not None:
            query = query.where(ModelVersion.model_name == model_name)
        with self._tx() as s:
            total = s.scalar(select(func.count()).select_from(query.subquery())) or 0
            rows = s.scalars(
                query.order_by(ModelVersion.id.desc()).limit(limit).offset(offset)
            ).all()
            return Page(tuple(version_entry(s, r) for r in rows), total, limit, offset)

    def model_names(self) -> tuple[str, ...]:
        with self._tx() as s:
            return tuple(
                s.scalars(
                    select(ModelVersion.model_name).distinct().order_by(ModelVersion.model_name)
                )
            )

    def lineage(self, model_name: str, version: int) -> tuple[ModelVersionEntry, ...]:
        """The version, its parent, the parent's parent, ... (oldest last)."""
        with self._tx() as s:
            row: ModelVersion | None = version_row(s, model_name, version)
            chain: list[ModelVersionEntry] = []
            seen: set[int] = set()
            while row is not None and row.id not in seen:  # a cycle cannot be built, but
                seen.add(row.id)  # a hand-edited database should not hang us
                chain.append(version_entry(s, row))
                row = s.get(ModelVersion, row.parent_id) if row.parent_id is not None else None
            return tuple(chain)
