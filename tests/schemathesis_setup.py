"""Property-based requests from an app's own OpenAPI document (in process, bounded
examples, positive and negative cases): ``check_app`` asserts that no answer is a 5xx and
that every answer conforms to the document (status code, content type, headers, body).

(Driven through Hypothesis directly: schemathesis's ``from_fixture`` pytest glue does not
run under pytest 9 here, ``Function`` has no ``_nodeid``.)"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from schemathesis.generation import GenerationMode

# Issue 18: no 5xx, and every answer is what the document says: the 422's detail was
# documented as a string but is a list.
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]


def check_app(
    app: Any, examples: int, headers: Callable[[Any], dict[str, str] | None] = lambda case: None
) -> list[str]:
    """Run every operation of ``app`` for ``examples`` examples; ``headers(case)`` adds
    headers to a case (e.g. a real token). Returns the operations seen, as ``"GET /path"``."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    seen = []
    for result in schema.get_all_operations():
        operation = result.ok()
        seen.append(f"{operation.method.upper()} {operation.path}")
        # both modes: negative cases (bad parameters, missing headers) are what get
        # FastAPI's own 422s
        cases = operation.as_strategy() | operation.as_strategy(GenerationMode.NEGATIVE)

        @given(case=cases)
        @settings(
            max_examples=examples,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def check(case: Any) -> None:
            response = case.call(headers=headers(case))
            assert response.status_code < 500, (case.method, case.path, response.text)
            case.validate_response(response, checks=CHECKS)

        check()
    return seen
