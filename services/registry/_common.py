"""What every part of ``Registry`` shares: name rules, row -> record conversions, row
lookups used across parts, and the base class holding the engine and the transaction."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterable, Iterator

from sqlalchemy import Engine, inspect, select, text
from sqlalchemy.orm import Session

from services.registry.db import make_engine, make_sessionmaker
from services.registry.errors import NotFoundError, SchemaMissingError
from services.registry.models import (
    Alias,
    Bus,
    Clip,
    ModelVersion,
    TrainingRun,
    Verdict,
    model_version_clips,
)
from services.registry.records import (
    BusEntry,
    ClipEntry,
    ModelVersionEntry,
    NewClip,
    TrainingRunEntry,
    VerdictEntry,
    aware,
)

# Bus ids and alias names become parts of Zenoh key expressions and URLs: keep them plain.
BUS_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")  # = dtccl.protocol.keys ids
ALIAS_NAME = re.compile(r"[a-z][a-z0-9_-]{0,49}")
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
CHAMPION, CANDIDATE = "champion", "candidate"
PENDING = "pending"  # a clip filter: no verdict yet
MAX_PAGE = 500


def valid_bus_id(bus_id: str) -> bool:
    return bool(BUS_ID.fullmatch(bus_id))


# PostgreSQL text cannot hold NUL: a key with one cannot exist (a lookup finds nothing, it
# does not fail), and a value with one is refused before it reaches the database.
def absent(*keys: str | None) -> bool:
    return any(k is not None and "\x00" in k for k in keys)


def check_text(**values: str | None) -> None:
    for name, value in values.items():
        if value is not None and "\x00" in value:
            raise ValueError(f"{name} holds a NUL character")


def check_page(limit: int, offset: int) -> None:
    if not 1 <= limit <= MAX_PAGE:
        raise ValueError(f"limit must be in 1..{MAX_PAGE}, got {limit}")
    if offset < 0:
        raise ValueError(f"offset must be >= 0, got {offset}")


def check_model_name(name: str) -> None:
    if not MODEL_NAME.fullmatch(name):
        raise ValueError(f"model name {name!r}: use letters, digits, '.', '_', '-' (max 100)")


# -- rows -> records --------------------------------------------------------------------------


def bus_entry(row: Bus) -> BusEntry:
    return BusEntry(
        id=row.id,
        description=row.description,
        disabled=row.disabled,
        created_at=aware(row.created_at),  # type: ignore[arg-type]
        running_version=row.running_version,
        last_seen_at=aware(row.last_seen_at),
    )


def verdict_entry(row: Verdict | None) -> VerdictEntry | None:
    if row is None:
        return None
    return VerdictEntry(
        verdict=row.verdict,
        reasons={str(k): int(v) for k, v in row.reasons.items()},
        failures=row.failures,
        runs=row.runs,
        detail=row.detail,
        policy_version=row.policy_version,
        decided_at=aware(row.decided_at),  # type: ignore[arg-type]
    )


_CLIP_FIELDS = tuple(NewClip.__dataclass_fields__)


def clip_entry(row: Clip) -> ClipEntry:
    values = {name: getattr(row, name) for name in _CLIP_FIELDS}
    return ClipEntry(
        **values,
        received_at=aware(row.received_at),  # type: ignore[arg-type]
        enqueued_at=aware(row.enqueued_at),
        verdict=verdict_entry(row.verdict),
    )


def run_entry(row: TrainingRun) -> TrainingRunEntry:
    return TrainingRunEntry(
        id=row.id,
        model_name=row.model_name,
        method=row.method,
        status=row.status,
        parent_version_id=row.parent_version_id,
        augmented_set_id=row.augmented_set_id,
        output_version_id=row.output_version_id,
        config=dict(row.config),
        metrics=dict(row.metrics),
        error=row.error,
        started_at=aware(row.started_at),  # type: ignore[arg-type]
        finished_at=aware(row.finished_at),
    )


def get_bus_row(s: Session, bus_id: str) -> Bus:
    row = None if absent(bus_id) else s.get(Bus, bus_id)
    if row is None:
        raise NotFoundError(f"unknown bus {bus_id!r}")
    return row


def existing_clip_ids(s: Session, clip_ids: Iterable[str]) -> tuple[str, ...]:
    ids = tuple(dict.fromkeys(clip_ids))  # unique, in order
    if not ids:
        return ()
    lookup = [c for c in ids if not absent(c)]
    found = set(s.scalars(select(Clip.id).where(Clip.id.in_(lookup)))) if lookup else set()
    missing = [c for c in ids if c not in found]
    if missing:
        raise NotFoundError(
            f"no clip {missing[0]!r}" + (f" (+{len(missing) - 1} more)" if len(missing) > 1 else "")
        )
    return ids


def version_row(s: Session, model_name: str, version: int) -> ModelVersion:
    row = None
    if not absent(model_name):
        row = s.scalar(
            select(ModelVersion).where(
                ModelVersion.model_name == model_name, ModelVersion.version == version
            )
        )
    if row is None:
        raise NotFoundError(f"no version {version} of model {model_name!r}")
    return row


def version_entry(s: Session, row: ModelVersion) -> ModelVersionEntry:
    parent = s.get(ModelVersion, row.parent_id) if row.parent_id is not None else None
    clips = s.scalars(
        select(model_version_clips.c.clip_id)
        .where(model_version_clips.c.version_id == row.id)
        .order_by(model_version_clips.c.clip_id)
    )
    run_id = s.scalar(select(TrainingRun.id).where(TrainingRun.output_version_id == row.id))
    aliases = s.scalars(select(Alias.alias).where(Alias.version_id == row.id).order_by(Alias.alias))
    return ModelVersionEntry(
        id=row.id,
        model_name=row.model_name,
        version=row.version,
        parent_id=row.parent_id,
        parent_version=parent.version if parent else None,
        parent_model_name=parent.model_name if parent else None,
        training_run_id=run_id,
        artifact_sha256=row.artifact_sha256,
        config=dict(row.config),
        metrics=dict(row.metrics),
        description=row.description,
        created_at=aware(row.created_at),  # type: ignore[arg-type]
        clip_ids=tuple(clips),
        aliases=tuple(aliases),
    )


class RegistryBase:
    """The engine and one transaction per operation; ``buses``, ``clips``, ``lineage`` and
    ``aliases`` add the operations, ``repository.Registry`` combines them."""

    def __init__(self, url_or_engine: str | Engine) -> None:
        self.engine = (
            make_engine(url_or_engine) if isinstance(url_or_engine, str) else url_or_engine
        )
        self._sessions = make_sessionmaker(self.engine)

    @contextlib.contextmanager
    def _tx(self) -> Iterator[Session]:
        with self._sessions() as session, session.begin():
            yield session

    def ping(self) -> None:
        """Raise unless the database answers and holds the registry's tables (``/readyz``):
        ``SchemaMissingError`` for a database nobody migrated yet."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
            if not inspect(conn).has_table(ModelVersion.__tablename__):
                raise SchemaMissingError(
                    f"the registry database {self.engine.url.render_as_string()} has no "
                    f"registry tables: migrate it first (alembic upgrade head, e.g. "
                    f"`python -m services.pipeline bootstrap` or ingest with "
                    f"DTCCL_MIGRATE_ON_START=true)"
                )

    def dispose(self) -> None:
        self.engine.dispose()
