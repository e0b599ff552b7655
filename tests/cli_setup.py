"""Running ``dtccl`` in the test's own process, for the CLI tests of every room."""

from __future__ import annotations

import json


def run_cli(capsys, *argv: str) -> tuple[int, dict | str, str]:
    """``dtccl ARGV`` in process: its exit code, its stdout (parsed if JSON) and stderr."""
    from dtccl_cli import main

    code = main(list(argv))
    out, err = capsys.readouterr()
    try:
        return code, json.loads(out), err
    except json.JSONDecodeError:
        return code, out, err
