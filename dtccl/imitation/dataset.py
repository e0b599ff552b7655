"""The imitation dataset: the expert driving the routes, cut into (features, target) samples.

``build_dataset`` drives the expert over generated scenarios with the natural mix of the road
(hotspots rare, ``hotspot_fraction``) and writes a sharded, resumable training set::

    DIR/dataset.json            manifest: configs, plan, one entry per finished shard
    DIR/shard-00000.npz         features (float16 where lossless enough) + targets + tags

A shard is one chunk of ``scenarios_per_shard`` scenario specs. Samples are taken every
``frame_stride`` frames from the first frame with full history to the last one with a full
80-step future; the features are built from exactly what the planner would see at that frame
(``Simulator.reset(start_frame=t)`` + ``planner_input``, the future withheld), the target is
the expert's logged drive that followed. Shards are written to a temporary file and renamed,
so an interrupted build leaves only whole shards; re-running the same command skips them.
The validation split is scenario-disjoint: every ``val_every``-th shard.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.atomic import atomic_file, write_json_atomic
from dtccl.errors import UserFacingError
from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.config import ConfigError, FeatureConfig, ModelConfig
from dtccl.world.routes.types import NOMINAL, SCENARIO_KINDS

MANIFEST = "dataset.json"
FORMAT_VERSION = 1
# Stored as float16 (halves the set; positions stay within ~5 cm inside the 100 m radius).
_HALF_KEYS = (bk.AGENT_FEATURES, bk.MAP_POINTS, bk.REF_POINTS)
_SMALL_INT_KEYS = (
    bk.AGENT_KIND,
    bk.MAP_TYPE,
    bk.MAP_ON_ROUTE,
    bk.MAP_LIGHT,
    bk.TARGET_REF,
    bk.TARGET_LON,
)


class DatasetError(UserFacingError, ValueError):
    """A dataset directory is missing, corrupt, or was built with another configuration."""


@dataclass(frozen=True)
class DatasetConfig:
    """What ``build_dataset`` generates (deterministic in ``seed``)."""

    samples: int = 100_000
    hotspot_fraction: float = 0.04  # "a few percent", as in real operation
    seed: int = 0
    frame_stride: int = 2
    scenarios_per_shard: int = 64
    routes: tuple[str, ...] = ()  # empty: every route
    val_every: int = 20  # every 20th shard is validation (5 %)

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ConfigError(f"DatasetConfig.samples must be ≥ 1, got {self.samples}")
        if not 0.0 <= self.hotspot_fraction <= 1.0:
            raise ConfigError(
                f"DatasetConfig.hotspot_fraction must be in [0, 1], got {self.hotspot_fraction}"
            )
        if self.frame_stride < 1 or self.scenarios_per_shard < 1 or self.val_every < 2:
            raise ConfigError("DatasetConfig: frame_stride, scenarios_per_shard ≥ 1, val_every ≥ 2")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def sample_frames(num_frames: int, history_steps: int, stride: int) -> np.ndarray:
    """Frames with full history and a full 80-step logged future."""
    last = num_frames - 1 - TRAJECTORY_STEPS
    if last < history_steps:
        raise ValueError(f"{num_frames} frames leave no sample with 80 future steps")
    return np.arange(history_steps, last + 1, stride)


def plan_specs(config: DatasetConfig, samples_per_scenario: int) -> list:
    """Scenario specs for ``config``: nominal and hotspot mixed, shuffled under the seed."""
    from dtccl.generation.generator import split_specs

    n_scen = math.ceil(config.samples / samples_per_scenario)
    n_hot = round(n_scen * config.hotspot_fraction)
    routes = list(config.routes) or None
    specs = []
    if n_scen - n_hot:
        specs += split_specs(NOMINAL, n_scen - n_hot, config.seed, routes)
    if n_hot:
        specs += split_specs("hotspot", n_hot, config.seed + 1, routes)
    order = np.random.default_rng(config.seed).permutation(len(specs))
    return [specs[i] for i in order]


def featurize_scenarios(
    scenarios: Sequence, frames: np.ndarray, feature_config: FeatureConfig, lon_bin_edges
) -> dict[str, np.ndarray]:
    """Features + targets at each of ``frames`` for every scenario, concatenated over frames.

    Sample order: frame-major (all scenarios at ``frames[0]``, then ``frames[1]`` …).
    """
    from dtccl.planners.learned.features import FeatureBuilder
    from dtccl.planners.learned.targets import build_targets
    from dtccl.sim.batch import batch_scenarios
    from dtccl.sim.simulator import Simulator

    sim = Simulator()
    builder = FeatureBuilder(feature_config)
    batch = batch_scenarios(list(scenarios))
    parts: list[dict[str, np.ndarray]] = []
    for t in frames:
        state = sim.reset(batch, start_frame=int(t))
        inputs = sim.planner_input(state)
        feats = builder.build(inputs)
        future = batch.ego_log[:, t + 1 : t + 1 + TRAJECTORY_STEPS]
        targets = build_targets(future, inputs.ego, feats, lon_bin_edges)
        parts.append({**feats, **targets})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _storage(key: str, value: np.ndarray) -> np.ndarray:
    """Compact on-disk dtype: float16 features, int8 categories (to_tensors widens them)."""
    if key in _HALF_KEYS:
        return value.astype(np.float16)
    if key in _SMALL_INT_KEYS:
        return value.astype(np.int8)
    return value


def _shard_name(i: int) -> str:
    return f"shard-{i:05d}.npz"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_shard(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with atomic_file(path) as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy's stub: a kwarg may be allow_pickle


def manifest_header(
    config: DatasetConfig, feature_config: FeatureConfig, model_config: ModelConfig, n: int
) -> dict:
    """The manifest's fields that say how ``n`` shards were made (builders: build and DAgger)."""
    header = {
        "format_version": FORMAT_VERSION,
        "dataset": config.to_dict(),
        "features": feature_config.to_dict(),
        "lon_bin_edges": list(model_config.lon_bin_edges),
        "num_shards": n,
    }
    return json.loads(json.dumps(header))  # tuples -> lists, as read back from the manifest


def build_dataset(
    out: str | Path,
    config: DatasetConfig = DatasetConfig(),
    feature_config: FeatureConfig = FeatureConfig(),
    model_config: ModelConfig = ModelConfig(),
    *,
    workers: int = 1,
    progress: bool = False,
) -> dict:
    """Build (or resume building) the dataset in ``out``; returns the manifest.

    ``workers`` > 1 builds shards in that many processes; the result is identical.
    """
    from dtccl.generation.generator import GeneratorConfig

    gen = GeneratorConfig()
    frames = sample_frames(gen.num_frames, gen.history_steps, config.frame_stride)
    specs = plan_specs(config, len(frames))
    chunks = chunk_specs(specs, config)
    header = manifest_header(config, feature_config, model_config, len(chunks))
    return run_shards(
        Path(out),
        header,
        chunks,
        _build_shard,
        (config, feature_config, model_config, frames),
        workers=workers,
        desc="dataset (scenarios)" if progress else None,
    )


def chunk_specs(specs: list, config: DatasetConfig) -> list[list]:
    """Specs cut into shards of ``config.scenarios_per_shard``."""
    per = config.scenarios_per_shard
    return [specs[i : i + per] for i in range(0, len(specs), per)]


def run_shards(
    out: Path,
    header: dict,
    chunks: list[list],
    worker,
    args: tuple,
    *,
    workers: int = 1,
    desc: str | None = None,
) -> dict:
    """Build every shard of ``chunks`` not yet in ``out`` with ``worker((out, i, chunk, *args))``
    (which writes shard ``i`` and returns its manifest entry), in ``workers`` processes, the
    manifest rewritten after each; returns the manifest. A directory whose manifest header
    differs from ``header`` is refused, so a resumed build never mixes configurations."""
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / MANIFEST
    shards: dict[str, dict] = {}
    if manifest_path.exists():
        old = read_manifest(out)
        if {k: old.get(k) for k in header} != header:
            raise DatasetError(
                f"{manifest_path}: built with another configuration; use a new directory"
            )
        shards = {s["file"]: s for s in old["shards"]}
    todo = [
        (i, chunk)
        for i, chunk in enumerate(chunks)
        if not (_shard_name(i) in shards and (out / _shard_name(i)).exists())
    ]
    bar = None
    if desc is not None:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(c) for c in chunks), desc=desc, unit="scenario")
        bar.update(bar.total - sum(len(c) for _, c in todo))
    jobs = [(out, i, chunk, *args) for i, chunk in todo]

    def done(entry: dict) -> None:
        shards[entry["file"]] = entry
        write_json_atomic(manifest_path, {**header, "shards": _sorted(shards)})
        if bar is not None:
            bar.update(len(entry["scenarios"]))

    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: a forked child would inherit the parent's torch / BLAS threads.
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            for entry in pool.map(worker, jobs):
                done(entry)
    else:
        for job in jobs:
            done(worker(job))
    if bar is not None:
        bar.close()
    doc = {**header, "shards": _sorted(shards)}
    if not manifest_path.exists():  # no shard to build; otherwise ``done`` wrote it last
        # A complete build is only read: several processes may open it at once (the
        # experiment's variant workers do).
        write_json_atomic(manifest_path, doc)
    return doc


def _sorted(shards: dict[str, dict]) -> list[dict]:
    return [shards[k] for k in sorted(shards)]


def write_shard(
    out: Path,
    i: int,
    config: DatasetConfig,
    scenarios: Sequence,
    arrays: dict[str, np.ndarray],
    frames: Sequence[int],
) -> dict:
    """Write shard ``i``: ``arrays`` frame-major (all scenarios at ``frames[0]``, then
    ``frames[1]`` …) in storage dtypes plus the kind / scenario / frame tags; returns its
    manifest entry."""
    stored = {k: _storage(k, v) for k, v in arrays.items()}
    kinds = np.array([SCENARIO_KINDS.index(s.kind) for s in scenarios], np.int8)
    stored["kind"] = np.tile(kinds, len(frames))
    stored["scenario"] = np.tile(np.arange(len(scenarios), dtype=np.int32), len(frames))
    stored["frame"] = np.repeat(np.asarray(frames, np.int16), len(scenarios))
    name = _shard_name(i)
    _write_shard(out / name, stored)
    return {
        "file": name,
        "samples": len(stored["kind"]),
        "scenarios": [s.id for s in scenarios],
        "hotspot_samples": int(np.sum(stored["kind"] != 0)),
        "split": "val" if i % config.val_every == config.val_every - 1 else "train",
        "sha256": _sha256(out / name),
    }


def _build_shard(job: tuple) -> dict:
    """Generate one chunk of scenarios, featurize it and write its shard; the manifest entry."""
    from dtccl.generation.generator import generate_scenarios

    out, i, chunk, config, feature_config, model_config, frames = job
    scenarios = generate_scenarios(chunk, batch_size=len(chunk))
    arrays = featurize_scenarios(scenarios, frames, feature_config, model_config.lon_bin_edges)
    return write_shard(out, i, config, scenarios, arrays, frames)


def read_manifest(directory: Path) -> dict:
    """A built dataset's manifest; ``DatasetError`` naming the file if absent or unreadable."""
    path = directory / MANIFEST
    if not path.exists():
        raise DatasetError(f"{path}: no dataset manifest (run `dtccl dataset build` first)")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from exc
    if doc.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: format_version {doc.get('format_version')!r}, want 1")
    return doc


def dataset_summary(manifest: dict) -> dict:
    shards = manifest["shards"]
    total = sum(s["samples"] for s in shards)
    hot = sum(s["hotspot_samples"] for s in shards)
    return {
        "shards": len(shards),
        "shards_planned": manifest["num_shards"],
        "samples": total,
        "train_samples": sum(s["samples"] for s in shards if s["split"] == "train"),
        "val_samples": sum(s["samples"] for s in shards if s["split"] == "val"),
        "scenarios": sum(len(s["scenarios"]) for s in shards),
        "hotspot_fraction": hot / total if total else 0.0,
    }


@dataclass(frozen=True)
class LoadedDataset:
    """All samples of a split in memory (float16 features stay float16 until batched)."""

    arrays: dict[str, np.ndarray]
    feature_config: FeatureConfig
    lon_bin_edges: tuple[float, ...]

    @property
    def num_samples(self) -> int:
        return len(self.arrays[bk.TARGET_TRAJECTORY])

    def batches(
        self, batch_size: int, rng: np.random.Generator | None, drop_last: bool = False
    ) -> Iterator[dict[str, np.ndarray]]:
        """Batches in random order under ``rng`` (sequential when ``rng`` is None)."""
        n = self.num_samples
        order = rng.permutation(n) if rng is not None else np.arange(n)
        stop = n - (n % batch_size) if drop_last else n
        for i in range(0, stop, batch_size):
            idx = np.sort(order[i : i + batch_size])  # sorted gathers are cache friendly
            yield {k: self.arrays[k][idx] for k in (*bk.FEATURE_KEYS, *bk.TARGET_KEYS, "kind")}


def load_dataset(directory: str | Path, split: str, *, verify: bool = False) -> LoadedDataset:
    """Load the ``train`` or ``val`` shards of a built dataset into memory."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if split not in ("train", "val", "all"):
        raise DatasetError(f"unknown split {split!r}; use train, val or all")
    shards = [s for s in manifest["shards"] if split == "all" or s["split"] == split]
    if not shards:
        raise DatasetError(f"{directory}: no {split} shards (build more samples)")
    parts: list[dict[str, np.ndarray]] = []
    for s in shards:
        path = directory / s["file"]
        if not path.exists():
            raise DatasetError(f"{path}: shard listed in the manifest is missing")
        if verify and _sha256(path) != s["sha256"]:
            raise DatasetError(f"{path}: sha256 does not match the manifest (corrupt shard)")
        try:
            with np.load(path) as z:
                parts.append({k: z[k] for k in z.files})
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{path}: cannot read shard ({exc})") from exc
        missing = [k for k in (*bk.FEATURE_KEYS, *bk.TARGET_KEYS) if k not in parts[-1]]
        if missing:
            raise DatasetError(f"{path}: shard lacks {missing}")
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    try:
        feature_config = FeatureConfig.from_dict(manifest["features"])
    except ConfigError as exc:
        raise DatasetError(f"{directory / MANIFEST}: {exc}") from exc
    return LoadedDataset(arrays, feature_config, tuple(manifest["lon_bin_edges"]))


def union_datasets(dirs: Sequence[Path], split: str) -> LoadedDataset:
    """The ``split`` of every directory, concatenated; a directory too small to have a
    validation shard contributes to training only (at least one must have one)."""
    parts, used = [], []
    for d in dirs:
        try:
            parts.append(load_dataset(d, split))
            used.append(d)
        except DatasetError as exc:
            if split != "val" or "no val shards" not in str(exc):
                raise
    if not parts:
        raise DatasetError(f"{dirs[0]}: none of {len(dirs)} dataset(s) has {split} shards")
    dirs = used
    for d, p in zip(dirs[1:], parts[1:], strict=True):
        if p.feature_config != parts[0].feature_config or p.lon_bin_edges != parts[0].lon_bin_edges:
            raise ConfigError(f"{d}: built with other features than {dirs[0]}")
    if len(parts) == 1:
        return parts[0]
    keys = set.intersection(*(set(p.arrays) for p in parts))
    arrays = {k: np.concatenate([p.arrays[k] for p in parts]) for k in keys}
    return dataclasses.replace(parts[0], arrays=arrays)
