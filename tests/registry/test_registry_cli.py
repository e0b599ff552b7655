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
