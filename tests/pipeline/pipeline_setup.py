"""Helpers for the pipeline tests: a data dir with its settings and context, clip intake,
worker processes (started and killed by the test, nothing else), Redis key cleanup."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

CORRIDOR = ("corridor-main",)
REPO = Path(__file__).resolve().parents[2]
REDIS_URL = os.environ.get("DTCCL_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")

# Tiny sizes: every stage runs for real, in seconds.
FAST = {
    "replay_runs": 1,
    "finetune_steps": 2,
    "finetune_batch_size": 8,
    "finetune_min_triplets": 1,
    "nominal_count": 1,
    "routes": list(CORRIDOR),
    "torch_threads": 1,
    "train_min_clips": 1,
}


def choose_modulus(kept: list[str]) -> int:
    """The smallest held-out modulus that holds out some but not all of ``kept``."""
    from services.pipeline.stages import is_held_out

    for m in range(2, 64):
        held = [c for c in kept if is_held_out(c, m)]
        if 0 < len(held) < len(kept):
            return m
    raise AssertionError(f"no modulus splits {kept}: the tests need two kept clips")


@dataclasses.dataclass
class Pipeline:
    root: Path
    values: dict[str, Any]
    _ctx: Any = None

    @property
    def settings(self):
        from services.pipeline.config import PipelineSettings

        return PipelineSettings(**self.values)

    @property
    def ctx(self):
        if self._ctx is None:
            from services.pipeline.context import Context
            from services.pipeline.publish import NullPublisher

            self._ctx = Context.from_settings(self.settings, publisher=NullPublisher())
        return self._ctx

    def with_settings(self, **values: Any) -> Pipeline:
        if self._ctx is not None:
            self._ctx.registry.dispose()
        return Pipeline(self.root, {**self.values, **values})

    def moved_to(self, root: Path) -> Pipeline:
        return Pipeline(root, {**self.values, "data_dir": root})

    def env(self, **extra: Any) -> dict[str, str]:
        """The worker's environment: these settings as ``DTCCL_*`` variables."""
        env = {k: v for k, v in os.environ.items() if not k.startswith("DTCCL_")}
        for key, value in {**self.values, **extra}.items():
            if value is None:
                continue
            if isinstance(value, list | tuple):
                value = ",".join(str(v) for v in value)
            env[f"DTCCL_{key.upper()}"] = str(value)
        env["OMP_NUM_THREADS"] = "1"
        env["PYTHONPATH"] = str(REPO)
        return env

    def ingest(self, files: list[Path], enqueue: Callable | None = None) -> list[str]:
        """Each clip file through the real intake (buses registered on the way)."""
        from dtccl.clips.reader import read_clip
        from services.ingest.intake import EnqueueRecorder, intake_clip
        from services.registry import ConflictError

        ids = []
        for path in files:
            bus = read_clip(path).metadata.bus_id
            with contextlib.suppress(ConflictError):  # registered already
                self.ctx.registry.register_bus(bus)
            result = intake_clip(
                path.read_bytes(), bus_id=bus, registry=self.ctx.registry, store=self.ctx.store,
                max_bytes=64 << 20, enqueue=enqueue or EnqueueRecorder(),
            )  # fmt: skip
            ids.append(result.clip.id)
        return ids


def make_pipeline(root: Path, policy: Path, replay_data: Path, **values: Any) -> Pipeline:
    return Pipeline(
        root,
        {
            "data_dir": root,
            "base_policy_dir": policy,
            "replay_data_dirs": [str(replay_data)],
            **FAST,
            **values,
        },
    )


class Worker:
    """A real ``celery worker --pool=solo`` process, started by the test and only ever
    stopped by its own pid."""

    def __init__(self, env: dict[str, str], queues: list[str], log: Path, name: str) -> None:
        self.log = log
        self._out = open(log, "ab")  # noqa: SIM115 (closed in stop)
        cmd = [
            sys.executable, "-m", "celery", "-A", "services.pipeline.worker", "worker",
            "--pool=solo", "--concurrency=1", "-Q", ",".join(queues), "-n", f"{name}@%h",
            "--without-mingle", "--without-gossip", "--without-heartbeat", "-l", "INFO",
        ]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=self._out, stderr=subprocess.STDOUT
        )

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()
        self._out.close()

    def tail(self, n: int = 60) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])


def wait_for(check: Callable[[], Any], timeout: float, what: str, worker: Worker | None = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        if worker is not None and worker.proc.poll() is not None:
            raise AssertionError(f"worker exited ({worker.proc.returncode}):\n{worker.tail()}")
        time.sleep(0.25)
    tail = f"\n{worker.tail()}" if worker is not None else ""
    raise AssertionError(f"timed out after {timeout} s waiting for {what}{tail}")


def delete_redis_keys(client, prefix: str) -> int:
    """Delete every key that starts with ``prefix`` (this test's own), nothing else."""
    keys = list(client.scan_iter(match=f"{prefix}*", count=500))
    if keys:
        client.delete(*keys)
    return len(keys)
