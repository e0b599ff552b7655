"""``dtccl bench fleet``: bus-km per hour of the batched fleet drive, and where the time goes.

For each fleet size ``N`` the buses drive ``km`` each with the policy under the safety driver
(clips are cut but not written: the sink keeps their ids), and the figures are:

- ``bus_km_per_hour``: km driven by all buses per hour of wall time (``drive_fleet`` alone:
  the policy is loaded once before), and ``bus_km_per_cpu_hour`` per hour of CPU time of this
  process and its scene workers (a shared machine inflates wall time far more than CPU);
- ``events``, ``takeovers``, ``rounds`` (batched closed loops);
- ``seconds`` and ``share`` per part: ``generate`` (building scenes: the expert drives each
  scene's log; in the workers when ``workers`` > 0), ``planner`` (the policy), ``expert`` (the
  human's shadow plan) and ``safety`` (the driver's checks) — together the safety driver —,
  and ``simulator`` (the closed loop's own steps: the loop less the three before). ``wait``
  is what the loop spent waiting for scenes that were not built yet.
"""

from __future__ import annotations

import resource
import time
from collections.abc import Sequence
from pathlib import Path

from dtccl.sim.planner_interface import Planner

PARTS = ("generate", "planner", "expert", "safety", "simulator")


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers, once they have ended
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_one(
    planner: Planner,
    version: str,
    buses: int,
    km: float,
    *,
    seed: int = 0,
    workers: int = 0,
    routes: Sequence[str] = (),
    batch_size: int = 256,
) -> dict:
    """One fleet size: drive, time, split the time by part."""
    from dtccl.fleet.fleet import FleetConfig, drive_fleet
    from dtccl.fleet.scene_source import InlineScenes, SceneSource, WorkerScenes
    from dtccl.planners.expert import ExpertPlanner

    config = FleetConfig(buses=buses, km=km, seed=seed, routes=tuple(routes), batch_size=batch_size)
    timer: dict[str, float] = {}
    cpu0, t0 = _cpu_s(), time.perf_counter()
    source: SceneSource = WorkerScenes(workers) if workers else InlineScenes()
    try:
        report = drive_fleet(
            planner,
            ExpertPlanner(),
            version,
            config,
            lambda clip: clip.metadata.clip_id,
            scenes=source,
            timer=timer,
        )
    finally:
        source.close()  # the workers end here, so their CPU time is counted below
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    totals = report.totals()
    inner = sum(timer.get(k, 0.0) for k in ("planner", "expert", "safety"))
    seconds = {
        "generate": timer.get("generate", 0.0),
        "planner": timer.get("planner", 0.0),
        "expert": timer.get("expert", 0.0),
        "safety": timer.get("safety", 0.0),
        "simulator": max(timer.get("loop", 0.0) - inner, 0.0),
    }
    spent = sum(seconds.values()) or 1.0
    return {
        "buses": buses,
        "km": totals["km"],
        "events": totals["events"],
        "takeovers": totals["takeovers"],
        "rounds": report.rounds,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "bus_km_per_hour": round(totals["km"] / wall * 3600, 1),
        "bus_km_per_cpu_hour": round(totals["km"] / cpu * 3600, 1) if cpu > 0 else None,
        "seconds": {k: round(v, 2) for k, v in seconds.items()},
        "share": {k: round(v / spent, 3) for k, v in seconds.items()},
        "safety_driver_share": round(
            (seconds["expert"] + seconds["safety"]) / spent, 3
        ),  # the human's plan and the checks together
        "wait_s": round(timer.get("wait", 0.0), 2),
    }


def bench_fleet(
    *,
    buses: Sequence[int] = (1, 16, 64, 256),
    km: float = 0.1,
    policy: str | Path | None = None,
    seed: int = 0,
    workers: int = 0,
    threads: int | None = 1,
    routes: Sequence[str] = (),
) -> dict:
    """``bench_one`` per fleet size in ``buses``; the policy is loaded once."""
    import torch

    from dtccl.benchmarks import machine
    from dtccl.fleet.fleet import policy_version
    from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path

    if not buses or min(buses) < 1:
        raise ValueError(f"buses must be >= 1, got {list(buses)}")
    if not km > 0:
        raise ValueError(f"km must be > 0, got {km}")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if threads:
        torch.set_num_threads(threads)
    path = Path(policy) if policy else default_policy_path()
    planner = LearnedPlanner.from_checkpoint(path)
    version = policy_version(path)
    rows = [
        bench_one(planner, version, n, km, seed=seed, workers=workers, routes=routes) for n in buses
    ]
    return {
        "benchmark": "fleet",
        "policy_version": version,
        "km_per_bus": km,
        "seed": seed,
        "workers": workers,
        "torch_threads": torch.get_num_threads(),
        "sizes": rows,
        "machine": machine(),
    }


__all__ = ["PARTS", "bench_fleet", "bench_one"]
