"""Missing services skip here and fail under CI=true; a server that refuses is an error."""

from __future__ import annotations

import socket

import pytest
from ci_setup import strict, tcp_answers, unavailable
from registry_setup import ADMIN_URL, database_url, postgres_database
from sqlalchemy import make_url
from sqlalchemy.exc import OperationalError


def _closed_port() -> int:
    """A port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("value", "want"),
    [("true", True), ("TRUE", True), ("1", True), ("yes", True), ("", False), ("false", False)],
)
def test_ci_true_is_read_from_the_environment(monkeypatch, value, want) -> None:
    monkeypatch.setenv("CI", value)
    assert strict() is want
    monkeypatch.delenv("CI")
    assert strict() is False


def test_a_missing_service_skips_here_and_fails_under_ci(monkeypatch) -> None:
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="Redis is missing: gone"):
        unavailable("Redis", "gone")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="Redis is required under CI=true"):
        unavailable("Redis", "gone")


def test_tcp_answers_tells_a_listening_port_from_a_closed_one() -> None:
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        assert tcp_answers("127.0.0.1", server.getsockname()[1]) is None
    port = _closed_port()
    assert f"nothing answers on 127.0.0.1:{port}" in (tcp_answers("127.0.0.1", port) or "")


def test_no_postgres_on_the_port_is_missing_and_fails_under_ci(monkeypatch, tmp_path) -> None:
    url = make_url(ADMIN_URL).set(port=_closed_port()).render_as_string(hide_password=False)
    (pg,) = list(postgres_database(url))
    assert pg.url is None and "nothing answers" in pg.problem
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match=r"PostgreSQL at .* is required under CI"):
        database_url("postgresql", pg, tmp_path)


def test_wrong_postgres_credentials_are_an_error_not_a_skip() -> None:
    server = make_url(ADMIN_URL)
    problem = tcp_answers(server.host or "127.0.0.1", server.port or 5432)
    if problem is not None:
        unavailable("PostgreSQL", problem)
    wrong = server.set(username="dtccl_no_such_role").render_as_string(hide_password=False)
    with pytest.raises(OperationalError, match="dtccl_no_such_role"):
        list(postgres_database(wrong))
