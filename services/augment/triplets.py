"""Triplets: (anchor, positive, negative) per used clip frame, for inspection and for training.

Two views of the same result:

- ``Triplet`` (one per frame, for people): the three ``Variant`` scenes as ``Scenario`` s
  (cropped to 2 s + now + 8 s, "now" at ``history_steps``; after "now" the ego's log holds
  the variant's plan), their plans, what the safety checker said and the operators'
  parameters. They render, save as scenario JSON and replay like any scenario.
- ``TripletBatch`` (all frames stacked, for the trainer): model-ready features of the three
  roles and the imitation targets of anchor and positive; written and read as one
  safetensors shard (``write_shard`` / ``read_shard``; atomic: temp file, fsync, rename).

What is a label and what a feature: the features (``FEATURE_KEYS``) are built by the
learned planner's ``FeatureBuilder`` from each variant's ``PlannerInput`` at "now" — the
past and present only. The targets (``TARGET_KEYS``) come from the plan: the human's plan
at the frame for the anchor, the expert's recovery for the positive. A negative's scene asks
for another action than the anchor's: where the expert's own plan in the negative scene
passes the safety checker it is the negative's **action label** (``negative_targets``,
``negative_labeled`` True); the paper's DTCCL uses negatives in the contrastive loss only,
DTCCL-plus also imitates the labelled ones.

Shapes (``N`` triplets; the rest as ``dtccl.planners.learned.batch_keys``):
``anchor[k]``, ``positive[k]``, ``negative[k]``: ``(N, ...)`` for ``k`` in ``FEATURE_KEYS``;
``anchor_targets[k]``, ``positive_targets[k]``, ``negative_targets[k]``: ``(N, ...)`` for
``k`` in ``TARGET_KEYS`` (a negative's row is zeros where ``negative_labeled (N,) bool`` is
False); ``frames (N,) int64``; ``clip_ids``, ``positive_ops``, ``negative_ops``: ``N``
strings.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.errors import DtcclError
from dtccl.geometry import FloatArray
from dtccl.planners.learned.batch_keys import (
    AGENT_FEATURES,
    AGENT_KIND,
    AGENT_MASK,
    EGO_STATE,
    FEATURE_KEYS,
    MAP_LIGHT,
    MAP_MASK,
    MAP_ON_ROUTE,
    MAP_POINTS,
    MAP_SPEED_LIMIT,
    MAP_TYPE,
    REF_MASK,
    REF_POINTS,
    TARGET_KEYS,
    TARGET_LON,
    TARGET_REF,
    TARGET_TRAJECTORY,
)
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.world.scenes.types import Scenario

_DEFAULT_LON_EDGES = ModelConfig().lon_bin_edges  # the shipped policy's mode bins

ANCHOR, POSITIVE, NEGATIVE = "anchor", "positive", "negative"
ROLES = (ANCHOR, POSITIVE, NEGATIVE)
SHARD_FORMAT = "dtccl-triplets"
SHARD_VERSION = 2  # 2: negative action labels; version-1 shards read as unlabelled


class ShardError(DtcclError, ValueError):
    """A triplet shard is missing, foreign, damaged or inconsistent."""


@dataclass(frozen=True)
class Variant:
    """One role of a triplet.

    - ``operator``: ``"none"`` for the anchor, else the operator's name
    - ``scenario``: the variant scene (``scenario.history_steps`` is "now")
    - ``plan (80, 3)``: world rear-axle poses from the variant's ego now: the imitation
      label (anchor: the human's plan; positive: the expert's recovery), or for a negative
      the candidate the checker judged (the anchor's plan, carried to a perturbed state)
    - ``check``: the safety checker's finding on ``plan`` (``SafetyReport.row``)
    - ``params``: the operator's parameters (JSON-ready); ``tries``: attempts it took
    """

    role: str
    operator: str
    scenario: Scenario
    plan: FloatArray
    check: Mapping[str, Any]
    params: Mapping[str, Any] = field(default_factory=dict)
    tries: int = 1

    def summary(self) -> dict[str, Any]:
        return {
            "operator": self.operator,
            "scenario_id": self.scenario.id,
            "tries": self.tries,
            "params": dict(self.params),
            "check": dict(self.check),
        }


@dataclass(frozen=True)
class Triplet:
    """The three variants of clip ``clip_id`` at clip frame ``frame`` (in ``[τ_a, t_d)``);
    ``index`` is its row in the ``TripletBatch`` made with it."""

    clip_id: str
    frame: int
    index: int
    anchor: Variant
    positive: Variant
    negative: Variant

    def variants(self) -> tuple[Variant, Variant, Variant]:
        return self.anchor, self.positive, self.negative

    def summary(self) -> dict[str, Any]:
        return {
            "frame": self.frame,
            "index": self.index,
            **{v.role: v.summary() for v in self.variants()},
        }


def feature_shapes(config: FeatureConfig) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Per-sample shape and dtype of each feature key (``batch_keys``) under ``config``."""
    na, h1, nm = config.max_agents, config.history_steps + 1, config.max_polylines
    f32, i64, b1 = np.dtype(np.float32), np.dtype(np.int64), np.dtype(bool)
    return {
        EGO_STATE: ((3,), f32),
        AGENT_FEATURES: ((na, h1, 9), f32),
        AGENT_KIND: ((na,), i64),
        AGENT_MASK: ((na,), b1),
        MAP_POINTS: ((nm, config.polyline_points, 8), f32),
        MAP_TYPE: ((nm,), i64),
        MAP_ON_ROUTE: ((nm,), i64),
        MAP_LIGHT: ((nm,), i64),
        MAP_SPEED_LIMIT: ((nm,), f32),
        MAP_MASK: ((nm,), b1),
        REF_POINTS: ((config.num_refs, config.ref_points, 8), f32),
        REF_MASK: ((config.num_refs,), b1),
    }


TARGET_SHAPES: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    TARGET_TRAJECTORY: ((TRAJECTORY_STEPS, 4), np.dtype(np.float32)),
    TARGET_REF: ((), np.dtype(np.int64)),
    TARGET_LON: ((), np.dtype(np.int64)),
}


def empty_arrays(shapes: Mapping[str, tuple[tuple[int, ...], np.dtype]]) -> dict[str, np.ndarray]:
    return {k: np.zeros((0, *shape), dtype=dtype) for k, (shape, dtype) in shapes.items()}


@dataclass(frozen=True)
class TripletBatch:
    """``N`` triplets as the trainer reads them (see the module docstring for shapes).

    The dicts are not copied: treat them as read-only. ``feature_config`` is the config the
    features were built with and ``lon_bin_edges`` the longitudinal mode bins of the targets
    (a trainer must refuse a batch built for another model).
    """

    feature_config: FeatureConfig
    anchor: Mapping[str, np.ndarray]
    positive: Mapping[str, np.ndarray]
    negative: Mapping[str, np.ndarray]
    anchor_targets: Mapping[str, np.ndarray]
    positive_targets: Mapping[str, np.ndarray]
    frames: np.ndarray
    clip_ids: tuple[str, ...]
    positive_ops: tuple[str, ...]
    negative_ops: tuple[str, ...]
    lon_bin_edges: tuple[float, ...] = _DEFAULT_LON_EDGES
    negative_targets: Mapping[str, np.ndarray] | None = None  # None: all unlabelled
    negative_labeled: np.ndarray | None = None  # (N,) bool; None: all False
    # (N,) bool: the negative asks for another action than the anchor's label (None: all
    # True, as shards of version 1 assumed)
    negative_distinct: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.clip_ids)
        if self.negative_targets is None:
            object.__setattr__(self, "negative_targets", _zero_targets(n))
        if self.negative_labeled is None:
            object.__setattr__(self, "negative_labeled", np.zeros(n, dtype=bool))
        if self.negative_distinct is None:
            object.__setattr__(self, "negative_distinct", np.ones(n, dtype=bool))
        for name in ("negative_labeled", "negative_distinct"):
            mask = np.asarray(getattr(self, name))
            if mask.shape != (n,) or mask.dtype != bool:
                raise ValueError(
                    f"TripletBatch.{name} is {mask.dtype} {mask.shape}, want bool ({n},)"
                )
        if np.shape(self.frames) != (n,):
            raise ValueError(f"TripletBatch.frames has shape {np.shape(self.frames)}, want ({n},)")
        for name in ("positive_ops", "negative_ops"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"TripletBatch.{name} has {len(getattr(self, name))} entries")
        feats = feature_shapes(self.feature_config)
        for role in ROLES:
            _check_arrays(f"{role}", getattr(self, role), feats, n)
        for role in ROLES:
            _check_arrays(f"{role}_targets", getattr(self, f"{role}_targets"), TARGET_SHAPES, n)

    def __len__(self) -> int:
        return len(self.clip_ids)

    def features(self, role: str) -> Mapping[str, np.ndarray]:
        if role not in ROLES:
            raise KeyError(f"unknown role {role!r}; roles {ROLES}")
        return getattr(self, role)

    @classmethod
    def empty(
        cls, feature_config: FeatureConfig, lon_bin_edges: tuple[float, ...] = _DEFAULT_LON_EDGES
    ) -> TripletBatch:
        feats = feature_shapes(feature_config)
        return cls(
            feature_config=feature_config,
            lon_bin_edges=tuple(lon_bin_edges),
            anchor=empty_arrays(feats),
            positive=empty_arrays(feats),
            negative=empty_arrays(feats),
            anchor_targets=empty_arrays(TARGET_SHAPES),
            positive_targets=empty_arrays(TARGET_SHAPES),
            frames=np.zeros(0, dtype=np.int64),
            clip_ids=(),
            positive_ops=(),
            negative_ops=(),
        )

    @classmethod
    def concat(cls, batches: Sequence[TripletBatch]) -> TripletBatch:
        """One batch of all ``batches`` (same feature config), in order."""
        if not batches:
            raise ValueError("TripletBatch.concat needs at least one batch")
        cfg = batches[0].feature_config
        if any(b.feature_config != cfg for b in batches):
            raise ValueError("TripletBatch.concat: batches built with different feature configs")
        edges = batches[0].lon_bin_edges
        if any(tuple(b.lon_bin_edges) != tuple(edges) for b in batches):
            raise ValueError("TripletBatch.concat: batches built with different lon_bin_edges")

        def cat(role: str) -> dict[str, np.ndarray]:
            first = getattr(batches[0], role)
            return {k: np.concatenate([getattr(b, role)[k] for b in batches]) for k in first}

        return cls(
            feature_config=cfg,
            lon_bin_edges=tuple(edges),
            anchor=cat(ANCHOR),
            positive=cat(POSITIVE),
            negative=cat(NEGATIVE),
            anchor_targets=cat("anchor_targets"),
            positive_targets=cat("positive_targets"),
            frames=np.concatenate([b.frames for b in batches]),
            clip_ids=tuple(x for b in batches for x in b.clip_ids),
            positive_ops=tuple(x for b in batches for x in b.positive_ops),
            negative_ops=tuple(x for b in batches for x in b.negative_ops),
            negative_targets=cat("negative_targets"),
            negative_labeled=np.concatenate([np.asarray(b.negative_labeled) for b in batches]),
            negative_distinct=np.concatenate([np.asarray(b.negative_distinct) for b in batches]),
        )


def _zero_targets(n: int) -> dict[str, np.ndarray]:
    return {k: np.zeros((n, *shape), dtype=dtype) for k, (shape, dtype) in TARGET_SHAPES.items()}


def _check_arrays(
    name: str,
    arrays: Mapping[str, np.ndarray],
    shapes: Mapping[str, tuple[tuple[int, ...], np.dtype]],
    n: int,
) -> None:
    if set(arrays) != set(shapes):
        raise ValueError(f"TripletBatch.{name} has keys {sorted(arrays)}, want {sorted(shapes)}")
    for key, (shape, dtype) in shapes.items():
        a = arrays[key]
        if a.shape != (n, *shape) or a.dtype != dtype:
            raise ValueError(
                f"TripletBatch.{name}[{key!r}] is {a.dtype} {a.shape}, want {dtype} {(n, *shape)}"
            )


# ---------------------------------------------------------------------------------------------
# Shards


def _groups() -> tuple[tuple[str, tuple[str, ...]], ...]:
    return (
        (ANCHOR, FEATURE_KEYS),
        (POSITIVE, FEATURE_KEYS),
        (NEGATIVE, FEATURE_KEYS),
        ("anchor_targets", TARGET_KEYS),
        ("positive_targets", TARGET_KEYS),
        ("negative_targets", TARGET_KEYS),
    )


def write_shard(batch: TripletBatch, path: str | os.PathLike[str]) -> Path:
    """Write ``batch`` as one safetensors file at ``path``, atomically; returns the path.

    Tensors are named ``<group>/<key>`` (groups: the three roles, ``anchor_targets``,
    ``positive_targets``) plus ``frames``; the strings and the feature config go into the
    file's metadata. A reader sees either the old file or the complete new one."""
    from safetensors.numpy import save_file

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, np.ndarray] = {
        "frames": np.ascontiguousarray(batch.frames),
        "negative_labeled": np.ascontiguousarray(batch.negative_labeled),
        "negative_distinct": np.ascontiguousarray(batch.negative_distinct),
    }
    for group, keys in _groups():
        arrays = getattr(batch, group)
        for key in keys:
            tensors[f"{group}/{key}"] = np.ascontiguousarray(arrays[key])
    metadata = {
        "format": SHARD_FORMAT,
        "format_version": str(SHARD_VERSION),
        "feature_config": json.dumps(batch.feature_config.to_dict(), sort_keys=True),
        "lon_bin_edges": json.dumps([float(x) for x in batch.lon_bin_edges]),
        "clip_ids": json.dumps(list(batch.clip_ids)),
        "positive_ops": json.dumps(list(batch.positive_ops)),
        "negative_ops": json.dumps(list(batch.negative_ops)),
    }
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=metadata)
        _fsync(tmp)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync(target.parent)
    return target


def read_shard(path: str | os.PathLike[str]) -> TripletBatch:
    """Read a shard written by ``write_shard``; ``ShardError`` names the file and the problem."""
    from safetensors import SafetensorError, safe_open

    source = Path(path)
    if not source.is_file():
        raise ShardError(f"{source}: no such shard")
    try:
        with safe_open(str(source), framework="numpy") as handle:
            meta = handle.metadata() or {}
            tensors = {k: handle.get_tensor(k) for k in handle.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError) as exc:
        raise ShardError(f"{source}: unreadable safetensors file: {exc}") from exc
    if meta.get("format") != SHARD_FORMAT:
        raise ShardError(f"{source}: format {meta.get('format')!r}, want {SHARD_FORMAT!r}")
    version = meta.get("format_version")
    if version not in ("1", str(SHARD_VERSION)):
        raise ShardError(f"{source}: format version {version!r} unsupported")
    try:
        cfg = FeatureConfig.from_dict(json.loads(meta["feature_config"]))
        edges = tuple(float(x) for x in json.loads(meta["lon_bin_edges"]))
        clip_ids, positive_ops, negative_ops = (
            tuple(json.loads(meta[k])) for k in ("clip_ids", "positive_ops", "negative_ops")
        )
        groups = {
            group: {key: tensors[f"{group}/{key}"] for key in keys}
            for group, keys in _groups()
            if version != "1" or group != "negative_targets"  # v1: no negative labels
        }
        return TripletBatch(
            feature_config=cfg,
            lon_bin_edges=edges,
            frames=tensors["frames"],
            negative_labeled=tensors.get("negative_labeled"),
            negative_distinct=tensors.get("negative_distinct"),
            anchor=groups[ANCHOR],
            positive=groups[POSITIVE],
            negative=groups[NEGATIVE],
            anchor_targets=groups["anchor_targets"],
            positive_targets=groups["positive_targets"],
            negative_targets=groups.get("negative_targets"),
            clip_ids=clip_ids,
            positive_ops=positive_ops,
            negative_ops=negative_ops,
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise ShardError(f"{source}: inconsistent shard: {exc}") from exc


def _fsync(path: str | os.PathLike[str]) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_variants(triplets: Sequence[Triplet], directory: str | os.PathLike[str]) -> list[Path]:
    """Each variant as scenario JSON (``dtccl.world.scenes.serialization``):
    ``<directory>/<clip>-f<frame>-<role>.json``; returns the paths."""
    from dtccl.world.scenes.serialization import save_scenario

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for t in triplets:
        for v in t.variants():
            paths.append(
                save_scenario(v.scenario, out / f"{t.clip_id}-f{t.frame:03d}-{v.role}.json")
            )
    return paths


__all__ = [
    "ANCHOR",
    "NEGATIVE",
    "POSITIVE",
    "ROLES",
    "SHARD_FORMAT",
    "SHARD_VERSION",
    "TARGET_SHAPES",
    "ShardError",
    "Triplet",
    "TripletBatch",
    "Variant",
    "feature_shapes",
    "read_shard",
    "save_variants",
    "write_shard",
]
