"""Registry operations: one method, one transaction.

``Registry`` wraps an engine; every public method opens a session, does its work in one
transaction and returns frozen records (``services.registry.records``). Errors are
``NotFoundError`` / ``ConflictError`` / ``AuthError`` (``services.registry.errors``) with a
message fit for an API's ``detail``; a failed operation leaves nothing half-written.

Dedupe rules for clips (docs/INGEST.md): the same bytes (sha256) again are a resend and give
back the stored row; the same clip id with other bytes is a conflict. The promotion log has
no update or delete method, and the database refuses both (migration triggers).
"""

from __future__ import annotations

from services.registry._common import CANDIDATE, CHAMPION, MAX_PAGE, PENDING, valid_bus_id
from services.registry.access_tokens import TokenOps
from services.registry.aliases import AliasOps
from services.registry.buses import BusOps
from services.registry.clips import ClipOps
from services.registry.lineage import LineageOps


class Registry(BusOps, ClipOps, LineageOps, AliasOps, TokenOps):
    """The registry over one database (``url`` or an ``Engine``): buses (``buses``), clips
    and verdicts (``clips``), augmented sets, training runs and versions (``lineage``),
    aliases and the promotion log (``aliases``), REST tokens and the audit log
    (``access_tokens``)."""


__all__ = ["CANDIDATE", "CHAMPION", "MAX_PAGE", "PENDING", "Registry", "valid_bus_id"]
