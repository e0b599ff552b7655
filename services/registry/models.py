"""The registry's tables (SQLAlchemy 2, typed). The schema itself comes from the Alembic
migrations in ``migrations/``; a test checks that these models and the migrations agree.

Lineage: a ``ModelVersion`` points to its parent version and the clips it learned from
(``model_version_clips``); the ``TrainingRun`` that made it points to it
(``output_version_id``), to its parent and to the augmented set it trained on, which lists
its source clips. ``Alias`` rows are mutable
pointers (``champion``, ``candidate``); every move of one appends a ``PromotionLog`` row,
which is never updated or deleted (database triggers refuse it).

Access: ``ApiToken`` rows are the REST tokens of people and tools (``viewer`` reads,
``operator`` also moves aliases), stored as sha256 like the buses' tokens; ``AuditEntry``
rows, append-only like the promotion log, say who did what with them.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    Column,
    DateTime,
    ForeignKey,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

# Explicit constraint names, so that migrations on SQLite (batch mode) and PostgreSQL agree.
NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

SHA256_LEN = 64
VERDICTS = ("kept", "casual", "unusable")
RUN_STATUSES = ("running", "succeeded", "failed")
ROLES = ("viewer", "operator")  # each role may do what the ones before it may


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        datetime: DateTime(timezone=True),
        dict[str, Any]: JSON,
    }


class Bus(Base):
    __tablename__ = "buses"

    id: Mapped[str] = mapped_column(String(128), primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(SHA256_LEN))
    description: Mapped[str] = mapped_column(String(200), default="")
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # What the bus last reported (the fleet view): its running policy and when.
    running_version: Mapped[str | None] = mapped_column(String(100))
    last_seen_at: Mapped[datetime | None]


class Clip(Base):
    """One disengagement clip; ``id`` is the clip's own ``metadata.clip_id``, ``sha256`` the
    file's hash and its object-store key."""

    __tablename__ = "clips"

    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(SHA256_LEN), unique=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    bus_id: Mapped[str] = mapped_column(ForeignKey("buses.id"), index=True)
    received_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    route: Mapped[str] = mapped_column(String(200))
    network: Mapped[str] = mapped_column(String(200))
    place: Mapped[str] = mapped_column(String(200))
    scenario_kind: Mapped[str] = mapped_column(String(100))
    scenario_id: Mapped[str] = mapped_column(String(200))
    policy_version: Mapped[str] = mapped_column(String(100))
    trigger_reason: Mapped[str] = mapped_column(String(200))
    takeover_frame: Mapped[int] = mapped_column(Integer)
    takeover_time_ns: Mapped[int] = mapped_column(BigInteger)
    start_time_ns: Mapped[int] = mapped_column(BigInteger)
    frames: Mapped[int] = mapped_column(Integer)
    format_version: Mapped[str] = mapped_column(String(50))
    software_version: Mapped[str] = mapped_column(String(100))
    # Set once the pipeline was told; NULL means a sweep should enqueue it again.
    enqueued_at: Mapped[datetime | None]

    verdict: Mapped[Verdict | None] = relationship(back_populates="clip", lazy="joined")


class Verdict(Base):
    """The replay filter's verdict on a clip (one per clip; recording again replaces it, so a
    retried task is harmless)."""

    __tablename__ = "verdicts"
    __table_args__ = (
        CheckConstraint("verdict IN ('kept', 'casual', 'unusable')", name="verdict_value"),
    )

    clip_id: Mapped[str] = mapped_column(ForeignKey("clips.id"), primary_key=True)
    verdict: Mapped[str] = mapped_column(String(20), index=True)
    reasons: Mapped[dict[str, Any]]  # failure reason -> runs that showed it
    failures: Mapped[int] = mapped_column(Integer)
    runs: Mapped[int] = mapped_column(Integer)
    detail: Mapped[str] = mapped_column(Text)
    policy_version: Mapped[str] = mapped_column(String(100))  # the policy that was replayed
    decided_at: Mapped[datetime] = mapped_column(default=utcnow)

    clip: Mapped[Clip] = relationship(back_populates="verdict")


augmented_set_clips = Table(
    "augmented_set_clips",
    Base.metadata,
    Column("set_id", ForeignKey("augmented_sets.id"), primary_key=True),
    Column("clip_id", ForeignKey("clips.id"), primary_key=True),
)

model_version_clips = Table(
    "model_version_clips",
    Base.metadata,
    Column("version_id", ForeignKey("model_versions.id"), primary_key=True),
    Column("clip_id", ForeignKey("clips.id"), primary_key=True),
)


class AugmentedSet(Base):
    """The positives and negatives built from some kept clips, stored as one object."""

    __tablename__ = "augmented_sets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    object_sha256: Mapped[str] = mapped_column(String(SHA256_LEN))
    config: Mapped[dict[str, Any]]
    counts: Mapped[dict[str, Any]]  # e.g. {"positives": 40, "negatives": 120}
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class TrainingRun(Base):
    __tablename__ = "training_runs"
    __table_args__ = (
        CheckConstraint("status IN ('running', 'succeeded', 'failed')", name="status_value"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    model_name: Mapped[str] = mapped_column(String(100), index=True)
    method: Mapped[str] = mapped_column(String(50))
    status: Mapped[str] = mapped_column(String(20))
    parent_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    augmented_set_id: Mapped[int | None] = mapped_column(ForeignKey("augmented_sets.id"))
    # The version the run produced (set when it succeeds). The link lives here, not on the
    # version, so that the two tables do not reference each other in a cycle.
    output_version_id: Mapped[int | None] = mapped_column(
        ForeignKey("model_versions.id"), unique=True
    )
    config: Mapped[dict[str, Any]]
    metrics: Mapped[dict[str, Any]]
    error: Mapped[str] = mapped_column(Text, default="")
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]


class ModelVersion(Base):
    """A trained policy: ``version`` counts from 1 per ``model_name``."""

    __tablename__ = "model_versions"
    __table_args__ = (UniqueConstraint("model_name", "version", name="uq_model_versions_name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    model_name: Mapped[str] = mapped_column(String(100))
    version: Mapped[int] = mapped_column(Integer)
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    artifact_sha256: Mapped[str] = mapped_column(String(SHA256_LEN))
    config: Mapped[dict[str, Any]]
    metrics: Mapped[dict[str, Any]]
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Alias(Base):
    """A mutable name for one version of a model (``champion``: what the fleet runs;
    ``candidate``: what the gate is judging)."""

    __tablename__ = "aliases"

    model_name: Mapped[str] = mapped_column(String(100), primary_key=True)
    alias: Mapped[str] = mapped_column(String(50), primary_key=True)
    version_id: Mapped[int] = mapped_column(ForeignKey("model_versions.id"))
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)


class PromotionLog(Base):
    """Append-only: every alias move, with who and why (e.g. the gate's decision)."""

    __tablename__ = "promotion_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    model_name: Mapped[str] = mapped_column(String(100))
    alias: Mapped[str] = mapped_column(String(50))
    from_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    to_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    actor: Mapped[str] = mapped_column(String(100))
    reason: Mapped[str] = mapped_column(Text)
    decision: Mapped[dict[str, Any]]  # e.g. GateDecision.as_dict(); {} when none


class ApiToken(Base):
    """A REST token (shown once, stored as its sha256). A rotated token keeps its row until
    ``expires_at`` (the overlap); a revoked one has ``revoked_at`` and never works again."""

    __tablename__ = "api_tokens"
    __table_args__ = (CheckConstraint("role IN ('viewer', 'operator')", name="role_value"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), index=True)
    role: Mapped[str] = mapped_column(String(20))
    token_sha256: Mapped[str] = mapped_column(String(SHA256_LEN), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime | None] = mapped_column()
    revoked_at: Mapped[datetime | None] = mapped_column()
    last_used_at: Mapped[datetime | None] = mapped_column()


class AuditEntry(Base):
    """Append-only: who (a token's name, or ``cli``) did what (``token.create``,
    ``alias.set``, ...) to what, and the details."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(String(100))
    action: Mapped[str] = mapped_column(String(50))
    target: Mapped[str] = mapped_column(String(200))
    detail: Mapped[dict[str, Any]]


__all__ = [
    "ROLES",
    "RUN_STATUSES",
    "VERDICTS",
    "Alias",
    "ApiToken",
    "AuditEntry",
    "AugmentedSet",
    "Base",
    "Bus",
    "Clip",
    "ModelVersion",
    "PromotionLog",
    "TrainingRun",
    "Verdict",
    "augmented_set_clips",
    "model_version_clips",
    "utcnow",
]
