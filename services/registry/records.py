"""What the registry hands out: frozen plain records, never live ORM objects, so that a
caller (a route, a Celery task) cannot lazy-load or mutate rows outside a transaction."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Generic, TypeVar

T = TypeVar("T")


def aware(at: datetime | None) -> datetime | None:
    """SQLite hands back naive datetimes; everything stored is UTC."""
    if at is None or at.tzinfo is not None:
        return at
    return at.replace(tzinfo=UTC)


@dataclass(frozen=True)
class BusEntry:
    id: str
    description: str
    disabled: bool
    created_at: datetime
    running_version: str | None
    last_seen_at: datetime | None


@dataclass(frozen=True)
class ApiTokenEntry:
    """A REST token as listed (never its secret): ``role`` is ``viewer`` or ``operator``;
    ``expires_at`` None: no end; ``revoked_at`` set: stopped for good."""

    id: int
    name: str
    role: str
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None
    last_used_at: datetime | None

    def active_at(self, now: datetime) -> bool:
        return self.revoked_at is None and (self.expires_at is None or now < self.expires_at)


@dataclass(frozen=True)
class AuditRecord:
    """One audit log row: ``actor`` (a token's name, ``cli``) did ``action`` to ``target``."""

    id: int
    at: datetime
    actor: str
    action: str
    target: str
    detail: dict[str, Any]


@dataclass(frozen=True)
class VerdictEntry:
    verdict: str  # kept / casual / unusable
    reasons: dict[str, int]  # failure reason -> runs that showed it
    failures: int
    runs: int
    detail: str
    policy_version: str
    decided_at: datetime


@dataclass(frozen=True)
class ClipEntry:
    id: str
    sha256: str  # also the object-store key
    size_bytes: int
    bus_id: str
    received_at: datetime
    route: str
    network: str
    place: str
    scenario_kind: str
    scenario_id: str
    policy_version: str
    trigger_reason: str
    takeover_frame: int
    takeover_time_ns: int
    start_time_ns: int
    frames: int
    format_version: str
    software_version: str
    enqueued_at: datetime | None
    verdict: VerdictEntry | None

    @property
    def object_key(self) -> str:
        return self.sha256


@dataclass(frozen=True)
class NewClip:
    """The row ingest writes for a validated clip file (``sha256`` = its object key)."""

    id: str
    sha256: str
    size_bytes: int
    bus_id: str
    route: str
    network: str
    place: str
    scenario_kind: str
    scenario_id: str
    policy_version: str
    trigger_reason: str
    takeover_frame: int
    takeover_time_ns: int
    start_time_ns: int
    frames: int
    format_version: str
    software_version: str


@dataclass(frozen=True)
class AddClipResult:
    clip: ClipEntry
    created: bool  # False: the same bytes were stored before (a resend)


@dataclass(frozen=True)
class AugmentedSetEntry:
    id: int
    object_sha256: str
    clip_ids: tuple[str, ...]
    config: dict[str, Any]
    counts: dict[str, Any]
    created_at: datetime


@dataclass(frozen=True)
class TrainingRunEntry:
    id: int
    model_name: str
    method: str
    status: str
    parent_version_id: int | None
    augmented_set_id: int | None
    output_version_id: int | None
    config: dict[str, Any]
    metrics: dict[str, Any]
    error: str
    started_at: datetime
    finished_at: datetime | None


@dataclass(frozen=True)
class ModelVersionEntry:
    id: int
    model_name: str
    version: int
    parent_id: int | None
    parent_version: int | None  # the parent's version number (its model may differ)
    parent_model_name: str | None
    training_run_id: int | None
    artifact_sha256: str
    config: dict[str, Any]
    metrics: dict[str, Any]
    description: str
    created_at: datetime
    clip_ids: tuple[str, ...]
    aliases: tuple[str, ...]


@dataclass(frozen=True)
class AliasEntry:
    model_name: str
    alias: str
    version: int
    version_id: int
    updated_at: datetime


@dataclass(frozen=True)
class PromotionEntry:
    id: int
    at: datetime
    model_name: str
    alias: str
    from_version: int | None  # None: the alias did not exist before
    to_version: int | None  # None: the alias was removed
    actor: str
    reason: str
    decision: dict[str, Any]


@dataclass(frozen=True)
class Page(Generic[T]):
    items: tuple[T, ...]
    total: int
    limit: int
    offset: int
