"""make mutation's driver refuses a module it has no tests for, naming it (never a 100 %)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DRIVER = ROOT / "tests" / "mutation" / "run.py"


def _driver():
    spec = importlib.util.spec_from_file_location("mutation_run", DRIVER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_module_without_tests_is_an_error_naming_it() -> None:
    run = subprocess.run(
        [sys.executable, str(DRIVER), "dtccl/geometry.py"], cwd=ROOT, capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 2
    assert run.stderr.startswith("error: dtccl/geometry.py: no tests are selected for it")
    assert run.stdout == ""


def test_tests_that_select_nothing_are_an_error(tmp_path, monkeypatch, capsys) -> None:
    driver = _driver()
    empty = tmp_path / "test_nothing.py"
    empty.write_text("# no test here\n")
    monkeypatch.setitem(driver.TARGETS, "services/gate/rules.py", (str(empty),))
    assert driver.main(["services/gate/rules.py"]) == 2
    assert "services/gate/rules.py: its tests" in capsys.readouterr().err


def test_every_target_is_a_file_with_test_files() -> None:
    for module, tests in _driver().TARGETS.items():
        assert (ROOT / module).is_file(), module
        assert tests and all((ROOT / t).exists() for t in tests), module
