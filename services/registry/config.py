"""Registry settings: where the database is (``DTCCL_DATABASE_URL``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATA_DIR = Path(".dtccl")


class RegistrySettings(BaseSettings):
    """``database_url`` defaults to SQLite under ``data_dir`` (the embedded default); the stack
    sets ``DTCCL_DATABASE_URL=postgresql+psycopg://...``. There is no default password: a
    PostgreSQL URL always comes from the environment.

    The REST services' access (``services.registry.access``): ``DTCCL_READ_TOKEN_REQUIRED``
    (unset: reads need a viewer token unless the service binds to loopback; true / false:
    always / never), ``DTCCL_AUTH_MAX_FAILURES`` failed authentications per client within
    ``DTCCL_AUTH_WINDOW_S`` seconds, then 429 until the oldest is that old."""

    model_config = SettingsConfigDict(env_prefix="DTCCL_", extra="ignore")

    data_dir: Path = DEFAULT_DATA_DIR
    database_url: str | None = None
    read_token_required: bool | None = None
    auth_max_failures: int = Field(default=10, ge=1, le=10_000)
    auth_window_s: float = Field(default=60.0, gt=0, le=86_400)

    def open_reads(self) -> bool | None:
        """``Access.open_reads`` as configured (None: decided by the bind address)."""
        return None if self.read_token_required is None else not self.read_token_required

    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'registry.db').resolve()}"
