"""The schema comes from the migrations, and the migrations build exactly the models."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from services.registry.migrate import (
    current_revision,
    downgrade_database,
    head_revision,
    upgrade_database,
)
from services.registry.models import Base


def test_models_and_migrations_agree(db_url):
    engine = create_engine(db_url)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    engine.dispose()
    assert diff == []


def test_upgrade_is_idempotent_and_at_head(db_url):
    upgrade_database(db_url)  # the fixture migrated once already
    engine = create_engine(db_url)
    assert current_revision(engine) == head_revision() == "0002"
    tables = set(inspect(engine).get_table_names())
    engine.dispose()
    assert set(Base.metadata.tables) <= tables


def test_downgrade_and_upgrade_again(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.db'}"
    upgrade_database(url)
    downgrade_database(url, "base")
    engine = create_engine(url)
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    upgrade_database(url)
    assert current_revision(engine) == "0002"
    engine.dispose()


def test_a_database_at_0001_keeps_its_rows_through_0002(tmp_path):
    from sqlalchemy import text

    from services.registry.repository import Registry

    url = f"sqlite:///{tmp_path / 'old.db'}"
    upgrade_database(url, "0001")
    engine = create_engine(url)
    assert "api_tokens" not in inspect(engine).get_table_names()
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO buses (id, token_sha256, description, disabled, "
                          "created_at) VALUES ('bus-07', :h, '', false, '2026-12-01')"),
                     {"h": "0" * 64})  # fmt: skip
    upgrade_database(url)
    assert current_revision(engine) == "0002"
    engine.dispose()
    registry = Registry(url)
    try:
        assert [b.id for b in registry.list_buses()] == ["bus-07"]
        assert registry.list_api_tokens() == ()
    finally:
        registry.dispose()


def test_settings_default_to_sqlite_under_the_data_dir(tmp_path, monkeypatch):
    from services.registry import RegistrySettings

    monkeypatch.delenv("DTCCL_DATABASE_URL", raising=False)
    monkeypatch.setenv("DTCCL_DATA_DIR", str(tmp_path))
    url = RegistrySettings().resolved_database_url()
    assert url == f"sqlite:///{tmp_path.resolve() / 'registry.db'}"
    monkeypatch.setenv("DTCCL_DATABASE_URL", "postgresql+psycopg://u@h/db")
    assert RegistrySettings().resolved_database_url() == "postgresql+psycopg://u@h/db"


@pytest.mark.parametrize(
    "statement", ["UPDATE promotion_log SET actor = 'x'", "DELETE FROM promotion_log"]
)
def test_promotion_log_refuses_update_and_delete(registry, statement):
    from registry_setup import add_versions
    from sqlalchemy import text

    add_versions(registry, 1)
    registry.set_alias("planner", "champion", 1, actor="test", reason="first")
    with pytest.raises(Exception, match="append-only"), registry.engine.begin() as conn:
        conn.execute(text(statement))
    assert registry.promotions().total == 1


@pytest.mark.parametrize("statement", ["UPDATE audit_log SET actor = 'x'", "DELETE FROM audit_log"])
def test_the_audit_log_refuses_update_and_delete(registry, statement):
    from sqlalchemy import text

    registry.create_api_token("alice", "viewer", actor="test")
    with pytest.raises(Exception, match="append-only"), registry.engine.begin() as conn:
        conn.execute(text(statement))
    assert [e.action for e in registry.audit_log().items] == ["token.create"]
