"""The demo's child processes: started in order with their logs, stopped in reverse by their own
pids (SIGTERM, then SIGKILL), and SIGTERM to the demo turned into ``Terminated`` so that the
children go with it."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dtccl.errors import DtcclError

REPO = Path(__file__).resolve().parents[2]


class Terminated(DtcclError):
    """SIGTERM reached the demo: stop the round, and every child with it."""


@contextlib.contextmanager
def sigterm_stops_the_round():
    """Turn SIGTERM into ``Terminated`` while the round runs, so that the cleanup below stops
    the children (a plain SIGTERM would end this process and leave them running)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers belong to the main thread; a caller elsewhere keeps its own
        return

    def handler(signum: int, frame: object) -> None:
        raise Terminated(f"terminated ({signal.Signals(signum).name})")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path
    _out: Any = None
    signalled: bool = False
    killed: bool = False  # it had to be SIGKILLed: it did not end on SIGTERM

    def terminate(self) -> None:
        """SIGTERM once (a second one could land during the interpreter's shutdown, when
        the default handler is back, and kill a child that was exiting cleanly)."""
        if not self.signalled and self.proc.poll() is None:
            self.signalled = True
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, n: int = 25) -> str:
        with contextlib.suppress(OSError):
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        return ""

    def stop(self, timeout_s: float = 20.0) -> int | None:
        """SIGTERM (by this child's pid only), then SIGKILL after ``timeout_s``."""
        if self.proc.poll() is None:
            self.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.killed = True
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        if self._out is not None:
            self._out.close()
            self._out = None
        return self.proc.returncode


@dataclass
class Tree:
    """The children, started in order and stopped in reverse."""

    logs: Path
    children: list[Child] = field(default_factory=list)

    def start(self, name: str, args: list[str], env: dict[str, str]) -> Child:
        log = self.logs / f"{name}.log"
        out = open(log, "ab")  # noqa: SIM115 (closed in Child.stop)
        proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        child = Child(name, proc, log, out)
        self.children.append(child)
        return child

    def stop_all(self, first: tuple[str, ...] = ()) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        order = [c for c in self.children if c.name.startswith(first)] if first else []
        order += [c for c in reversed(self.children) if c not in order]
        # SIGTERM every bus at once (each finishes its scene), then the rest one by one
        for c in order:
            if c.name.startswith("bus-"):
                c.terminate()
        for c in order:
            codes[c.name] = c.stop(timeout_s=60.0 if c.name.startswith("bus-") else 20.0)
        return codes
