"""The pipeline's stages as plain functions of a ``Context`` and an id; the Celery tasks
(``services.pipeline.tasks``) only call them and send the next task.

Each stage is idempotent by its id, checked through registry rows: running it again finds
what the first run recorded and returns that (``StageResult.reused``). A bad input never
raises: it ends in a recorded outcome (an ``unusable`` verdict, a failed training run, a
rejected candidate). Only transient errors (the database, the broker, the disk) raise, and
the task retries them.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.exc import InterfaceError, OperationalError

# Errors worth retrying: the database or the broker is away or busy (SQLite "database is
# locked" is an OperationalError too), a connection timed out. Anything else is a property of
# the input (an IntegrityError included) and retrying would only repeat it.
TRANSIENT: tuple[type[BaseException], ...] = (
    OperationalError,
    InterfaceError,
    BrokerError,
    ConnectionError,
    TimeoutError,
)


@dataclass(frozen=True)
class StageResult:
    """``ok``: the stage produced its output; ``reason``: one line; ``reused``: found from a
    previous run of the same id; ``data``: ids for the next stage and figures."""

    ok: bool
    reason: str
    reused: bool = False
    data: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "reason": self.reason, "reused": self.reused, **self.data}


def is_held_out(clip_id: str, modulus: int) -> bool:
    """The gate's share of kept clips, never trained on: sha256(clip id) mod ``modulus`` == 0
    (deterministic, the same on every worker, no table needed)."""
    return int.from_bytes(hashlib.sha256(clip_id.encode()).digest(), "big") % modulus == 0


def jsonable(value: Any) -> Any:
    """``value`` with non-finite floats as None: PostgreSQL's JSON has no NaN."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


__all__ = ["TRANSIENT", "StageResult", "is_held_out", "jsonable"]
