"""Ingest settings (env prefix ``DTCCL_``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from dtccl.clips.reader import MAX_INFLATE_BYTES
from services.ingest.limits import DEFAULT_INTAKE_SLOTS
from services.registry.config import RegistrySettings

DEFAULT_MAX_CLIP_BYTES = 64 << 20  # the clip reader's own default cap; a clip is ~0.5-2 MB


class IngestSettings(RegistrySettings):
    """``DTCCL_STORE_DIR`` (default ``<data_dir>/store``), ``DTCCL_MAX_CLIP_BYTES``,
    ``DTCCL_MIGRATE_ON_START`` (the embedded default builds its schema itself; the stack runs
    migrations in a pre-start step and sets it false), ``DTCCL_MAX_INFLATE_BYTES`` (the
    absolute bound of a clip's decompression budget), ``DTCCL_INTAKE_SLOTS`` (clips taken in
    at once per process, REST and bridge together), ``DTCCL_RETRY_AFTER_S`` (what a 503 asks
    a bus to wait), ``DTCCL_BODY_TIMEOUT_S`` (a clip's body must arrive within it: 408).
    Plus ``DTCCL_DATA_DIR`` / ``DTCCL_DATABASE_URL`` and the access settings
    (``DTCCL_READ_TOKEN_REQUIRED``, ``DTCCL_AUTH_*``) from ``RegistrySettings``."""

    store_dir: Path | None = None
    max_clip_bytes: int = Field(default=DEFAULT_MAX_CLIP_BYTES, ge=1024, le=1 << 30)
    max_inflate_bytes: int = Field(default=MAX_INFLATE_BYTES, ge=1 << 20, le=1 << 30)
    intake_slots: int = Field(default=DEFAULT_INTAKE_SLOTS, ge=1, le=64)
    retry_after_s: int = Field(default=5, ge=1, le=3600)
    body_timeout_s: float = Field(default=60.0, gt=0, le=3600)
    migrate_on_start: bool = True

    def resolved_store_dir(self) -> Path:
        return self.store_dir if self.store_dir is not None else self.data_dir / "store"
