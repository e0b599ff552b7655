"""Registry settings: where the database is (``DTCCL_DATABASE_URL``)."""

from __future__ import annotations

from pathlib import Path

from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATA_DIR = Path(".dtccl")


class RegistrySettings(BaseSettings):
    """``database_url`` defaults to SQLite under ``data_dir`` (the embedded default); the stack
    sets ``DTCCL_DATABASE_URL=postgresql+psycopg://...``. There is no default password: a
    PostgreSQL URL always comes from the environment."""

    model_config = SettingsConfigDict(env_prefix="DTCCL_", extra="ignore")

    data_dir: Path = DEFAULT_DATA_DIR
    database_url: str | None = None

    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'registry.db').resolve()}"
