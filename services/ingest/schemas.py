"""The REST API's public shapes (pydantic), built from the registry's frozen records."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class VerdictOut(_Out):
    verdict: Literal["kept", "casual", "unusable"]
    reasons: dict[str, int]
    failures: int
    runs: int
    detail: str
    policy_version: str
    decided_at: datetime


class ClipOut(_Out):
    id: str
    sha256: str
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
    verdict: VerdictOut | None


class IntakeOut(BaseModel):
    status: Literal["stored", "duplicate"]
    clip: ClipOut


class ClipPage(BaseModel):
    items: list[ClipOut]
    total: int
    limit: int
    offset: int


class ErrorOut(BaseModel):
    detail: str


class HealthOut(BaseModel):
    status: Literal["ok"]


class ReadyOut(BaseModel):
    status: Literal["ready", "not ready"]
    checks: dict[str, str]
