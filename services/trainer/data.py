"""The offline experiment's data: kept clips of hotspot passes, held-out sets, replay buffer.

Shared by the paper's table (``services.trainer.experiment``) and the continual loop
(``services.trainer.loop``); it runs the platform's own functions: hotspot passes under the
safety driver (``dtccl.fleet.passes``), the replay filter (``services.trainer.continual``),
the scene generator (``dtccl.world.generator``) and the pretraining data builder.

``prepare_data`` (deterministic in ``DataConfig.seed``):

- **train clips**: disengagements of π_0 on ``train_passes`` hotspot passes, kept by the
  replay filter; **test clips**: the same on ``test_passes`` *other* passes (other seeds);
  the held-out disengagement set is the test clips' scenes from their replay starts;
- **nominal set**: ``nominal_scenarios`` generated nominal scenes (forgetting);
- **replay buffer**: ``replay_samples`` expert samples built like the pretraining data.

The kept clips are saved as MCAP under the work dir with ``data.json`` (their ids and the
configuration that made them) and reused when the configuration matches.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import ClipRecord
from dtccl.fleet.passes import PassReport, drive_passes, pass_specs
from dtccl.planners.learned.dataset import write_json_atomic
from services.gate.harness import EvalSets, disengagement_scenarios
from services.trainer.continual import FilterResult, filter_clips
from services.trainer.naming import Log, quiet

DATA_FILE = "data.json"  # the kept clips' ids and the configuration that made them


@dataclass(frozen=True)
class DataConfig:
    seed: int = 0
    train_passes: int = 320
    test_passes: int = 256
    nominal_scenarios: int = 48
    replay_samples: int = 3000
    routes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("train_passes", "test_passes", "nominal_scenarios", "replay_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"DataConfig.{name} must be >= 1, got {getattr(self, name)}")

    def seeds(self) -> dict[str, int]:
        """Independent seeds for each data source, derived from ``seed``."""
        names = ("train", "test", "nominal", "replay")
        states = np.random.SeedSequence([self.seed, 6]).spawn(len(names))
        return {n: int(s.generate_state(1)[0] % 2**31) for n, s in zip(names, states, strict=True)}


def quick_data(seed: int = 0) -> DataConfig:
    """The smoke-test data: a few passes, a handful of scenes (minutes, not figures)."""
    return DataConfig(
        seed=seed, train_passes=24, test_passes=24, nominal_scenarios=6, replay_samples=120
    )


@dataclass(frozen=True)
class ExperimentData:
    train_clips: tuple[ClipRecord, ...]  # kept by the replay filter
    test_clips: tuple[ClipRecord, ...]  # kept, from other passes
    sets: EvalSets
    replay_dir: Path
    summary: dict[str, Any]


def build_replay_data(policy_dir: str | Path, out: Path, samples: int, seed: int, routes) -> Path:
    """Expert samples built like the pretraining data, with the policy's features and modes
    (resumes a partial build; an existing complete one is reused)."""
    from dtccl.planners.learned.checkpoint import load_checkpoint
    from dtccl.planners.learned.dataset import DatasetConfig, build_dataset

    _, features, model, _ = load_checkpoint(policy_dir)
    config = DatasetConfig(
        samples=samples,
        seed=seed,
        frame_stride=4,
        scenarios_per_shard=16,
        routes=tuple(routes or ()),
    )
    build_dataset(out, config, features, model)
    return out


def policy_passes(
    policy_dir: str | Path,
    label: str,
    count: int,
    seed: int,
    routes: Sequence[str] | None = None,
    *,
    progress: bool = False,
) -> PassReport:
    """``count`` hotspot passes of the policy at ``policy_dir`` under the safety driver."""
    from dtccl.fleet.fleet import policy_version
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner

    return drive_passes(
        LearnedPlanner.from_checkpoint(policy_dir), ExpertPlanner(),
        pass_specs(count, seed, routes), policy_version(policy_dir),
        seed=seed, label=label, progress=progress,
    )  # fmt: skip


def collect_clips(
    policy_dir: str | Path,
    label: str,
    count: int,
    seed: int,
    routes: Sequence[str] | None = None,
    *,
    progress: bool = False,
) -> tuple[PassReport, FilterResult]:
    """``policy_passes`` and the replay filter's verdicts on their clips."""
    report = policy_passes(policy_dir, label, count, seed, routes, progress=progress)
    return report, filter_clips(report.clips, policy_dir, seed=seed)


def nominal_set(count: int, seed: int, routes: Sequence[str] | None = None) -> tuple:
    """``count`` generated nominal scenes: the forgetting set."""
    from dtccl.world.generator import generate_scenarios, split_specs

    return tuple(generate_scenarios(split_specs("nominal", count, seed, routes)))


def prepare_data(
    policy_dir: str | Path,
    config: DataConfig,
    work: Path,
    *,
    reactive: bool = True,
    progress: bool = False,
    log: Log = quiet,
) -> ExperimentData:
    from dtccl.fleet.fleet import policy_version

    version = policy_version(policy_dir)
    seeds = config.seeds()
    routes = config.routes or None
    t0 = time.perf_counter()
    replay_dir = build_replay_data(
        policy_dir, work / "replay-data", config.replay_samples, seeds["replay"], config.routes
    )
    log(f"replay buffer: {config.replay_samples} expert samples ({time.perf_counter() - t0:.0f} s)")
    key = {"config": dataclasses.asdict(config), "policy_version": version, "reactive": reactive}
    cached = cached_data(work, key)
    if cached is not None:
        log(f"clips: reused the kept clips of {work} ({DATA_FILE} matches this configuration)")
        kept_c, summary = cached
        nominal_c = nominal_set(config.nominal_scenarios, seeds["nominal"], routes)
        sets = EvalSets(
            tuple(disengagement_scenarios(kept_c["test"])),
            nominal_c,
            tuple(r.metadata.clip_id for r in kept_c["test"]),
        )
        return ExperimentData(kept_c["train"], kept_c["test"], sets, replay_dir, summary)
    reports: dict[str, PassReport] = {}
    kept: dict[str, tuple[ClipRecord, ...]] = {}
    filter_counts: dict[str, dict[str, int]] = {}
    for name, count in (("train", config.train_passes), ("test", config.test_passes)):
        t = time.perf_counter()
        report, filtered = collect_clips(
            policy_dir, name, count, seeds[name], routes, progress=progress
        )
        reports[name], kept[name] = report, filtered.kept
        filter_counts[name] = filtered.counts()
        _save_clips(filtered.kept, work / "clips" / name)
        log(
            f"{name} passes: {count} scenes, {len(report.clips)} clips, "
            f"{len(filtered.kept)} kept ({time.perf_counter() - t:.0f} s)"
        )
    nominal = nominal_set(config.nominal_scenarios, seeds["nominal"], routes)
    sets = EvalSets(
        tuple(disengagement_scenarios(kept["test"])),
        nominal,
        tuple(r.metadata.clip_id for r in kept["test"]),
    )
    summary = {
        "policy": str(policy_dir),
        "policy_version": version,
        "seeds": seeds,
        "passes": {n: r.as_dict() for n, r in reports.items()},
        "replay_filter": filter_counts,
        "kept_kinds": {n: _kinds(k) for n, k in kept.items()},
        "sets": sets.summary(),
        "reactive": reactive,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    ids = {n: [r.metadata.clip_id for r in k] for n, k in kept.items()}
    write_json_atomic(work / DATA_FILE, {**key, "clip_ids": ids, "summary": summary})
    return ExperimentData(kept["train"], kept["test"], sets, replay_dir, summary)


def cached_data(work: Path, key: dict[str, Any]):
    """The kept clips saved by an earlier run with the same data configuration, or None."""
    from dtccl.clips import ClipError, read_clip

    path = work / DATA_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
        if any(doc.get(k) != json.loads(json.dumps(v)) for k, v in key.items()):
            return None
        kept = {
            n: tuple(read_clip(work / "clips" / n / f"{i}.mcap") for i in ids)
            for n, ids in doc["clip_ids"].items()
        }
    except (OSError, ValueError, KeyError, ClipError):
        return None  # anything off: drive the passes again
    return kept, doc["summary"]


def _save_clips(records: Sequence[ClipRecord], folder: Path) -> None:
    """The kept clips as MCAP files, so that a set can be inspected and re-evaluated later."""
    from dtccl.clips.writer import write_clip

    for r in records:
        write_clip(r, folder / f"{r.metadata.clip_id}.mcap")


def _kinds(records: Sequence[ClipRecord]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in records:
        out[r.scenario.kind] = out.get(r.scenario.kind, 0) + 1
    return dict(sorted(out.items()))


def with_train_clips(data: ExperimentData, count: int | None, seed: int) -> ExperimentData:
    """``data`` training on a seeded sample of ``count`` of its kept train clips (in their
    sampled order; ``None`` or more than there are: all of them)."""
    import random

    if count is None or count >= len(data.train_clips):
        return data
    sample = random.Random(seed).sample(list(data.train_clips), count)
    return dataclasses.replace(data, train_clips=tuple(sample))


__all__ = [
    "DATA_FILE",
    "DataConfig",
    "ExperimentData",
    "build_replay_data",
    "cached_data",
    "collect_clips",
    "nominal_set",
    "policy_passes",
    "prepare_data",
    "quick_data",
    "with_train_clips",
]
