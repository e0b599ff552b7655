"""The offline experiment's data: train clips, a validation split, a test split, replay buffer.

Shared by the paper's table (``services.trainer.experiment``) and the continual loop
(``services.trainer.rounds``); it runs the platform's own functions: hotspot passes under the
safety driver (``dtccl.fleet.passes``), the replay filter (``services.trainer.round``),
the scene generator (``dtccl.generation.generator``) and the pretraining data builder.

``prepare_experiment_data`` (deterministic in ``DataConfig.seed``; docs/EXPERIMENT_DATA.md):

- **train clips**: π_0's disengagements on *targeted* hotspot passes, per kind in rounds
  (``services.trainer.targeted``) until ``min_train_clips_per_kind`` are kept by the replay
  filter or ``max_passes_per_kind`` passes are spent (the kind is then *capped*, reported);
- **validation** (``EvalSets``; every choice and checkpoint selection): kept clips of other
  passes (``min_validation_clips_per_kind`` / ``max_validation_passes_per_kind``) plus
  ``validation_generated_per_kind`` generated hotspot scenes per kind in the disengagement
  split, ``validation_nominal`` generated nominal scenes in the nominal split;
- **test** (``EvalSets``): the same from yet other seeds (``*_test_*`` fields,
  ``test_generated_per_kind``, ``test_nominal``);
- **replay buffer**: ``replay_samples`` expert samples built like the pretraining data.

Every scene carries its kind, its source (``clip`` / ``generated``) and its id; the splits
are disjoint (no pass scene, generated scene or content digest in two of them: a duplicate,
vanishingly rare with 31-bit seeds, is dropped from the later split and counted). The kept
clips (MCAP) and the generated scenes (JSON) are saved under the work dir with ``data.json``
and reused when the configuration matches; a work dir of an older layout is refused.

The continual loop still uses the plain pieces (``collect_clips``, ``nominal_set``,
``build_replay_data``, ``DataConfig.seeds``' first four names).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.atomic import write_json_atomic
from dtccl.clips.record import ClipRecord
from dtccl.errors import DtcclError
from dtccl.fleet.passes import PassReport, drive_passes, pass_specs
from dtccl.world.scenes.types import Scenario
from services.gate.harness import DISENGAGEMENT, NOMINAL, EvalSets
from services.trainer.naming import Log, quiet
from services.trainer.round import FilterResult, filter_clips
from services.trainer.targeted import KindPasses, targeted_passes

DATA_FILE = "data.json"  # the layout, the configuration, the kept clips' ids, the scenes
DATA_LAYOUT = "experiment-data/2"  # train / validation / test, targeted passes per kind
CLIP, GENERATED = "clip", "generated"  # where a scene comes from
TRAIN, VALIDATION, TEST = "train", "validation", "test"
EVAL_SPLITS = (VALIDATION, TEST)


class DataLayoutError(DtcclError, ValueError):
    """A work dir whose saved data this version cannot read (an older layout)."""


# ---------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class DataConfig:
    """What the experiment's data is made of (counts are per hotspot kind unless named
    otherwise). ``kinds``: the hotspot kinds to use (() = every kind the routes offer)."""

    seed: int = 0
    routes: tuple[str, ...] = ()
    kinds: tuple[str, ...] = ()
    replay_samples: int = 3000
    round_passes: int = 32  # passes per kind and round of targeted passes
    # train clips
    min_train_clips_per_kind: int = 30
    max_passes_per_kind: int = 128
    # validation: kept clips of other passes + generated scenes
    min_validation_clips_per_kind: int = 8
    max_validation_passes_per_kind: int = 32
    validation_generated_per_kind: int = 16
    validation_nominal: int = 64
    # test: kept clips of yet other passes + generated scenes
    min_test_clips_per_kind: int = 16
    max_test_passes_per_kind: int = 64
    test_generated_per_kind: int = 32
    test_nominal: int = 192

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("seed", "routes", "kinds"):
                continue
            least = 1 if f.name in ("round_passes", "replay_samples", "test_nominal") else 0
            if value < least:
                raise ValueError(f"DataConfig.{f.name} must be >= {least}, got {value}")
        if self.test_generated_per_kind < 1 and self.max_test_passes_per_kind < 1:
            raise ValueError("DataConfig: the test split needs generated scenes or passes")
        from dtccl.world.routes.types import HOTSPOT_KINDS

        unknown = [k for k in self.kinds if k not in HOTSPOT_KINDS]
        if unknown:
            raise ValueError(f"DataConfig.kinds: unknown {unknown}; hotspot kinds {HOTSPOT_KINDS}")

    def seeds(self) -> dict[str, int]:
        """Independent seeds for each data source, derived from ``seed`` (the first four
        names are the continual loop's and keep their values)."""
        names = ("train", "test", "nominal", "replay", "validation", "validation_generated",
                 "validation_nominal", "test_generated", "test_nominal")  # fmt: skip
        states = np.random.SeedSequence([self.seed, 6]).spawn(len(names))
        return {n: int(s.generate_state(1)[0] % 2**31) for n, s in zip(names, states, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def quick_data(seed: int = 0) -> DataConfig:
    """The smoke-test data: a few passes and scenes per kind (a minute or two, no figures)."""
    return DataConfig(
        seed=seed, replay_samples=120, round_passes=2,
        min_train_clips_per_kind=1, max_passes_per_kind=4,
        min_validation_clips_per_kind=1, max_validation_passes_per_kind=1,
        validation_generated_per_kind=1, validation_nominal=2,
        min_test_clips_per_kind=1, max_test_passes_per_kind=1,
        test_generated_per_kind=1, test_nominal=3,
    )  # fmt: skip


def available_kinds(config: DataConfig) -> tuple[str, ...]:
    """The hotspot kinds the data uses: ``config.kinds``, or every kind with a place on the
    routes (in ``HOTSPOT_KINDS`` order)."""
    from dtccl.generation.generator import route_world
    from dtccl.world.catalogue.routes import list_routes
    from dtccl.world.routes.types import HOTSPOT_KINDS

    names = list(config.routes) or [r.name for r in list_routes()]
    offered = {p.kind for n in names for p in route_world(n)[1].places}
    wanted = config.kinds or HOTSPOT_KINDS
    missing = [k for k in wanted if k not in offered]
    if config.kinds and missing:
        raise ValueError(f"DataConfig.kinds: no place of kind {missing} on routes {names}")
    return tuple(k for k in HOTSPOT_KINDS if k in wanted and k in offered)


# ---------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class SceneInfo:
    """One evaluation scene: its part of the sets (``disengagement`` / ``nominal``), its
    index there, kind, source (``clip`` / ``generated``) and id (clip id or scene id)."""

    part: str
    index: int
    kind: str
    source: str
    id: str


@dataclass(frozen=True)
class ExperimentData:
    """``train_clips``: kept by the replay filter; ``validation`` / ``test``: the held-out
    sets (``EvalSets`` with per-scene ``sources`` and ``ids``); ``validation_clips`` /
    ``test_clips``: the kept clips among their disengagement scenes; ``summary``: counts per
    kind of every split and the pass report (JSON-ready)."""

    train_clips: tuple[ClipRecord, ...]
    validation: EvalSets
    test: EvalSets
    replay_dir: Path
    summary: dict[str, Any]
    validation_clips: tuple[ClipRecord, ...] = ()
    test_clips: tuple[ClipRecord, ...] = ()

    @property
    def sets(self) -> EvalSets:
        """The test split (what the table reports; the name the table's code reads)."""
        return self.test

    def split(self, name: str) -> EvalSets:
        if name not in EVAL_SPLITS:
            raise KeyError(f"unknown evaluation split {name!r}; splits {EVAL_SPLITS}")
        return self.validation if name == VALIDATION else self.test

    def scenes(self, name: str) -> tuple[SceneInfo, ...]:
        """Every scene of split ``name`` (validation / test), disengagement part first."""
        return scene_infos(self.split(name))


def scene_infos(sets: EvalSets) -> tuple[SceneInfo, ...]:
    out = []
    for part in (DISENGAGEMENT, NOMINAL):
        scenes = sets.split(part)
        sources = sets.sources.get(part) or (GENERATED if part == NOMINAL else CLIP,) * len(scenes)
        ids = sets.ids.get(part) or tuple(s.id for s in scenes)
        for i, (sc, src, sid) in enumerate(zip(scenes, sources, ids, strict=True)):
            out.append(SceneInfo(part, i, sc.kind, src, sid))
    return tuple(out)


def build_replay_data(policy_dir: str | Path, out: Path, samples: int, seed: int, routes) -> Path:
    """Expert samples built like the pretraining data, with the policy's features and modes
    (resumes a partial build; an existing complete one is reused)."""
    from dtccl.imitation.dataset import DatasetConfig, build_dataset
    from dtccl.planners.learned.checkpoint import load_checkpoint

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
    from dtccl.generation.generator import generate_scenarios, split_specs

    return tuple(generate_scenarios(split_specs("nominal", count, seed, routes)))


# ---------------------------------------------------------------------------------------------
# The protocol


@dataclass(frozen=True)
class _Task:
    """One independent piece of the data: seeded on its own, so any process may run it."""

    what: str  # "replay" | "passes" | "generated" | "nominal"
    split: str = ""
    kind: str = ""
    count: int = 0
    seed: int = 0
    min_kept: int = 0


def _tasks(config: DataConfig, kinds: Sequence[str]) -> list[_Task]:
    seeds = config.seeds()
    limits = {
        TRAIN: (config.min_train_clips_per_kind, config.max_passes_per_kind),
        VALIDATION: (config.min_validation_clips_per_kind, config.max_validation_passes_per_kind),
        TEST: (config.min_test_clips_per_kind, config.max_test_passes_per_kind),
    }
    out = [_Task("replay", count=config.replay_samples, seed=seeds["replay"])]
    for split, (least, cap) in limits.items():
        for k, kind in enumerate(kinds):
            seed = _kind_seed(seeds[split], k)
            out.append(_Task("passes", split, kind, cap, seed, least))
    for split in EVAL_SPLITS:
        n = getattr(config, f"{split}_generated_per_kind")
        for k, kind in enumerate(kinds):
            out.append(
                _Task("generated", split, kind, n, _kind_seed(seeds[f"{split}_generated"], k))
            )
        out.append(_Task("nominal", split, NOMINAL, getattr(config, f"{split}_nominal"),
                         seeds[f"{split}_nominal"]))  # fmt: skip
    # The longest first, so that two processes finish together.
    return sorted(out, key=lambda t: t.what != "passes")


def _kind_seed(seed: int, kind_index: int) -> int:
    return int(np.random.SeedSequence([seed, kind_index, 23]).generate_state(1)[0] % 2**31)


def _run_task(task: _Task, policy_dir: str, config: DataConfig, work: str) -> Any:
    routes = config.routes or None
    if task.what == "replay":
        return build_replay_data(policy_dir, Path(work) / "replay-data", task.count, task.seed,
                                 config.routes)  # fmt: skip
    if task.what == "passes":
        return targeted_passes(
            policy_dir, task.kind, f"{task.split}-{task.kind}", min_kept=task.min_kept,
            max_passes=task.count, round_size=config.round_passes, seed=task.seed, routes=routes,
        )  # fmt: skip
    if not task.count:
        return ()
    from dtccl.generation.generator import generate_scenarios, split_specs

    return tuple(generate_scenarios(split_specs(task.kind, task.count, task.seed, routes)))


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def _run_all(tasks: list[_Task], policy_dir: str, config: DataConfig, work: Path, jobs: int,
             log: Log) -> dict[_Task, Any]:  # fmt: skip
    if jobs <= 1:
        out = {}
        for t in tasks:
            start = time.perf_counter()
            out[t] = _run_task(t, policy_dir, config, str(work))
            log(f"data: {_describe(t, out[t])} ({time.perf_counter() - start:.0f} s)")
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(
        min(jobs, len(tasks)), mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker, initargs=(1,),
    )  # fmt: skip
    with pool:
        futures = {pool.submit(_run_task, t, policy_dir, config, str(work)): t for t in tasks}
        out = {}
        for f in as_completed(futures):
            out[futures[f]] = f.result()
            log(f"data: {_describe(futures[f], out[futures[f]])}")
    return out


def _describe(task: _Task, result: Any) -> str:
    if isinstance(result, KindPasses):
        capped = ", capped" if result.capped else ""
        return (f"{task.split} passes {task.kind}: {result.passes} passes, {result.events} "
                f"events, {result.kept} kept{capped}")  # fmt: skip
    if task.what == "replay":
        return f"replay buffer: {task.count} expert samples"
    return f"{task.split} {task.what} {task.kind}: {task.count} scenes"


def prepare_experiment_data(
    policy_dir: str | Path,
    config: DataConfig,
    work: Path,
    *,
    progress: bool = False,
    log: Log = quiet,
    jobs: int = 1,
) -> ExperimentData:
    """The experiment's data (module docstring) for π_0 at ``policy_dir``, built in ``work``
    or reused from it. ``jobs`` worker processes (the same data for any number). Raises
    ``DataLayoutError`` for a work dir of an older layout."""
    from dtccl.fleet.fleet import policy_version

    del progress  # the pieces run in worker processes: the log line per piece is the progress
    work = Path(work)
    key = {"config": config.to_dict(), "policy_version": policy_version(policy_dir)}
    t0 = time.perf_counter()
    cached = load_cached_data(work, key)
    if cached is not None:
        replay = build_replay_data(policy_dir, work / "replay-data", config.replay_samples,
                                   config.seeds()["replay"], config.routes)  # fmt: skip
        log(f"data: reused {work} ({DATA_FILE} matches this configuration)")
        return dataclasses.replace(cached, replay_dir=replay)
    kinds = available_kinds(config)
    (work / DATA_FILE).unlink(missing_ok=True)  # a different configuration's files go first
    for sub in ("clips", "scenes"):
        shutil.rmtree(work / sub, ignore_errors=True)
    work.mkdir(parents=True, exist_ok=True)
    results = _run_all(_tasks(config, kinds), str(policy_dir), config, work, jobs, log)
    by = {(t.what, t.split, t.kind): r for t, r in results.items()}
    passes = {s: {k: by["passes", s, k] for k in kinds} for s in (TRAIN, VALIDATION, TEST)}
    clips = {s: [c for k in kinds for c in passes[s][k].clips] for s in passes}
    generated = {s: [sc for k in kinds for sc in by["generated", s, k]] for s in EVAL_SPLITS}
    nominal = {s: list(by["nominal", s, NOMINAL]) for s in EVAL_SPLITS}
    dropped = make_disjoint(clips, generated, nominal)
    doc = _save(work, key, clips, generated, nominal)
    data = _load(work, doc, key)  # the scenes as saved: a rerun reads exactly these
    summary = _summary(config, kinds, passes, data, dropped, key["policy_version"])
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    write_json_atomic(work / DATA_FILE, {**doc, "summary": summary})
    log(f"data: {json.dumps(summary['splits'])} ({summary['seconds']:.0f} s)")
    return dataclasses.replace(data, summary=summary, replay_dir=work / "replay-data")


def make_disjoint(
    clips: dict[str, list[ClipRecord]],
    generated: dict[str, list[Scenario]],
    nominal: dict[str, list[Scenario]],
) -> dict[str, int]:
    """Drop (in place) any scene whose source scene or content a previous split holds:
    train, then validation, then test; within a split clips, then generated, then nominal.
    Returns the count dropped per split."""
    from dtccl.world.digest import content_digest

    owner: dict[str, str] = {}
    dropped: dict[str, int] = {}

    def fresh(split: str, keys: Sequence[str]) -> bool:
        if any(owner.get(k, split) != split for k in keys):
            dropped[split] = dropped.get(split, 0) + 1
            return False
        owner.update(dict.fromkeys(keys, split))
        return True

    for split in (TRAIN, *EVAL_SPLITS):
        clips[split][:] = [
            c for c in clips[split]
            if fresh(split, (c.metadata.scenario_id, content_digest(c.scenario)))
        ]  # fmt: skip
        for scenes in (generated.get(split), nominal.get(split)):
            if scenes is not None:
                scenes[:] = [s for s in scenes if fresh(split, (s.id, content_digest(s)))]
    return dropped


def _scene_name(i: int) -> str:
    return f"{i:05d}.json"


def _save(work, key, clips, generated, nominal) -> dict[str, Any]:
    """The clips as MCAP, the scenes as JSON; the index that ``_load`` reads."""
    from dtccl.clips.writer import write_clip
    from dtccl.world.scenes.serialization import save_scenario

    index: dict[str, Any] = {"clips": {}, "scenes": {}}
    for split, records in clips.items():
        for r in records:
            write_clip(r, work / "clips" / split / f"{r.metadata.clip_id}.mcap")
        index["clips"][split] = [r.metadata.clip_id for r in records]
    for split in EVAL_SPLITS:
        scenes = [*generated[split], *nominal[split]]
        for i, sc in enumerate(scenes):
            save_scenario(sc, work / "scenes" / split / _scene_name(i))
        index["scenes"][split] = {"generated": len(generated[split]),
                                  "nominal": len(nominal[split])}  # fmt: skip
    return {"layout": DATA_LAYOUT, **key, **index}


def _load(work: Path, doc: dict[str, Any], key: dict[str, Any]) -> ExperimentData:
    from dtccl.clips import read_clip
    from dtccl.world.scenes.serialization import load_scenario

    clips = {s: tuple(read_clip(work / "clips" / s / f"{i}.mcap") for i in ids)
             for s, ids in doc["clips"].items()}  # fmt: skip
    sets = {}
    for split in EVAL_SPLITS:
        n_gen, n_nom = doc["scenes"][split]["generated"], doc["scenes"][split]["nominal"]
        scenes = [load_scenario(work / "scenes" / split / _scene_name(i))
                  for i in range(n_gen + n_nom)]  # fmt: skip
        kept = clips[split]
        dis = (*(r.scenario for r in kept), *scenes[:n_gen])
        dis_ids = (*(r.metadata.clip_id for r in kept), *(s.id for s in scenes[:n_gen]))
        sets[split] = EvalSets(
            dis, tuple(scenes[n_gen:]), dis_ids,
            sources={DISENGAGEMENT: (CLIP,) * len(kept) + (GENERATED,) * n_gen,
                     NOMINAL: (GENERATED,) * n_nom},
            ids={DISENGAGEMENT: dis_ids, NOMINAL: tuple(s.id for s in scenes[n_gen:])},
        )  # fmt: skip
    return ExperimentData(clips[TRAIN], sets[VALIDATION], sets[TEST], work / "replay-data",
                          dict(doc.get("summary", {})), clips[VALIDATION], clips[TEST])  # fmt: skip


def load_cached_data(work: Path, key: dict[str, Any]) -> ExperimentData | None:
    """The data saved in ``work`` by an earlier run with the same ``key`` (configuration and
    policy version), or None (none saved, another configuration, or a file is off: the data
    is built again). A ``data.json`` of an older layout raises ``DataLayoutError``."""
    from dtccl.clips import ClipError
    from dtccl.world.scenes.serialization import FormatError

    path = Path(work) / DATA_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    layout = doc.get("layout") if isinstance(doc, dict) else None
    if layout != DATA_LAYOUT:
        found = "has no 'layout' field" if layout is None else f"has layout {layout!r}"
        raise DataLayoutError(
            f"work dir {work}: {DATA_FILE} {found} (an older experiment's data: train/test "
            f"passes, no validation split); this version reads only layout {DATA_LAYOUT!r}. "
            f"Use another work dir, or delete {work} to build the data afresh"
        )
    if any(doc.get(k) != v for k, v in key.items()):
        return None
    try:
        return _load(Path(work), doc, key)
    except (OSError, ValueError, KeyError, ClipError, FormatError):
        return None  # anything off: build it again


def _summary(config, kinds, passes, data: ExperimentData, dropped, version) -> dict[str, Any]:
    def per_kind(items: Sequence[Any], kind_of: Callable[[Any], str]) -> dict[str, int]:
        out = dict.fromkeys(kinds, 0)
        for x in items:
            out[kind_of(x)] = out.get(kind_of(x), 0) + 1
        return out

    def eval_split(sets: EvalSets, kept: Sequence[ClipRecord]) -> dict[str, Any]:
        n = len(kept)
        return {
            "clips": per_kind(kept, lambda r: r.scenario.kind),
            "generated": per_kind(sets.disengagement[n:], lambda s: s.kind),
            "nominal": len(sets.nominal),
            "disengagement_scenes": len(sets.disengagement),
        }

    return {
        "layout": DATA_LAYOUT,
        "policy_version": version,
        "seeds": config.seeds(),
        "kinds": list(kinds),
        "passes": {s: {k: r.as_dict() for k, r in p.items()} for s, p in passes.items()},
        "capped": {s: [k for k, r in p.items() if r.capped] for s, p in passes.items()},
        "splits": {
            TRAIN: per_kind(data.train_clips, lambda r: r.scenario.kind),
            VALIDATION: eval_split(data.validation, data.validation_clips),
            TEST: eval_split(data.test, data.test_clips),
        },
        "dropped_duplicates": dropped,
        "sets": data.test.summary(),  # the reported split, as the table has always shown it
        "validation_sets": data.validation.summary(),
    }


def with_train_clips(data: ExperimentData, count: int | None, seed: int) -> ExperimentData:
    """``data`` training on a seeded sample of ``count`` of its kept train clips (in their
    sampled order; ``None`` or more than there are: all of them)."""
    import random

    if count is None or count >= len(data.train_clips):
        return data
    sample = random.Random(seed).sample(list(data.train_clips), count)
    return dataclasses.replace(data, train_clips=tuple(sample))


__all__ = [
    "CLIP",
    "DATA_FILE",
    "DATA_LAYOUT",
    "EVAL_SPLITS",
    "GENERATED",
    "TEST",
    "TRAIN",
    "VALIDATION",
    "DataConfig",
    "DataLayoutError",
    "ExperimentData",
    "SceneInfo",
    "available_kinds",
    "build_replay_data",
    "collect_clips",
    "load_cached_data",
    "make_disjoint",
    "nominal_set",
    "policy_passes",
    "prepare_experiment_data",
    "quick_data",
    "scene_infos",
    "with_train_clips",
]
