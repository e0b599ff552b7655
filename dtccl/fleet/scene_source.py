"""Where the fleet's next scenes come from: built on the spot, or ahead in a worker.

A fleet bus's next scene depends on where its last one ended, so it cannot be built long in
advance; but while one group of buses drives, the scenes of the buses that have just finished
can be built. ``SceneSource.submit`` takes the specs of one group and returns a future of their
scenarios. ``InlineScenes`` builds them at once (no overlap, the reference); ``WorkerScenes``
hands them to a pool of ``workers`` processes, so scene generation (the expert driving each
scene's log) runs on another core while the closed loop runs here.

Every scene is a function of its spec alone (``generate_scenarios`` is row-independent), so
both give the same scenarios; which one drives a fleet changes its speed, never its results.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Protocol

from dtccl.generation.generator import ScenarioSpec, generate_scenarios
from dtccl.world.scenes.types import Scenario


def build(specs: Sequence[ScenarioSpec]) -> tuple[list[Scenario], float]:
    """The scenarios of ``specs`` (one batch) and the seconds it took."""
    t0 = time.perf_counter()
    scenarios = generate_scenarios(list(specs), batch_size=max(len(specs), 1))
    return scenarios, time.perf_counter() - t0


class SceneSource(Protocol):
    def submit(self, specs: Sequence[ScenarioSpec]) -> Future[tuple[list[Scenario], float]]: ...

    def close(self) -> None: ...


class InlineScenes:
    """Builds the scenes when asked (in this process, before the call returns)."""

    def submit(self, specs: Sequence[ScenarioSpec]) -> Future[tuple[list[Scenario], float]]:
        future: Future[tuple[list[Scenario], float]] = Future()
        future.set_result(build(specs))
        return future

    def close(self) -> None:
        pass


class WorkerScenes:
    """Builds the scenes in ``workers`` separate processes (spawned: no forked torch state)."""

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        ctx = multiprocessing.get_context("spawn")
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)

    def submit(self, specs: Sequence[ScenarioSpec]) -> Future[tuple[list[Scenario], float]]:
        return self.pool.submit(build, list(specs))

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


__all__ = ["InlineScenes", "SceneSource", "WorkerScenes", "build"]
