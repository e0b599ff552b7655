"""Aliases (``champion``, ``candidate``) and the append-only promotion log."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from services.registry._common import (
    ALIAS_NAME,
    CANDIDATE,
    CHAMPION,
    RegistryBase,
    absent,
    check_page,
    check_text,
    version_entry,
    version_row,
)
from services.registry.access_tokens import audit_row
from services.registry.errors import NotFoundError
from services.registry.models import (
    Alias,
    ModelVersion,
    PromotionLog,
    utcnow,
)
from services.registry.records import (
    AliasEntry,
    ModelVersionEntry,
    Page,
    PromotionEntry,
    aware,
)


class AliasOps(RegistryBase):
    """Aliases and the promotion log."""

    def set_alias(
        self,
        model_name: str,
        alias: str,
        version: int,
        *,
        actor: str,
        reason: str,
        decision: Mapping[str, Any] | None = None,
    ) -> PromotionEntry | None:
        """Point ``alias`` at ``version`` and log the move; None (and no log row) when it
        points there already, so that a retried gate task logs once."""
        with self._tx() as s:
            return self._move_alias(s, model_name, alias, version, actor, reason, decision)

    def remove_alias(
        self, model_name: str, alias: str, *, actor: str, reason: str
    ) -> PromotionEntry | None:
        """Remove ``alias`` (logged); None when it did not exist."""
        with self._tx() as s:
            return self._move_alias(s, model_name, alias, None, actor, reason, None)

    def promote(
        self,
        model_name: str,
        version: int,
        *,
        actor: str,
        reason: str,
        decision: Mapping[str, Any] | None = None,
    ) -> tuple[PromotionEntry, ...]:
        """Make ``version`` the champion and, if it was the candidate, drop that alias: one
        transaction, one log row per alias moved."""
        with self._tx() as s:
            moves = [self._move_alias(s, model_name, CHAMPION, version, actor, reason, decision)]
            candidate = s.get(Alias, (model_name, CANDIDATE))
            if (
                candidate is not None
                and candidate.version_id == version_row(s, model_name, version).id
            ):
                moves.append(
                    self._move_alias(s, model_name, CANDIDATE, None, actor, reason, decision)
                )
            return tuple(m for m in moves if m is not None)

    def operator_set_alias(
        self, model_name: str, alias: str, version: int, *, operator: str, reason: str
    ) -> PromotionEntry | None:
        """``set_alias`` by a person over REST: the move (actor ``operator:<name>``) and its
        audit row in one transaction; None when the alias points there already."""
        with self._tx() as s:
            moved = self._move_alias(
                s, model_name, alias, version, f"operator:{operator}", reason, None
            )
            detail = {"version": version, "reason": reason, "moved": moved is not None}
            audit_row(s, operator, "alias.set", f"{model_name}/{alias}", detail)
            return moved

    def operator_roll_back(
        self, model_name: str, alias: str, *, operator: str, reason: str
    ) -> PromotionEntry:
        """Undo the alias's last move (back to the version it pointed at before), logged
        and audited in one transaction; ``NotFoundError`` if it has no earlier version."""
        with self._tx() as s:
            last = None
            if not absent(model_name, alias):
                last = s.scalars(
                    select(PromotionLog)
                    .where(PromotionLog.model_name == model_name, PromotionLog.alias == alias)
                    .order_by(PromotionLog.id.desc())
                    .limit(1)
                ).first()
            before = None
            if last is not None and last.from_version_id is not None:
                before = s.get(ModelVersion, last.from_version_id)
            if before is None:
                raise NotFoundError(
                    f"model {model_name!r} alias {alias!r}: nothing to roll back to"
                )
            moved = self._move_alias(
                s, model_name, alias, before.version, f"operator:{operator}", reason, None
            )
            assert moved is not None  # the last move went away from ``before``
            detail = {"from": moved.from_version, "to": moved.to_version, "reason": reason}
            audit_row(s, operator, "alias.rollback", f"{model_name}/{alias}", detail)
            return moved

    def _move_alias(
        self,
        s: Session,
        model_name: str,
        alias: str,
        version: int | None,
        actor: str,
        reason: str,
        decision: Mapping[str, Any] | None,
    ) -> PromotionEntry | None:
        if not ALIAS_NAME.fullmatch(alias):
            raise ValueError(f"alias {alias!r}: use lowercase letters, digits, '_', '-'")
        check_text(actor=actor, reason=reason)
        if absent(model_name):
            raise NotFoundError(f"no model {model_name!r}")
        target = version_row(s, model_name, version) if version is not None else None
        row = s.get(Alias, (model_name, alias))
        before = s.get(ModelVersion, row.version_id) if row is not None else None
        if (before.id if before else None) == (target.id if target else None):
            return None
        if target is None:
            assert row is not None
            s.delete(row)
        elif row is None:
            s.add(Alias(model_name=model_name, alias=alias, version_id=target.id))
        else:
            row.version_id, row.updated_at = target.id, utcnow()
        log = PromotionLog(
            model_name=model_name,
            alias=alias,
            from_version_id=before.id if before else None,
            to_version_id=target.id if target else None,
            actor=actor,
            reason=reason,
            decision=dict(decision or {}),
        )
        s.add(log)
        s.flush()
        return self._promotion(s, log)

    @staticmethod
    def _promotion(s: Session, row: PromotionLog) -> PromotionEntry:
        def number(version_id: int | None) -> int | None:
            v = s.get(ModelVersion, version_id) if version_id is not None else None
            return v.version if v is not None else None

        return PromotionEntry(
            id=row.id,
            at=aware(row.at),  # type: ignore[arg-type]
            model_name=row.model_name,
            alias=row.alias,
            from_version=number(row.from_version_id),
            to_version=number(row.to_version_id),
            actor=row.actor,
            reason=row.reason,
            decision=dict(row.decision),
        )

    def get_alias(self, model_name: str, alias: str) -> ModelVersionEntry:
        with self._tx() as s:
            row = None if absent(model_name, alias) else s.get(Alias, (model_name, alias))
            if row is None:
                raise NotFoundError(f"model {model_name!r} has no alias {alias!r}")
            version = s.get(ModelVersion, row.version_id)
            assert version is not None
            return version_entry(s, version)

    def list_aliases(self, model_name: str | None = None) -> tuple[AliasEntry, ...]:
        if absent(model_name):
            return ()
        query = select(Alias, ModelVersion.version).join(
            ModelVersion, ModelVersion.id == Alias.version_id
        )
        if model_name is not None:
            query = query.where(Alias.model_name == model_name)
        with self._tx() as s:
            return tuple(
                AliasEntry(
                    model_name=a.model_name,
                    alias=a.alias,
                    version=v,
                    version_id=a.version_id,
                    updated_at=aware(a.updated_at),  # type: ignore[arg-type]
                )
                for a, v in s.execute(query.order_by(Alias.model_name, Alias.alias))
            )

    def promotions(
        self, *, model_name: str | None = None, limit: int = 50, offset: int = 0
    ) -> Page[PromotionEntry]:
        """The promotion log, newest first."""
        check_page(limit, offset)
        if absent(model_name):
            return Page((), 0, limit, offset)
        query = select(PromotionLog)
        if model_name is not None:
            query = query.where(PromotionLog.model_name == model_name)
        with self._tx() as s:
            total = s.scalar(select(func.count()).select_from(query.subquery())) or 0
            rows = s.scalars(query.order_by(PromotionLog.id.desc()).limit(limit).offset(offset))
            return Page(tuple(self._promotion(s, r) for r in rows.all()), total, limit, offset)
