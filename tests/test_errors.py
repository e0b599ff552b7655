"""One error root (dtccl/errors.py): every exception class the project defines derives from
``DtcclError`` and keeps its built-in base; the CLI reports any ``UserFacingError`` as one
line, wherever it is defined (no lookup by module and class name), and a bug keeps its
traceback."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

from dtccl.errors import DtcclError, UserFacingError
from dtccl_cli import entry as cli

PACKAGES = ("dtccl", "services", "edge_agent", "dtccl_cli")


def _project_exceptions() -> list[type[BaseException]]:
    found = []
    for pkg in PACKAGES:
        root = importlib.import_module(pkg)
        for info in pkgutil.walk_packages(root.__path__, f"{pkg}."):
            if info.name.endswith("__main__") or ".migrations" in info.name:
                continue  # entry points run on import; migrations are Alembic's scripts
            module = importlib.import_module(info.name)
            for obj in vars(module).values():
                if (
                    inspect.isclass(obj)
                    and issubclass(obj, BaseException)
                    and obj.__module__ == info.name
                ):
                    found.append(obj)
    return found


def test_every_project_exception_derives_from_the_root() -> None:
    found = _project_exceptions()
    assert len(found) >= 40  # the walk reached the project (48 classes when written)
    strays = [f"{e.__module__}.{e.__qualname__}" for e in found if not issubclass(e, DtcclError)]
    assert strays == []


def test_the_root_keeps_the_builtin_bases_callers_catch() -> None:
    from dtccl.sim.planner_interface import FutureAccessError
    from dtccl.world.scenes.serialization import FormatError
    from services.registry.errors import NotFoundError
    from services.store.objects import ObjectNotFoundError

    assert issubclass(FormatError, ValueError) and issubclass(FormatError, UserFacingError)
    assert issubclass(NotFoundError, LookupError)
    assert issubclass(ObjectNotFoundError, KeyError)
    assert issubclass(FutureAccessError, PermissionError)


def _command_raising(monkeypatch, exc: BaseException) -> None:
    """Every command line parses to a command that raises ``exc``."""
    import argparse

    def boom(args) -> int:
        raise exc

    real = cli.build_parser

    def parser():
        p = real()
        p.parse_args = lambda argv=None: argparse.Namespace(func=boom, world=None)
        return p

    monkeypatch.setattr(cli, "build_parser", parser)


def test_the_cli_reports_any_user_facing_error_in_one_line(monkeypatch, capsys) -> None:
    moved = type("ErrorFromAModuleTheCliNeverNamed", (UserFacingError, ValueError), {})
    _command_raising(monkeypatch, moved("routes.json: line 3: no field 'edges'"))
    assert cli.main(["sim"]) == cli.EXIT_USER_ERROR
    assert capsys.readouterr().err == "error: routes.json: line 3: no field 'edges'\n"


def test_a_project_error_not_meant_for_users_keeps_its_traceback(monkeypatch) -> None:
    from dtccl.protocol.manifest import KeyFileError  # a DtcclError, not user-facing

    _command_raising(monkeypatch, KeyFileError("release.key: not an ed25519 key"))
    with pytest.raises(KeyFileError):
        cli.main(["sim"])
