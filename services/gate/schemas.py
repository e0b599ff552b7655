"""What the gate web app answers in JSON: a bus of ``/fleet`` and a version of
``/fleet/versions``."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict


class BusViewOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    description: str
    disabled: bool
    running_version: str | None
    last_seen_at: datetime | None
    online: bool | None  # None: this app has no Zenoh link
    km: float | None
    takeovers: int | None
    events: int | None  # clips the bus recorded (sent or still in its spool)
    clips_acked: int | None  # ... of which ingest acknowledged (stored)
    clips_dropped: int | None  # ... that its full spool had to drop
    spool_depth: int | None
    route: str | None
    # The bus's update channel (``BusStatus.updates``): fresh, stale (no valid signed
    # "latest" within its lifetime: frozen or cut off) or unknown (never had one).
    updates: str | None


class VersionTallyOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    version: str
    buses: int
    km: float
    takeovers: int  # every cruise -> off
    events: int  # the paper's disengagements (one clip each)
    per_100km: float | None
