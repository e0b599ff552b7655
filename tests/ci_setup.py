"""What a test does when a service or tool it needs is missing: here it skips, saying why;
under ``CI=true`` (``.ci/run`` sets it) it fails, so a CI run that lost its Redis, PostgreSQL
or Chromium is red, not green with cases quietly left out.

"Missing" means only that nothing answers on the port (or the program is not installed): a
server that answers and then refuses (wrong credentials, no such database) is an error
everywhere, never a skip."""

from __future__ import annotations

import os
import socket
from typing import NoReturn

import pytest


def strict() -> bool:
    """True under ``CI=true`` (also ``1`` / ``yes``, any case)."""
    return os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}


def unavailable(what: str, why: str) -> NoReturn:
    """Skip the test because ``what`` is missing; fail it instead under ``CI=true``."""
    if strict():
        pytest.fail(f"{what} is required under CI=true and is missing: {why}", pytrace=False)
    pytest.skip(f"{what} is missing: {why} (CI=true makes this a failure)")


def tcp_answers(host: str, port: int, timeout_s: float = 2.0) -> str | None:
    """None if something accepts a TCP connection at ``host:port``, else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as exc:
        return f"nothing answers on {host}:{port} ({type(exc).__name__}: {exc})"
