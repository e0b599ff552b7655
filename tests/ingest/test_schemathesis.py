"""schemathesis on the ingest app (``schemathesis_setup.check_app``): no 5xx, every answer
conforms to the document. Every other POST carries a registered bus's real token, so that
generated bodies reach the clip reader too."""

from __future__ import annotations

import itertools

import pytest
from ingest_setup import make_api
from registry_setup import BACKENDS, database_url
from schemathesis_setup import check_app

EXAMPLES = {"sqlite": 25, "postgresql": 10}  # per operation (PostgreSQL: the same routes)


@pytest.mark.parametrize("backend", BACKENDS)
def test_no_server_errors_and_answers_conform(backend, postgres_db, tmp_path):
    from services.registry.access import FailureThrottle

    api = make_api(database_url(backend, postgres_db, tmp_path), tmp_path, max_clip_bytes=65536)
    # generated requests fail authentication by the hundred: keep them reaching the routes
    api.app.state.services.throttle = FailureThrottle(max_failures=10**6)
    auth = {"X-Bus-Id": "bus-07", "Authorization": f"Bearer {api.token}"}
    turn = itertools.count()

    def headers(case):
        return auth if case.method == "POST" and next(turn) % 2 == 0 else None

    try:
        seen = check_app(api.app, EXAMPLES[backend], headers)
    finally:
        api.client.close()
        api.registry.dispose()
    assert {"POST /clips", "GET /clips", "GET /clips/{clip_id}", "GET /readyz"} <= set(seen)
