"""Engines and sessions: the only place that knows SQLite from PostgreSQL."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker


def make_engine(url: str, **kwargs: Any) -> Engine:
    """An engine for ``url``. SQLite gets foreign keys on (off by default there), a busy
    timeout, so that two processes (ingest and a worker) wait for each other's write lock
    instead of failing at once, and real transactions: pysqlite on its own runs each SELECT
    outside any transaction, so a read-then-insert (is this clip stored?) could see a row
    appear halfway through. ``BEGIN IMMEDIATE`` takes the write lock up front, which also
    spares WAL's "snapshot is stale" failure when a reader later writes; SQLite serialises
    writers anyway, and PostgreSQL (the stack) keeps its own concurrency."""
    if url.startswith("sqlite"):
        kwargs.setdefault("connect_args", {"check_same_thread": False, "timeout": 30})
        engine = create_engine(url, **kwargs)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA journal_mode=WAL")
            cur.close()
            dbapi_conn.isolation_level = None  # SQLAlchemy's begin event emits BEGIN instead

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn: Any) -> None:
            conn.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(url, **kwargs)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    # expire_on_commit=False: repository functions return plain records built inside the
    # transaction, but this keeps any ORM object a caller holds readable after commit.
    return sessionmaker(engine, expire_on_commit=False)
