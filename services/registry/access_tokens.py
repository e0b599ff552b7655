"""REST tokens of people and tools, and the audit log of what they did.

A token has a ``name`` (who holds it: ``alice``, ``grafana``) and a ``role``: ``viewer``
reads, ``operator`` also moves aliases (promote, roll back). Like a bus's token it is 32
random bytes shown once and stored as its sha256 (``services.registry.tokens``).

- **Rotation** issues a new secret under the same name and role; the old one keeps working
  for ``overlap_s`` seconds (0: it stops at once), so a tool can be switched over without a
  gap. **Revocation** stops every token of a name for good.
- **Expiry**: ``expires_in_s`` gives a token an end.
- Every create, rotate and revoke, and every operator action over REST, appends an
  ``audit_log`` row (append-only in the database, like the promotion log).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from services.registry._common import RegistryBase, absent, check_page, check_text
from services.registry.errors import AuthError, NotFoundError
from services.registry.models import ROLES, ApiToken, AuditEntry, utcnow
from services.registry.records import ApiTokenEntry, AuditRecord, Page, aware
from services.registry.tokens import hash_token, new_token

TOKEN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._@-]{0,99}")
MAX_EXPIRY_S = 10 * 365 * 86400.0


def role_allows(role: str, needed: str) -> bool:
    """Whether a token of ``role`` may do what ``needed`` may (operator ⊇ viewer)."""
    return ROLES.index(role) >= ROLES.index(needed)


def _check_role(role: str) -> None:
    if role not in ROLES:
        raise ValueError(f"role {role!r}: use one of {', '.join(ROLES)}")


def _check_name(name: str) -> None:
    if not TOKEN_NAME.fullmatch(name):
        raise ValueError(
            f"token name {name!r}: use letters, digits, '.', '_', '@', '-' (max 100, "
            "starting with a letter or digit)"
        )


def _check_seconds(what: str, seconds: float | None) -> None:
    if seconds is not None and not 0 <= seconds <= MAX_EXPIRY_S:
        raise ValueError(f"{what} must be between 0 and {MAX_EXPIRY_S:.0f} s, got {seconds}")


def _entry(row: ApiToken) -> ApiTokenEntry:
    return ApiTokenEntry(
        id=row.id,
        name=row.name,
        role=row.role,
        created_at=aware(row.created_at),  # type: ignore[arg-type]
        expires_at=aware(row.expires_at),
        revoked_at=aware(row.revoked_at),
        last_used_at=aware(row.last_used_at),
    )


def audit_row(s: Session, actor: str, action: str, target: str, detail: Mapping[str, Any]) -> None:
    """Append one audit row inside the caller's transaction (it commits with the action)."""
    check_text(actor=actor, target=target)
    s.add(AuditEntry(actor=actor, action=action, target=target, detail=dict(detail)))


def _live(s: Session, name: str, now: datetime) -> list[ApiToken]:
    """The rows of ``name`` that still work at ``now`` (``ApiTokenEntry.active_at``); none
    for a name that cannot be stored (a NUL: PostgreSQL would refuse the query)."""
    if absent(name):
        return []
    rows = s.scalars(
        select(ApiToken).where(ApiToken.name == name, ApiToken.revoked_at.is_(None))
    ).all()
    return [r for r in rows if _entry(r).active_at(now)]


class TokenOps(RegistryBase):
    """REST tokens and the audit log."""

    def create_api_token(
        self, name: str, role: str, *, actor: str, expires_in_s: float | None = None
    ) -> tuple[ApiTokenEntry, str]:
        """A new token for ``name``; returns it and its secret (shown once). A name may hold
        one live token: a second ``create`` is a ``ValueError`` (rotate it instead)."""
        _check_name(name)
        _check_role(role)
        _check_seconds("expires_in_s", expires_in_s)
        secret = new_token()
        now = utcnow()
        with self._tx() as s:
            if _live(s, name, now):
                raise ValueError(f"token {name!r} exists already: rotate or revoke it")
            expires = now + timedelta(seconds=expires_in_s) if expires_in_s is not None else None
            row = ApiToken(
                name=name, role=role, token_sha256=hash_token(secret), created_at=now,
                expires_at=expires,
            )  # fmt: skip
            s.add(row)
            audit_row(s, actor, "token.create", name, {"role": role, "expires_at": _iso(expires)})
            s.flush()
            return _entry(row), secret

    def rotate_api_token(
        self, name: str, *, actor: str, overlap_s: float = 0.0
    ) -> tuple[ApiTokenEntry, str]:
        """A new secret for ``name`` (same role and end); the old secret works ``overlap_s``
        more seconds (0: it stops now). ``NotFoundError`` if ``name`` has no live token."""
        _check_seconds("overlap_s", overlap_s)
        secret = new_token()
        now = utcnow()
        with self._tx() as s:
            old = _live(s, name, now)
            if not old:
                raise NotFoundError(f"no live token named {name!r}")
            current = max(old, key=lambda r: r.created_at)
            stop = now + timedelta(seconds=overlap_s)
            for row in old:
                if row.expires_at is None or aware(row.expires_at) > stop:  # type: ignore[operator]
                    row.expires_at = stop
            row = ApiToken(
                name=name, role=current.role, token_sha256=hash_token(secret), created_at=now,
                expires_at=None,
            )  # fmt: skip
            s.add(row)
            audit_row(s, actor, "token.rotate", name, {"old_until": _iso(stop)})
            s.flush()
            return _entry(row), secret

    def revoke_api_token(self, name: str, *, actor: str) -> int:
        """Stop every token of ``name`` for good; how many were live
        (``NotFoundError`` if none was)."""
        now = utcnow()
        with self._tx() as s:
            rows = _live(s, name, now)
            if not rows:
                raise NotFoundError(f"no live token named {name!r}")
            for row in rows:
                row.revoked_at = now
            audit_row(s, actor, "token.revoke", name, {"tokens": len(rows)})
            return len(rows)

    def list_api_tokens(self) -> tuple[ApiTokenEntry, ...]:
        """Every token row (live, rotated, revoked), by name then age."""
        with self._tx() as s:
            rows = s.scalars(select(ApiToken).order_by(ApiToken.name, ApiToken.id))
            return tuple(_entry(r) for r in rows)

    def authenticate_api_token(self, secret: str) -> ApiTokenEntry:
        """The live token whose secret this is (its ``last_used_at`` updated); ``AuthError``
        otherwise. The lookup is by the secret's hash: no secret is compared char by char."""
        if absent(secret) or not secret:
            raise AuthError("unknown token")
        now = utcnow()
        with self._tx() as s:
            row = s.scalars(
                select(ApiToken).where(ApiToken.token_sha256 == hash_token(secret))
            ).first()
            if row is None:
                raise AuthError("unknown token")
            entry = _entry(row)
            if not entry.active_at(now):
                raise AuthError(
                    f"token {row.name!r} is {'revoked' if row.revoked_at else 'expired'}"
                )
            row.last_used_at = now
            return _entry(row)

    def audit_log(self, *, limit: int = 50, offset: int = 0) -> Page[AuditRecord]:
        """The audit log, newest first."""
        check_page(limit, offset)
        with self._tx() as s:
            total = s.scalar(select(func.count()).select_from(AuditEntry)) or 0
            rows = s.scalars(
                select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit).offset(offset)
            )
            items = tuple(
                AuditRecord(r.id, aware(r.at), r.actor, r.action, r.target, dict(r.detail))  # type: ignore[arg-type]
                for r in rows
            )
        return Page(items=items, total=total, limit=limit, offset=offset)


def _iso(at: datetime | None) -> str | None:
    return at.isoformat() if at is not None else None


__all__ = ["MAX_EXPIRY_S", "TOKEN_NAME", "TokenOps", "audit_row", "role_allows"]
