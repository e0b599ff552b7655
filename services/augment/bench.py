"""``dtccl bench augment``: how many triplets per second the augmentation makes.

Clips come from ``clip_dir`` (every ``*.mcap`` below it) or, when it holds none, from a
short fleet drive on the procedural corridor written there (a temporary folder if none is
given): fake buses with a planner that keeps its heading and speed, blind to curves,
traffic and lights, so the safety driver takes over for real reasons (the fleet tests'
planner). The clips are read once (timed), then augmented ``copies`` at a time in one
batched call (each copy with its own seed: distinct draws), ``rounds`` times after one
warm-up call; the figure is the median rate. Reading is reported apart: ingest reads the
file once, the augmentation may run on a record in memory.
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.planners.keep_heading import KeepHeadingPlanner
from services.augment.pipeline import AugmentConfig, augment_clips

BENCH_ROUTE = "corridor-main"


def make_clips(out_dir: str | os.PathLike[str], *, buses: int, km: float, seed: int) -> list[Path]:
    """Drive ``buses`` blind buses ``km`` each on the corridor; the clips they write."""
    from dataclasses import replace

    from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet
    from dtccl.fleet.safety_driver import SafetyDriverConfig
    from dtccl.planners.expert import ExpertPlanner

    config = FleetConfig(buses=buses, km=km, seed=seed, routes=(BENCH_ROUTE,))
    # Triggered takeovers only: discretionary ones are the replay filter's business.
    config = replace(config, safety=replace(SafetyDriverConfig(), discretionary_per_km=0.0))
    report = drive_fleet(
        KeepHeadingPlanner(),
        ExpertPlanner(),
        "blind@bench",
        config,
        clip_sink(Path(out_dir)),
    )
    return [Path(p) for p in report.clips]


def bench_augment(
    clip_dir: str | os.PathLike[str] | None = None,
    *,
    seed: int = 0,
    copies: int = 8,
    rounds: int = 3,
    buses: int = 6,
    km: float = 0.3,
    config: AugmentConfig | None = None,
) -> dict[str, Any]:
    """Triplets per second over the clips of ``clip_dir`` (made there if it has none)."""
    from dtccl.clips import read_clip

    if copies < 1 or rounds < 1:
        raise ValueError("bench_augment: copies and rounds must be >= 1")
    cfg = config or AugmentConfig()
    load_before = _load()
    with tempfile.TemporaryDirectory(prefix="dtccl-bench-augment-") as tmp:
        folder = Path(clip_dir) if clip_dir is not None else Path(tmp)
        paths = sorted(folder.rglob("*.mcap")) if folder.is_dir() else []
        made_s = None
        if not paths:
            t0 = time.perf_counter()
            paths = make_clips(folder, buses=buses, km=km, seed=seed)
            made_s = time.perf_counter() - t0
        if not paths:
            raise RuntimeError(f"bench_augment: no clips in {folder} and the drive made none")
        t0 = time.perf_counter()
        records = [read_clip(p) for p in paths]
        read_s = time.perf_counter() - t0
    augment_clips(records[:1], cfg, seed)  # warm-up: map tables, route frames
    rates, runs, cpu = [], [], []
    for r in range(rounds):
        batch = [rec for _ in range(copies) for rec in records]
        c0, t0 = time.process_time(), time.perf_counter()
        result = augment_clips(batch, cfg, seed + r)
        wall = time.perf_counter() - t0
        cpu.append(time.process_time() - c0)
        n = len(result.batch)
        rates.append(n / wall if wall > 0 else float("inf"))
        runs.append({"triplets": n, "seconds": round(wall, 3), "cpu_seconds": round(cpu[-1], 3)})
    ops_pos = Counter(result.batch.positive_ops)
    ops_neg = Counter(result.batch.negative_ops)
    usable = sum(c.verdict.usable for c in result.clips)
    per_clip = len(result.batch) / max(len(result.clips), 1)
    rate = statistics.median(rates)
    read_per_clip = read_s / len(records)
    return {
        "benchmark": "augment",
        "clips": len(records),
        "clips_made_by_drive": made_s is not None,
        "drive_seconds": None if made_s is None else round(made_s, 1),
        "clips_per_call": len(records) * copies,
        "usable_clips_per_call": usable,
        "triplets_per_clip": round(per_clip, 2),
        "triplets_per_s": round(rate, 1),
        "triplets_per_s_best": round(max(rates), 1),
        "triplets_per_cpu_s": round(sum(x["triplets"] for x in runs) / max(sum(cpu), 1e-9), 1),
        "read_s_per_clip": round(read_per_clip, 4),
        "triplets_per_s_with_read": round(per_clip / (per_clip / rate + read_per_clip), 1),
        "goal_triplets_per_s": 100,
        "positive_operators": dict(sorted(ops_pos.items())),
        "negative_operators": dict(sorted(ops_neg.items())),
        "runs": runs,
        "seed": seed,
        "machine": {
            "cpus": os.cpu_count(),
            "load_before": load_before,
            "load_after": _load(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        },
    }


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


__all__ = ["bench_augment", "make_clips"]
