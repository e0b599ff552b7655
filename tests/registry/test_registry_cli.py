"""``python -m services.registry``: migrate, current, register-bus, rotate-token, token, audit."""

from __future__ import annotations

from services.registry.__main__ import main


def test_cli_on_the_embedded_default(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DTCCL_DATABASE_URL", raising=False)
    monkeypatch.setenv("DTCCL_DATA_DIR", str(tmp_path / "data"))
    assert main(["migrate"]) == 0
    assert main(["current"]) == 0
    assert capsys.readouterr().out.strip() == "0002"
    assert main(["register-bus", "bus-07"]) == 0
    token = capsys.readouterr().out.strip()
    from services.registry import Registry

    registry = Registry(f"sqlite:///{tmp_path / 'data' / 'registry.db'}")
    assert registry.authenticate_bus("bus-07", token).id == "bus-07"
    assert main(["rotate-token", "bus-07"]) == 0
    new = capsys.readouterr().out.strip()
    assert new != token and registry.authenticate_bus("bus-07", new).id == "bus-07"
    registry.dispose()


def test_token_commands_show_each_secret_once_and_are_audited(tmp_path, monkeypatch, capsys):
    import json

    monkeypatch.delenv("DTCCL_DATABASE_URL", raising=False)
    monkeypatch.setenv("DTCCL_DATA_DIR", str(tmp_path / "data"))
    assert main(["token", "create", "alice", "--role", "viewer", "--expires-days", "2"]) == 0
    first = capsys.readouterr().out.strip()
    assert main(["token", "rotate", "alice", "--overlap-s", "60", "--actor", "ops"]) == 0
    second = capsys.readouterr().out.strip()
    assert main(["token", "list"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [(t["name"], t["role"]) for t in listed] == [("alice", "viewer")] * 2
    assert first not in json.dumps(listed) and second not in json.dumps(listed)
    from services.registry import Registry

    registry = Registry(f"sqlite:///{tmp_path / 'data' / 'registry.db'}")
    assert registry.authenticate_api_token(second).name == "alice"
    assert registry.authenticate_api_token(first).name == "alice"  # in its overlap
    registry.dispose()
    assert main(["token", "revoke", "alice"]) == 0
    assert "revoked 2 token(s) of 'alice'" in capsys.readouterr().err
    # Refusals are user errors that say what was wrong.
    assert main(["token", "revoke", "alice"]) == 2
    assert capsys.readouterr().err.strip() == "error: no live token named 'alice'"
    assert main(["token", "create", "bob/x", "--role", "operator"]) == 2
    assert "token name 'bob/x'" in capsys.readouterr().err
    assert main(["audit", "--limit", "10"]) == 0
    audit = json.loads(capsys.readouterr().out)
    assert [(e["actor"], e["action"]) for e in audit] == [
        ("cli", "token.revoke"), ("ops", "token.rotate"), ("cli", "token.create"),
    ]  # fmt: skip


def test_migrate_wait_retries_until_the_database_answers_then_gives_up(monkeypatch):
    """``migrate --wait S`` (a container started beside its database): it retries a refused
    connection with growing pauses and, past S, raises the database's own error."""
    import pytest
    from sqlalchemy.exc import OperationalError

    from dtccl.protocol.router import free_port
    from services.registry.migrate import wait_for_database

    nobody = f"postgresql+psycopg://dtccl@127.0.0.1:{free_port()}/dtccl?connect_timeout=2"
    pauses: list[float] = []
    now = [0.0]  # a clock that moves only when it sleeps: no real waiting

    def sleep(s: float) -> None:
        pauses.append(s)
        now[0] += s

    with pytest.raises(OperationalError, match=r"127\.0\.0\.1"):
        wait_for_database(nobody, 12.0, sleep=sleep, clock=lambda: now[0])
    # the pauses grow (0.5 s doubling, capped at 5 s) and stop once the next would overrun
    assert pauses == [0.5, 1.0, 2.0, 4.0]  # 7.5 s; the next pause (5 s) would end past 12 s


def test_migrate_wait_returns_at_once_on_a_live_database(tmp_path, monkeypatch):
    from services.registry.migrate import wait_for_database

    url = f"sqlite:///{tmp_path / 'r.db'}"
    pauses: list[float] = []
    wait_for_database(url, 5.0, sleep=pauses.append)
    assert pauses == []
    monkeypatch.setenv("DTCCL_DATABASE_URL", url)
    assert main(["migrate", "--wait", "5"]) == 0
    assert main(["current"]) == 0
