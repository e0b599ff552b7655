"""Run the registry's Alembic migrations from code (``upgrade_database(url)``): the schema
is what the migrations build, never ``metadata.create_all``."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError

from services.registry.db import make_engine

MIGRATIONS = Path(__file__).with_name("migrations")


def alembic_config(url: str | None = None) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    if url is not None:
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))  # configparser escape
    return cfg


def upgrade_database(url_or_engine: str | Engine, revision: str = "head") -> None:
    """Bring the database at ``url_or_engine`` up to ``revision`` (idempotent)."""
    _run(command.upgrade, url_or_engine, revision)


def downgrade_database(url_or_engine: str | Engine, revision: str) -> None:
    """Take the database down to ``revision`` (``"base"``: no tables)."""
    _run(command.downgrade, url_or_engine, revision)


def _run(step: Callable[[Config, str], None], url_or_engine: str | Engine, revision: str) -> None:
    engine = make_engine(url_or_engine) if isinstance(url_or_engine, str) else url_or_engine
    cfg = alembic_config()
    try:
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            step(cfg, revision)
    finally:
        if isinstance(url_or_engine, str):
            engine.dispose()


def wait_for_database(
    url: str,
    timeout_s: float,
    *,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Return once a connection to ``url`` opens; retry (0.5 s, doubling to 5 s) until
    ``timeout_s`` has passed, then raise the last ``OperationalError``. A container started
    beside its database (no healthcheck to wait on: Podman without systemd runs none) calls
    this before migrating, instead of failing on the first refused connection."""
    engine = make_engine(url)
    deadline = clock() + timeout_s
    delay = 0.5
    try:
        while True:
            try:
                with engine.connect():
                    return
            except OperationalError:
                if clock() + delay > deadline:
                    raise
                sleep(delay)
                delay = min(delay * 2, 5.0)
    finally:
        engine.dispose()


def head_revision() -> str | None:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()
