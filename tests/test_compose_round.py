"""deploy/local/compose_round.py's refusals before anything starts: a missing secret or a
port the stack publishes that is already taken stops it with one line naming the cause and
exit 2, and nothing of the stack is made (the run itself is `make compose-test`, in CI)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "deploy" / "local" / "compose_round.py"
SECRETS = {"DTCCL_POSTGRES_PASSWORD": "demo-only", "DTCCL_REDIS_PASSWORD": "demo-only"}


def _round(tmp_path: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("DTCCL_")}
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(tmp_path / "round"), "--max-minutes", "1"],
        env={**clean, **env}, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


def _refusal(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_a_missing_secret_is_named_and_nothing_starts(tmp_path) -> None:
    for missing in SECRETS:
        env = {k: v for k, v in SECRETS.items() if k != missing}
        line = _refusal(_round(tmp_path, env))
        assert line == f"compose-test: {missing} is not set (a secret of the stack; " \
            "deploy/env.example)"  # fmt: skip
        summary = (tmp_path / "round" / "summary.json").read_text()
        assert '"passed": false' in summary and '"engine": ""' in summary  # no engine started


def test_a_published_port_already_taken_is_named(tmp_path) -> None:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", 7447))
            s.listen()
        except OSError:
            pass  # taken already by someone else: the refusal must name it all the same
        line = _refusal(_round(tmp_path, SECRETS))
    assert line == "compose-test: port 7447 (the Zenoh router) is already taken on this host"
