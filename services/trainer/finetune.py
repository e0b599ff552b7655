"""Continual fine-tuning of π_t on disengagement triplets → the candidate π_{t+1}.

One entry point, three methods on the same budget (``steps`` optimiser steps of
``batch_size`` triplets, the same replay samples per step):

- ``direct-il``: imitation on the anchors (the human's corrective actions) only;
- ``augmented-il``: imitation on anchors and positives;
- ``dtccl``: ``w1 · L_BC(anchor + positive) + w2 · L_CL(anchor, positive, negative)
  + w3 · L_stab`` with the 3N scenes of a step encoded in one forward pass.

Every method mixes ``round(replay_ratio · batch_size)`` samples of the pretraining data
into each step's imitation term (a replay buffer); ``dtccl`` also distils π_t on them.
Optimiser and schedule are pretraining's (``pretrain.lr_factor``, AdamW, gradient clip).
Deterministic under ``seed``. A non-finite loss or gradient stops the run with
``FloatingPointError`` before anything is written: π_t stays the policy. Output::

    OUT/candidate/     π_{t+1}: model.safetensors + config.json (``save_checkpoint``)
    OUT/metrics.json   per-step loss terms, the config, inputs and timings
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dtccl.planners.learned import batch_keys as K
from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint, save_checkpoint
from dtccl.planners.learned.config import ConfigError
from dtccl.planners.learned.dataset import DatasetError, LoadedDataset, write_json_atomic
from dtccl.planners.learned.model import PlutoModel
from dtccl.planners.learned.tensors import to_tensors
from services.augment.triplets import ShardError, TripletBatch, read_shard
from services.trainer import losses
from services.trainer.pretrain import adamw, lr_factor, union_datasets

METHODS = ("direct-il", "augmented-il", "dtccl")
CANDIDATE_DIR = "candidate"
METRICS_FILE = "metrics.json"


class FinetuneError(ValueError):
    """The fine-tuning inputs are unusable (no / too few triplets, mismatched features ...)."""


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning configuration; validates itself (``ConfigError``).

    ``steps`` and ``batch_size`` (triplets per step, capped at the number of triplets) are
    the budget, the same for every method; ``max_epochs`` (None: no cap) caps it at that
    many passes over the triplets, ``ceil(max_epochs · triplets / batch)`` steps, so that a
    small round (a handful of clips) is not drilled hundreds of times over the same anchors;
    ``replay_ratio``: replayed pretraining samples per step as a fraction of ``batch_size``;
    ``stab_l2``: weight of the L2 weight penalty inside ``L_stab``; ``min_triplets``: fewer
    triplets is an error.
    """

    method: str = "dtccl"
    w1: float = 1.0
    w2: float = 1.0
    w3: float = 1.0
    tau: float = 0.1
    replay_ratio: float = 1.0
    stab_l2: float = 0.0
    steps: int = 200
    batch_size: int = 32
    max_epochs: float | None = None
    lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup_fraction: float = 0.05
    min_lr: float = 1e-6
    grad_clip: float = 5.0
    seed: int = 0
    min_triplets: int = 4
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"FinetuneConfig.method {self.method!r} not in {METHODS}")
        for name in ("w1", "w2", "w3", "replay_ratio", "stab_l2", "weight_decay", "min_lr"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"FinetuneConfig.{name} must be finite and >= 0, got {v!r}")
        try:
            losses.check_tau(self.tau)
        except ValueError as exc:
            raise ConfigError(f"FinetuneConfig: {exc}") from exc
        for name in ("steps", "batch_size", "min_triplets"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"FinetuneConfig.{name} must be an integer >= 1, got {v!r}")
        if not (self.lr > 0 and self.grad_clip > 0 and math.isfinite(self.lr)):
            raise ConfigError("FinetuneConfig: lr and grad_clip must be > 0")
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise ConfigError("FinetuneConfig.warmup_fraction must be in [0, 1)")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"FinetuneConfig.seed must be an integer >= 0, got {self.seed!r}")
        if self.max_epochs is not None and not (
            isinstance(self.max_epochs, int | float)
            and math.isfinite(self.max_epochs)
            and self.max_epochs > 0
        ):
            raise ConfigError(f"FinetuneConfig.max_epochs must be > 0, got {self.max_epochs!r}")
        if self.threads is not None and self.threads < 1:
            raise ConfigError("FinetuneConfig.threads must be >= 1 or None")
        if self.method == "dtccl" and self.w1 + self.w2 + self.w3 == 0:
            raise ConfigError("FinetuneConfig: dtccl needs w1, w2 or w3 > 0")
        if self.method == "dtccl" and self.w3 > 0 and self.replay_ratio == 0 and not self.stab_l2:
            raise ConfigError(
                "FinetuneConfig: w3 > 0 but L_stab has nothing to act on "
                "(replay_ratio = 0 and stab_l2 = 0)"
            )

    def steps_for(self, triplets: int) -> int:
        """The steps a run on ``triplets`` triplets takes: ``steps``, capped by ``max_epochs``."""
        if self.max_epochs is None:
            return self.steps
        per_step = min(self.batch_size, triplets)
        return max(1, min(self.steps, math.ceil(self.max_epochs * triplets / per_step)))

    def replay_per_step(self, triplets_per_step: int) -> int:
        return round(self.replay_ratio * triplets_per_step)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class FinetuneResult:
    """``candidate``: the checkpoint dir of π_{t+1}; ``metrics``: what metrics.json holds."""

    candidate: Path
    metrics_path: Path
    metrics: dict[str, Any]


# ---------------------------------------------------------------------------------------------
# Inputs


def load_triplets(
    shards: Sequence[str | Path],
    policy_features,
    policy_lon_bin_edges: Sequence[float] | None = None,
) -> TripletBatch:
    """All shards as one ``TripletBatch``; ``FinetuneError`` for none / a foreign config or
    other mode bins than the policy's."""
    if not shards:
        raise FinetuneError("finetune: no triplet shards given")
    batches = []
    for path in shards:
        try:
            batch = read_shard(path)
        except ShardError as exc:
            raise FinetuneError(str(exc)) from exc
        if batch.feature_config != policy_features:
            raise FinetuneError(
                f"{path}: triplets built with {batch.feature_config}, the policy reads "
                f"{policy_features} (augment with --policy)"
            )
        if policy_lon_bin_edges is not None and tuple(batch.lon_bin_edges) != tuple(
            policy_lon_bin_edges
        ):
            raise FinetuneError(
                f"{path}: targets use lon_bin_edges {tuple(batch.lon_bin_edges)}, the policy "
                f"{tuple(policy_lon_bin_edges)} (augment with --policy)"
            )
        batches.append(batch)
    return TripletBatch.concat(batches)


def _check_targets(name: str, features: Mapping, targets: Mapping, model: PlutoModel) -> None:
    traj = targets[K.TARGET_TRAJECTORY]
    if not np.isfinite(traj).all():
        raise FinetuneError(f"finetune: {name} targets hold NaN / inf")
    ref, lon = targets[K.TARGET_REF], targets[K.TARGET_LON]
    if ((ref < 0) | (ref >= model.num_refs) | (lon < 0) | (lon >= model.num_modes)).any():
        raise FinetuneError(
            f"finetune: {name} target modes out of range (R = {model.num_refs}, "
            f"M = {model.num_modes}): triplets made for another policy?"
        )
    rows = np.arange(len(ref))
    if not features[K.REF_MASK][rows, ref].all():
        raise FinetuneError(f"finetune: {name} targets point at invalid reference lines")


def _load_replay(dirs: Sequence[str | Path], model: PlutoModel) -> LoadedDataset:
    try:
        data = union_datasets([Path(d) for d in dirs], "train")
    except DatasetError as exc:
        raise FinetuneError(f"finetune: replay data: {exc}") from exc
    if data.feature_config != model.feature_config:
        raise FinetuneError(f"{dirs[0]}: replay data built with other features than the policy")
    if tuple(data.lon_bin_edges) != tuple(model.model_config.lon_bin_edges):
        raise FinetuneError(
            f"{dirs[0]}: replay targets use lon_bin_edges {data.lon_bin_edges}, the policy "
            f"{model.model_config.lon_bin_edges}"
        )
    return data


class _Cycler:
    """Deterministic epoch-wise shuffles of ``n`` indices, ``k`` at a time (wrapping)."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.n, self.rng = n, rng
        self.order = rng.permutation(n)
        self.pos = 0

    def take(self, k: int) -> np.ndarray:
        out = []
        while k > 0:
            if self.pos >= self.n:
                self.order, self.pos = self.rng.permutation(self.n), 0
            chunk = self.order[self.pos : self.pos + k]
            out.append(chunk)
            self.pos += len(chunk)
            k -= len(chunk)
        return np.sort(np.concatenate(out))


def _rows(arrays: Mapping[str, np.ndarray], idx: np.ndarray, keys) -> dict[str, np.ndarray]:
    return {k: arrays[k][idx] for k in keys}


def _cat(parts: Sequence[Mapping[str, Tensor]], keys) -> dict[str, Tensor]:
    return {k: torch.cat([p[k] for p in parts]) for k in keys}


# ---------------------------------------------------------------------------------------------
# One step


def _step_loss(
    model: PlutoModel,
    teacher: PlutoModel,
    reference: Mapping[str, Tensor],
    config: FinetuneConfig,
    parts: dict[str, dict[str, Tensor]],
) -> tuple[Tensor, dict[str, float]]:
    """The step's loss from its parts (``anchor``, ``positive``, ``negative``, ``replay``;
    anchor / positive / replay with targets), all encoded in one forward pass."""
    fk, tk = K.FEATURE_KEYS, K.TARGET_KEYS
    use_pos = config.method != "direct-il"
    use_cl = config.method == "dtccl" and config.w2 > 0
    imitation = ["anchor", *(["positive"] if use_pos else []), "replay"]
    imitation = [p for p in imitation if p in parts]
    order = imitation + (["negative"] if use_cl else [])
    sizes = [len(parts[p][K.EGO_STATE]) for p in order]
    bounds = dict(
        zip(order, zip(np.cumsum([0, *sizes[:-1]]), np.cumsum(sizes), strict=True), strict=True)
    )
    features = _cat([parts[p] for p in order], fk)
    encoding = model.encode(features)
    n_imit = int(sum(len(parts[p][K.EGO_STATE]) for p in imitation))
    decoded = {**{k: v[:n_imit] for k, v in features.items()}}
    modes = model.decode(decoded, losses.slice_encoding(encoding, 0, n_imit))

    terms: dict[str, float] = {}
    dis = [p for p in imitation if p != "replay"]
    a0, a1 = bounds[dis[0]][0], bounds[dis[-1]][1]
    dis_batch = {**{k: v[a0:a1] for k, v in features.items()}, **_cat([parts[p] for p in dis], tk)}
    l_dis, t_dis = losses.bc_loss(model, dis_batch, losses.slice_modes(modes, a0, a1))
    terms.update(bc=t_dis["loss"], bc_ade=t_dis["ade"])
    l_imit, n_dis = l_dis, a1 - a0
    replay_batch = None
    if "replay" in parts:
        r0, r1 = bounds["replay"]
        replay_batch = {**{k: v[r0:r1] for k, v in features.items()}, **parts["replay"]}
        replay_modes = losses.slice_modes(modes, r0, r1)
        l_rep, t_rep = losses.bc_loss(model, replay_batch, replay_modes)
        terms.update(bc_replay=t_rep["loss"])
        l_imit = (n_dis * l_dis + (r1 - r0) * l_rep) / (n_dis + r1 - r0)
    terms["imitation"] = float(l_imit.detach())
    if config.method != "dtccl":
        return l_imit, terms

    loss = config.w1 * l_imit
    if use_cl:
        z = model.project(encoding.ego)
        za, zp, zn = (z[slice(*bounds[p])] for p in ("anchor", "positive", "negative"))
        l_cl = losses.infonce_triplet(za, zp, zn, config.tau)
        with torch.no_grad():
            s_pos, s_neg = losses.triplet_similarities(za, zp, zn)
        loss = loss + config.w2 * l_cl
        terms.update(
            cl=float(l_cl.detach()),
            cl_accuracy=float((s_pos > s_neg).float().mean()),
            sim_pos=float(s_pos.mean()),
            sim_neg=float(s_neg.mean()),
        )
    if config.w3 > 0:
        stab_modes = None if replay_batch is None else replay_modes
        stab_batch = None
        if replay_batch is not None:
            stab_batch = {k: replay_batch[k] for k in fk}
        l_stab, t_stab = losses.stability_loss(
            model, teacher, stab_batch, student_modes=stab_modes, l2=config.stab_l2,
            reference=reference,
        )  # fmt: skip
        loss = loss + config.w3 * l_stab
        terms.update(t_stab)
    return loss, terms


# ---------------------------------------------------------------------------------------------
# Entry point


def finetune(
    policy_dir: str | Path,
    triplet_shards: Sequence[str | Path],
    replay_data_dirs: Sequence[str | Path],
    out_dir: str | Path,
    config: FinetuneConfig = FinetuneConfig(),
    *,
    command: str = "",
) -> FinetuneResult:
    """Fine-tune the policy at ``policy_dir`` (π_t) into ``OUT/candidate`` (π_{t+1}).

    Raises ``FinetuneError`` for unusable inputs (no shards, fewer than ``min_triplets``
    triplets, features / modes of another policy, replay needed but missing),
    ``FileExistsError`` if ``out_dir`` is not empty, ``FloatingPointError`` on a non-finite
    loss or gradient (nothing written).
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: not empty")
    prev_threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        return _finetune(Path(policy_dir), triplet_shards, replay_data_dirs, out, config, command)
    finally:
        torch.set_num_threads(prev_threads)


def _finetune(
    policy_dir: Path,
    triplet_shards: Sequence[str | Path],
    replay_dirs: Sequence[str | Path],
    out: Path,
    config: FinetuneConfig,
    command: str,
) -> FinetuneResult:
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    t_start = time.perf_counter()
    torch.manual_seed(config.seed)
    model, feature_config, model_config, meta = load_checkpoint(policy_dir, map_location=device)
    teacher, _, _, _ = load_checkpoint(policy_dir, map_location=device)
    teacher.eval().requires_grad_(False)
    reference = {n: p.detach().clone() for n, p in teacher.named_parameters()}

    triplets = load_triplets(triplet_shards, feature_config, model_config.lon_bin_edges)
    n_trip = len(triplets)
    if n_trip < config.min_triplets:
        raise FinetuneError(
            f"finetune: {n_trip} triplet(s) in {len(triplet_shards)} shard(s), fewer than "
            f"min_triplets = {config.min_triplets}"
        )
    _check_targets("anchor", triplets.anchor, triplets.anchor_targets, model)
    if config.method != "direct-il":
        _check_targets("positive", triplets.positive, triplets.positive_targets, model)
    per_step = min(config.batch_size, n_trip)
    n_replay = config.replay_per_step(per_step)
    replay = None
    if n_replay > 0:
        if not replay_dirs:
            raise FinetuneError(
                f"finetune: replay_ratio = {config.replay_ratio} but no replay data given"
            )
        replay = _load_replay(replay_dirs, model)

    trip_t = {
        "anchor": to_tensors({**triplets.anchor, **triplets.anchor_targets}, device),
        "positive": to_tensors({**triplets.positive, **triplets.positive_targets}, device),
        "negative": to_tensors(dict(triplets.negative), device),
    }
    wanted = {"direct-il": ("anchor",), "augmented-il": ("anchor", "positive")}.get(
        config.method, ("anchor", "positive", "negative")
    )
    rng = np.random.default_rng([config.seed, 11])
    trip_cycle = _Cycler(n_trip, rng)
    replay_cycle = _Cycler(replay.num_samples, rng) if replay is not None else None

    optimizer = adamw(model, config.lr, config.weight_decay)
    steps = config.steps_for(n_trip)
    warmup = int(config.warmup_fraction * steps)
    min_ratio = config.min_lr / config.lr
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, steps, warmup, min_ratio)
    )
    history: list[dict[str, Any]] = []
    model.train()
    t0 = time.perf_counter()
    for step in range(steps):
        idx = torch.from_numpy(trip_cycle.take(per_step)).to(device)
        parts = {role: {k: v[idx] for k, v in trip_t[role].items()} for role in wanted}
        if replay_cycle is not None:
            ridx = replay_cycle.take(n_replay)
            keys = (*K.FEATURE_KEYS, *K.TARGET_KEYS)
            parts["replay"] = to_tensors(_rows(replay.arrays, ridx, keys), device)
        try:
            loss, terms = _step_loss(model, teacher, reference, config, parts)
        except FloatingPointError as exc:
            raise FloatingPointError(
                f"finetune step {step}: {exc}; stopped, no checkpoint written ({policy_dir} "
                "stays the policy)"
            ) from exc
        value = float(loss.detach())
        if not math.isfinite(value):
            bad = {k: v for k, v in terms.items() if not math.isfinite(v)}
            raise FloatingPointError(
                f"finetune step {step}: loss is {value} (non-finite terms {bad}); stopped, "
                f"no checkpoint written ({policy_dir} stays the policy)"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip))
        if not math.isfinite(grad_norm):
            raise FloatingPointError(
                f"finetune step {step}: gradient norm is {grad_norm}; stopped, no checkpoint "
                f"written ({policy_dir} stays the policy)"
            )
        optimizer.step()
        history.append(
            {"step": step + 1, "loss": value, **terms, "grad_norm": grad_norm,
             "lr": scheduler.get_last_lr()[0]}
        )  # fmt: skip
        scheduler.step()
    seconds = time.perf_counter() - t0

    samples = steps * (per_step * len(wanted) + n_replay)
    metrics: dict[str, Any] = {
        "command": command,
        "method": config.method,
        "finetune": config.to_dict(),
        "policy": str(policy_dir),
        "policy_sha256": checkpoint_sha256(policy_dir),
        "policy_version": meta.get("extra", {}).get("version"),
        "triplet_shards": [str(s) for s in triplet_shards],
        "triplets": n_trip,
        "triplets_per_step": per_step,
        "steps_run": steps,
        "replay": [str(d) for d in replay_dirs],
        "replay_samples": replay.num_samples if replay is not None else 0,
        "replay_per_step": n_replay,
        "device": str(device),
        "seconds": seconds,
        "total_seconds": time.perf_counter() - t_start,
        "samples_per_second": samples / seconds if seconds > 0 else None,
        "final": _tail_means(history),
        "steps": history,
    }
    model.eval()
    candidate = save_checkpoint(
        out / CANDIDATE_DIR, model, feature_config, model_config,
        metrics=metrics["final"],
        extra={"parent": str(policy_dir), "parent_sha256": metrics["policy_sha256"],
               "method": config.method, "finetune": config.to_dict(), "command": command},
    )  # fmt: skip
    metrics_path = out / METRICS_FILE
    write_json_atomic(metrics_path, metrics)
    return FinetuneResult(candidate=candidate, metrics_path=metrics_path, metrics=metrics)


def _tail_means(history: list[dict[str, Any]], last: int = 10) -> dict[str, float]:
    """Mean of every term over the last ``last`` steps (a less noisy 'final' value)."""
    tail = history[-last:]
    keys = [k for k in tail[0] if k != "step"] if tail else []
    return {k: float(np.mean([row[k] for row in tail if k in row])) for k in keys}


__all__ = [
    "CANDIDATE_DIR",
    "METHODS",
    "METRICS_FILE",
    "FinetuneConfig",
    "FinetuneError",
    "FinetuneResult",
    "finetune",
    "load_triplets",
]
