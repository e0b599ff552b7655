"""Property-based requests from the app's own OpenAPI document (in process, bounded
examples): whatever schemathesis sends, the answer is never a 5xx. Every other POST carries
a registered bus's real token, so that generated bodies reach the clip reader too.

(Driven through Hypothesis directly: schemathesis's ``from_fixture`` pytest glue does not
run under pytest 9 here, ``Function`` has no ``_nodeid``.)"""

from __future__ import annotations

import itertools

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from ingest_setup import make_api
from registry_setup import BACKENDS, database_url
from schemathesis.checks import not_a_server_error

EXAMPLES = {"sqlite": 25, "postgresql": 10}  # per operation (PostgreSQL: the same routes)


@pytest.mark.parametrize("backend", BACKENDS)
def test_no_server_errors(backend, postgres_db, tmp_path):
    api = make_api(database_url(backend, postgres_db, tmp_path), tmp_path, max_clip_bytes=65536)
    auth = {"X-Bus-Id": "bus-07", "Authorization": f"Bearer {api.token}"}
    turn = itertools.count()
    schema = schemathesis.openapi.from_asgi("/openapi.json", api.app)
    seen = []
    try:
        for result in schema.get_all_operations():
            operation = result.ok()
            seen.append(f"{operation.method.upper()} {operation.path}")

            @given(case=operation.as_strategy())
            @settings(
                max_examples=EXAMPLES[backend],
                deadline=None,
                derandomize=True,
                database=None,
                suppress_health_check=list(HealthCheck),
            )
            def check(case):
                headers = auth if case.method == "POST" and next(turn) % 2 == 0 else None
                response = case.call(headers=headers)
                assert response.status_code < 500, (case.method, case.path, response.text)
                case.validate_response(response, checks=[not_a_server_error])

            check()
    finally:
        api.client.close()
        api.registry.dispose()
    assert {"POST /clips", "GET /clips", "GET /clips/{clip_id}", "GET /readyz"} <= set(seen)
