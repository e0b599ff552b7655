"""Registry fixtures: each test runs on SQLite and on the real PostgreSQL."""

from __future__ import annotations

import pytest
from registry_setup import BACKENDS, database_url, postgres_database


@pytest.fixture(scope="session")
def postgres_db():
    yield from postgres_database()


@pytest.fixture(params=BACKENDS)
def db_url(request, postgres_db, tmp_path):
    return database_url(request.param, postgres_db, tmp_path)


@pytest.fixture
def registry(db_url):
    from services.registry import Registry

    reg = Registry(db_url)
    yield reg
    reg.dispose()
