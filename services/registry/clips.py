"""Clips (deduped by sha256 and clip id) and their replay verdicts."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict
from datetime import datetime
from typing import TYPE_CHECKING

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from services.registry.errors import ConflictError, NotFoundError
from services.registry.models import (
    VERDICTS,
    AugmentedSet,
    Clip,
    ModelVersion,
    Verdict,
    utcnow,
)
from services.registry.records import (
    AddClipResult,
    ClipEntry,
    NewClip,
    Page,
    VerdictEntry,
)

if TYPE_CHECKING:
    from services.augment.replay_filter import ReplayVerdict

from services.registry._common import (
    PENDING,
    RegistryBase,
    absent,
    check_page,
    check_text,
    clip_entry,
    get_bus_row,
    verdict_entry,
)


class ClipOps(RegistryBase):
    """Clips and verdicts."""

    def find_clip_by_sha256(self, sha256: str) -> ClipEntry | None:
        if absent(sha256):
            return None
        with self._tx() as s:
            row = s.scalar(select(Clip).where(Clip.sha256 == sha256))
            return None if row is None else clip_entry(row)

    def add_clip(self, new: NewClip) -> AddClipResult:
        """Insert ``new`` unless the same bytes are stored already (then return that row,
        ``created=False``). ``ConflictError`` when its clip id is stored with other bytes;
        ``NotFoundError`` for an unknown bus. Safe under concurrent resends: a lost insert
        race is resolved by reading the winner's row."""
        check_text(**{k: v for k, v in asdict(new).items() if isinstance(v, str)})
        for _ in range(2):
            try:
                with self._tx() as s:
                    found = self._existing_clip(s, new)
                    if found is not None:
                        return AddClipResult(clip_entry(found), created=False)
                    get_bus_row(s, new.bus_id)
                    row = Clip(**asdict(new), received_at=utcnow())
                    s.add(row)
                    s.flush()
                    return AddClipResult(clip_entry(row), created=True)
            except IntegrityError:
                continue  # someone inserted the same clip meanwhile: look again
        raise ConflictError(f"clip {new.id!r} could not be stored (concurrent writers)")

    @staticmethod
    def _existing_clip(s: Session, new: NewClip) -> Clip | None:
        same_bytes = s.scalar(select(Clip).where(Clip.sha256 == new.sha256))
        if same_bytes is not None:
            return same_bytes
        same_id = s.get(Clip, new.id)
        if same_id is not None:
            if same_id.sha256 == new.sha256:
                # The same bytes after all: a concurrent writer committed them between the two
                # reads (PostgreSQL's READ COMMITTED gives each statement a fresh snapshot).
                return same_id
            raise ConflictError(
                f"clip id {new.id!r} is stored already with other content (sha256 "
                f"{same_id.sha256[:12]}..., this one {new.sha256[:12]}...)"
            )
        return None

    def get_clip(self, clip_id: str) -> ClipEntry:
        with self._tx() as s:
            row = None if absent(clip_id) else s.get(Clip, clip_id)
            if row is None:
                raise NotFoundError(f"no clip {clip_id!r}")
            return clip_entry(row)

    def list_clips(
        self,
        *,
        bus_id: str | None = None,
        verdict: str | None = None,
        route: str | None = None,
        limit: int = 50,
        offset: int = 0,
    ) -> Page[ClipEntry]:
        """Newest first. ``verdict``: ``kept`` / ``casual`` / ``unusable``, or ``pending``
        for clips without one yet."""
        check_page(limit, offset)
        if verdict is not None and verdict not in (*VERDICTS, PENDING):
            raise ValueError(f"verdict must be one of {', '.join((*VERDICTS, PENDING))}")
        if absent(bus_id, route):
            return Page((), 0, limit, offset)
        query = select(Clip)
        if bus_id is not None:
            query = query.where(Clip.bus_id == bus_id)
        if route is not None:
            query = query.where(Clip.route == route)
        if verdict == PENDING:
            query = query.where(~Clip.verdict.has())
        elif verdict is not None:
            query = query.where(Clip.verdict.has(Verdict.verdict == verdict))
        with self._tx() as s:
            total = s.scalar(select(func.count()).select_from(query.subquery())) or 0
            rows = s.scalars(
                query.order_by(Clip.received_at.desc(), Clip.id).limit(limit).offset(offset)
            )
            return Page(tuple(clip_entry(r) for r in rows.unique()), total, limit, offset)

    def mark_enqueued(self, clip_id: str, *, at: datetime | None = None) -> None:
        with self._tx() as s:
            row = None if absent(clip_id) else s.get(Clip, clip_id)
            if row is None:
                raise NotFoundError(f"no clip {clip_id!r}")
            row.enqueued_at = at or utcnow()

    def clips_to_enqueue(self, *, limit: int = 100) -> tuple[ClipEntry, ...]:
        """Clips stored but never handed to the pipeline (an enqueue that failed)."""
        check_page(limit, 0)
        with self._tx() as s:
            rows = s.scalars(
                select(Clip)
                .where(Clip.enqueued_at.is_(None))
                .order_by(Clip.received_at)
                .limit(limit)
            )
            return tuple(clip_entry(r) for r in rows.unique())

    def referenced_object_keys(self) -> frozenset[str]:
        """Every object-store key a row points at: clips, augmented sets, model artifacts."""
        with self._tx() as s:
            keys = set(s.scalars(select(Clip.sha256)))
            keys.update(s.scalars(select(AugmentedSet.object_sha256)))
            keys.update(s.scalars(select(ModelVersion.artifact_sha256)))
            return frozenset(keys)

    def record_verdict(
        self,
        *,
        clip_id: str,
        verdict: str,
        reasons: Mapping[str, int],
        failures: int,
        runs: int,
        detail: str,
        policy_version: str,
    ) -> VerdictEntry:
        """Store (or replace: a retried task is harmless) the replay verdict of a clip."""
        if verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {', '.join(VERDICTS)}, got {verdict!r}")
        check_text(detail=detail, policy_version=policy_version, reasons="".join(reasons))
        with self._tx() as s:
            if absent(clip_id) or s.get(Clip, clip_id) is None:
                raise NotFoundError(f"no clip {clip_id!r}")
            row = s.get(Verdict, clip_id)
            if row is None:
                row = Verdict(clip_id=clip_id)
                s.add(row)
            row.verdict, row.failures, row.runs = verdict, failures, runs
            row.reasons = {str(k): int(v) for k, v in reasons.items()}
            row.detail, row.policy_version, row.decided_at = detail, policy_version, utcnow()
            s.flush()
            entry = verdict_entry(row)
            assert entry is not None
            return entry

    def record_replay_verdict(self, v: ReplayVerdict, *, policy_version: str) -> VerdictEntry:
        """``record_verdict`` from the replay filter's ``ReplayVerdict``."""
        return self.record_verdict(
            clip_id=v.clip_id,
            verdict=v.verdict,
            reasons=dict(v.reasons),
            failures=v.failures,
            runs=v.runs,
            detail=v.detail,
            policy_version=policy_version,
        )
