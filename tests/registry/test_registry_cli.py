"""``python -m services.registry``: migrate, current, register-bus, rotate-token."""

from __future__ import annotations

from services.registry.__main__ import main


def test_cli_on_the_embedded_default(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DTCCL_DATABASE_URL", raising=False)
    monkeypatch.setenv("DTCCL_DATA_DIR", str(tmp_path / "data"))
    assert main(["migrate"]) == 0
    assert main(["current"]) == 0
    assert capsys.readouterr().out.strip() == "0001"
    assert main(["register-bus", "bus-07"]) == 0
    token = capsys.readouterr().out.strip()
    from services.registry import Registry

    registry = Registry(f"sqlite:///{tmp_path / 'data' / 'registry.db'}")
    assert registry.authenticate_bus("bus-07", token).id == "bus-07"
    assert main(["rotate-token", "bus-07"]) == 0
    new = capsys.readouterr().out.strip()
    assert new != token and registry.authenticate_bus("bus-07", new).id == "bus-07"
    registry.dispose()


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
