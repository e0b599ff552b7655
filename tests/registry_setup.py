"""Databases for the registry and ingest tests: a fresh SQLite file per test, and the real
PostgreSQL server on this machine (``DTCCL_TEST_POSTGRES_URL``, default
``postgresql+psycopg://postgres@127.0.0.1:5432/postgres``) in one uniquely named database per
test session, created, migrated once, emptied between tests and dropped at the end. Nothing
else on the server is touched. PostgreSQL cases skip, saying why, only when nothing answers on
the server's port, and fail instead under ``CI=true`` (tests/ci_setup.py); a server that
answers and refuses (wrong credentials, say) is an error, never a skip."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

from ci_setup import tcp_answers, unavailable
from sqlalchemy import create_engine, make_url, text

from services.registry.migrate import upgrade_database

ADMIN_URL = os.environ.get(
    "DTCCL_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)
BACKENDS = ("sqlite", "postgresql")
TABLES = (
    "audit_log",
    "api_tokens",
    "promotion_log",
    "aliases",
    "model_version_clips",
    "training_runs",
    "model_versions",
    "augmented_set_clips",
    "augmented_sets",
    "verdicts",
    "clips",
    "buses",
)


@dataclass(frozen=True)
class PostgresDatabase:
    url: str | None  # None: no server; ``problem`` says why
    problem: str = ""


def postgres_database(admin_url: str = ADMIN_URL) -> Iterator[PostgresDatabase]:
    """A migrated scratch database (``url`` None when nothing answers on the server's port);
    dropped afterwards. Any other failure (refused login, no rights) raises."""
    server = make_url(admin_url)
    problem = tcp_answers(server.host or "127.0.0.1", server.port or 5432)
    if problem is not None:  # no server: the PostgreSQL cases skip (fail under CI=true)
        yield PostgresDatabase(None, problem)
        return
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    name = f"dtccl_test_{uuid.uuid4().hex[:12]}"
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    except BaseException:
        admin.dispose()
        raise
    url = server.set(database=name).render_as_string(hide_password=False)
    try:
        upgrade_database(url)
        yield PostgresDatabase(url)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def empty_postgres(url: str) -> None:
    """Remove every row (TRUNCATE skips the promotion log's row triggers, as it should: this
    is the test harness resetting, not an application delete)."""
    engine = create_engine(url)
    with engine.begin() as conn:
        conn.execute(text(f"TRUNCATE {', '.join(TABLES)} RESTART IDENTITY CASCADE"))
    engine.dispose()


def database_url(backend: str, pg: PostgresDatabase | None, tmp_path) -> str:
    """The URL of an empty, migrated database of ``backend`` for one test."""
    if backend == "sqlite":
        url = f"sqlite:///{tmp_path / 'registry.db'}"
        upgrade_database(url)
        return url
    if pg is None or pg.url is None:
        problem = pg.problem if pg is not None else "no server fixture"
        unavailable(f"PostgreSQL at {make_url(ADMIN_URL).render_as_string()}", problem)
    empty_postgres(pg.url)
    return pg.url


def new_clip(
    n: int = 0, *, bus_id: str = "bus-07", sha: str | None = None, clip_id: str | None = None
):
    """A registry row for a clip that exists only in the database (registry tests)."""
    from services.registry import NewClip

    return NewClip(
        id=clip_id or f"{bus_id}-{1_767_225_605_000_000_000 + n}",
        sha256=sha or f"{n:064x}",
        size_bytes=1000 + n,
        bus_id=bus_id,
        route="corridor-main",
        network="corridor",
        place="corridor-cut_in",
        scenario_kind="cut_in",
        scenario_id=f"scn-{n}",
        policy_version="base-0.1.0",
        trigger_reason="ttc",
        takeover_frame=50,
        takeover_time_ns=1_767_225_605_000_000_000 + n,
        start_time_ns=1_767_225_600_000_000_000 + n,
        frames=131,
        format_version="dtccl.clip/1",
        software_version="0.1.0",
    )


def add_versions(registry, n: int, *, model_name: str = "planner"):
    """``n`` chained versions of ``model_name`` (each the parent of the next)."""
    out, parent = [], None
    for i in range(n):
        v = registry.register_model_version(
            model_name=model_name,
            artifact_sha256=f"{i + 100:064x}",
            config={"lr": 1e-4},
            metrics={"score": 0.5 + i / 100},
            parent_id=parent,
        )
        out.append(v)
        parent = v.id
    return out
