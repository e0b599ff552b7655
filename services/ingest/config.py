"""Ingest settings (env prefix ``DTCCL_``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from services.registry.config import RegistrySettings

DEFAULT_MAX_CLIP_BYTES = 64 << 20  # the clip reader's own default cap; a clip is ~0.5-2 MB


class IngestSettings(RegistrySettings):
    """``DTCCL_STORE_DIR`` (default ``<data_dir>/store``), ``DTCCL_MAX_CLIP_BYTES``,
    ``DTCCL_MIGRATE_ON_START`` (the embedded default builds its schema itself; the stack runs
    migrations in a pre-start step and sets it false). Plus ``DTCCL_DATA_DIR`` /
    ``DTCCL_DATABASE_URL`` from ``RegistrySettings``."""

    store_dir: Path | None = None
    max_clip_bytes: int = Field(default=DEFAULT_MAX_CLIP_BYTES, ge=1024, le=1 << 30)
    migrate_on_start: bool = True

    def resolved_store_dir(self) -> Path:
        return self.store_dir if self.store_dir is not None else self.data_dir / "store"
