"""What the registry's read-only routes answer: versions with lineage, models with aliases,
promotions, buses, errors."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict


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


class BusOut(_Out):
    id: str
    description: str
    disabled: bool
    created_at: datetime
    running_version: str | None
    last_seen_at: datetime | None


class ErrorOut(BaseModel):
    detail: str
