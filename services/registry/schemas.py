"""What the registry's routes take and answer: versions with lineage, models with aliases,
promotions, buses, alias moves by an operator, the audit log, errors."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class ModelVersionOut(_Out):
    id: int
    model_name: str
    version: int
    parent_version: int | None
    parent_model_name: str | None
    training_run_id: int | None
    artifact_sha256: str
    config: dict[str, Any]
    metrics: dict[str, Any]
    description: str
    created_at: datetime
    clip_ids: list[str]
    aliases: list[str]


class ModelVersionDetail(ModelVersionOut):
    lineage: list[int]  # version numbers from this one back to the root (ancestors' ids)


class VersionPage(BaseModel):
    items: list[ModelVersionOut]
    total: int
    limit: int
    offset: int


class ModelOut(BaseModel):
    name: str
    aliases: dict[str, int]  # alias -> version


class PromotionOut(_Out):
    id: int
    at: datetime
    model_name: str
    alias: str
    from_version: int | None
    to_version: int | None
    actor: str
    reason: str
    decision: dict[str, Any]


class PromotionPage(BaseModel):
    items: list[PromotionOut]
    total: int
    limit: int
    offset: int


class AliasMoveIn(BaseModel):
    """``PUT /models/{name}/aliases/{alias}``: the version to point at and why (logged)."""

    model_config = ConfigDict(extra="forbid")
    version: int = Field(ge=1, le=2**31 - 1)
    reason: str = Field(min_length=1, max_length=500)


class RollBackIn(BaseModel):
    """``POST /models/{name}/aliases/{alias}/rollback``: why (logged)."""

    model_config = ConfigDict(extra="forbid")
    reason: str = Field(min_length=1, max_length=500)


class AliasMoveOut(BaseModel):
    """The alias after the request, and the promotion-log row it made (None: it pointed
    there already, nothing was logged)."""

    model_name: str
    alias: str
    version: int
    promotion: PromotionOut | None


class AuditOut(_Out):
    id: int
    at: datetime
    actor: str
    action: str
    target: str
    detail: dict[str, Any]


class AuditPage(BaseModel):
    items: list[AuditOut]
    total: int
    limit: int
    offset: int


class BusOut(_Out):
    id: str
    description: str
    disabled: bool
    created_at: datetime
    running_version: str | None
    last_seen_at: datetime | None


class ValidationIssue(BaseModel):
    """One entry of FastAPI's validation error list."""

    loc: list[str | int]
    msg: str
    type: str


class ValidationErrorOut(BaseModel):
    """A 422: ``detail`` is a sentence when the service refuses a value (ingest: ``invalid
    clip (...)``; an alias move: no such alias name), a list of ``ValidationIssue`` when a
    header, parameter or body is malformed (FastAPI's own)."""

    detail: str | list[ValidationIssue]


class ErrorOut(BaseModel):
    detail: str
