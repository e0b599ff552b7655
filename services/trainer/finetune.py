"""Continual fine-tuning of π_t on disengagement triplets → the candidate π_{t+1}.

One entry point, four methods on the same budget (``steps`` optimiser steps of
``batch_size`` triplets, the same replay ratio):

- ``direct-il``: imitation on the anchors (the human's corrective actions) only;
- ``augmented-il``: imitation on anchors and positives;
- ``dtccl`` (the paper, faithful): ``w1 · L_BC(anchor + positive) + w2 · L_CL(anchor,
  positive, negative) + w3 · L_stab``, ``L_CL`` the triplet InfoNCE on the projection of
  the encoded ego token, one fixed negative per anchor, negatives in ``L_CL`` only;
- ``dtccl-plus``: the same terms, with the contrast where the plan is decided: the policy
  grows a zero-initialised ego → query path (π_t plans unchanged at step 0), ``L_CL`` is
  taken on the decoded plan (``PlutoModel.plan_embedding``) with the anchor's own negative
  where it asks for another action and in-batch negatives of other target modes, the
  projection head is warmed up first, ``w2`` scales with the gradient-norm ratio, and the
  negatives' own expert plans are imitated (negatives with actions).

Every method mixes ``replay_ratio`` replayed pretraining samples per imitated
disengagement row into each step's imitation term (a replay buffer); any method can add
``L_stab`` (``w3``: by default on for the contrastive ones), which distils π_t on π_t's own
closed-loop states (``distill_data_dirs``) or on the replayed samples, the student in eval
mode. A ``selector`` picks the checkpoint (the gate's rules on a validation split).
Optimiser, schedule and update step are pretraining's (``training``: AdamW, warm-up then
cosine, gradient clip).
Deterministic under ``seed``. A non-finite loss or gradient stops the run with
``FloatingPointError`` before anything is written: π_t stays the policy. Output::

    OUT/candidate/     π_{t+1}: model.safetensors + config.json (``save_checkpoint``)
    OUT/metrics.json   per-step loss terms, the config, inputs and timings
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dtccl.atomic import write_json_atomic
from dtccl.errors import DtcclError
from dtccl.imitation.dataset import DatasetError, LoadedDataset, union_datasets
from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint, save_checkpoint
from dtccl.planners.learned.model import PlutoModel, grow_ego_query_residual
from dtccl.planners.learned.optim import adamw, optimizer_step, warmup_cosine
from dtccl.planners.learned.tensors import to_tensors
from services.augment.triplets import ShardError, TripletBatch, read_shard
from services.trainer.finetune_config import CONTRAST_ON as CONTRAST_ON
from services.trainer.finetune_config import ENCODER_MODULES, FinetuneConfig
from services.trainer.finetune_config import METHOD_DEFAULTS as METHOD_DEFAULTS
from services.trainer.finetune_config import METHODS as METHODS
from services.trainer.step_loss import (
    StepPlan,
    contrastive_term,
    grad_ratio,
    joint_forward,
    state_keep,
    step_loss,
    step_plan,
)

CANDIDATE_DIR = "candidate"
METRICS_FILE = "metrics.json"


class FinetuneError(DtcclError, ValueError):
    """The fine-tuning inputs are unusable (no / too few triplets, mismatched features ...)."""


@dataclass(frozen=True)
class Selection:
    """A selector's judgement of one checkpoint: ``eligible`` (e.g. the gate's rules pass on
    the validation split), ``value`` (higher is better), ``detail`` (JSON-ready)."""

    eligible: bool
    value: float
    detail: Mapping[str, Any] = dataclasses.field(default_factory=dict)


Selector = Callable[[int, Path], Selection]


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
    traj = targets[bk.TARGET_TRAJECTORY]
    if not np.isfinite(traj).all():
        raise FinetuneError(f"finetune: {name} targets hold NaN / inf")
    ref, lon = targets[bk.TARGET_REF], targets[bk.TARGET_LON]
    if ((ref < 0) | (ref >= model.num_refs) | (lon < 0) | (lon >= model.num_modes)).any():
        raise FinetuneError(
            f"finetune: {name} target modes out of range (R = {model.num_refs}, "
            f"M = {model.num_modes}): triplets made for another policy?"
        )
    rows = np.arange(len(ref))
    if not features[bk.REF_MASK][rows, ref].all():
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


def _warm_up_projection(
    model: PlutoModel,
    batches: Callable[[], dict[str, dict[str, Tensor]]],
    plan: StepPlan,
    config: FinetuneConfig,
    steps: int,
) -> list[dict[str, float]]:
    """Train the projection head ``g`` alone on ``L_CL`` (the rest frozen, eval mode): π_0's
    ``g`` was never trained, and a random head's gradient only adds noise at first."""
    # Unfused, as every measured fine-tuning run had it (the fused kernel differs in the last bits).
    opt = adamw(model.projection, lr=1e-3, weight_decay=0.0, fused=False)
    history = []
    was_training = model.training
    model.eval()
    try:
        for _ in range(steps):
            parts = batches()
            joint = {r: parts[r] for r in ("anchor", "positive", "negative")}
            with torch.no_grad():
                bounds, _, encoding, modes = joint_forward(model, joint, None)
            l_cl, terms = contrastive_term(model, joint, bounds, encoding, modes, plan, config.tau)
            optimizer_step(model.projection, opt, l_cl, None)
            history.append(terms)
    finally:
        model.train(was_training)
    return history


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
    distill_data_dirs: Sequence[str | Path] = (),
    selector: Selector | None = None,
) -> FinetuneResult:
    """Fine-tune the policy at ``policy_dir`` (π_t) into ``OUT/candidate`` (π_{t+1}).

    ``distill_data_dirs``: datasets of π_t's own closed-loop states (``dagger``) for the
    distillation of ``L_stab`` (default: the replayed samples); ``selector``: judges a
    checkpoint every ``config.select_every`` steps and at the end; the best eligible one
    (else the best) becomes the candidate.

    Raises ``FinetuneError`` for unusable inputs (no shards, fewer than ``min_triplets``
    triplets, features / modes of another policy, replay needed but missing, a policy
    without the ego → query path when ``grow_ego_path`` is off), ``FileExistsError`` if
    ``out_dir`` is not empty, ``FloatingPointError`` on a non-finite loss or gradient
    (nothing written).
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: not empty")
    if config.select_every and selector is None:
        raise FinetuneError("finetune: select_every > 0 needs a selector")
    prev_threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        return _finetune(
            Path(policy_dir), triplet_shards, replay_data_dirs, out, config, command,
            distill_data_dirs, selector,
        )  # fmt: skip
    finally:
        torch.set_num_threads(prev_threads)


def _prepare_model(policy_dir: Path, config: FinetuneConfig, device: torch.device):
    model, feature_config, model_config, meta = load_checkpoint(policy_dir, map_location=device)
    if config.method == "dtccl-plus" and not model_config.ego_query_residual:
        if not config.option("grow_ego_path"):
            raise FinetuneError(
                f"finetune: {policy_dir}: the policy's model lacks the ego → query path "
                "(ModelConfig.ego_query_residual) that dtccl-plus trains; grow it "
                "(grow_ego_path) or start from a policy that has it"
            )
        model = grow_ego_query_residual(model)
        model_config = model.model_config
    return model, feature_config, model_config, meta


def _optimizer(model: PlutoModel, config: FinetuneConfig) -> torch.optim.Optimizer:
    """AdamW (pretraining's), the encoder at ``encoder_lr_factor`` × lr."""
    if config.encoder_lr_factor == 1.0:
        return adamw(model, config.lr, config.weight_decay)
    enc: list[torch.nn.Parameter] = []
    rest: list[torch.nn.Parameter] = []
    for name, p in model.named_parameters():
        (enc if name.split(".")[0] in ENCODER_MODULES else rest).append(p)
    groups = [
        {"params": enc, "lr": config.lr * config.encoder_lr_factor},
        {"params": rest, "lr": config.lr},
    ]
    return adamw(groups, config.lr, config.weight_decay)


def _finetune(
    policy_dir: Path,
    triplet_shards: Sequence[str | Path],
    replay_dirs: Sequence[str | Path],
    out: Path,
    config: FinetuneConfig,
    command: str,
    distill_dirs: Sequence[str | Path],
    selector: Selector | None,
) -> FinetuneResult:
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    t_start = time.perf_counter()
    torch.manual_seed(config.seed)
    model, feature_config, model_config, meta = _prepare_model(policy_dir, config, device)
    teacher, _, _, _ = load_checkpoint(policy_dir, map_location=device)
    teacher.eval().requires_grad_(False)
    reference = {n: p.detach().clone() for n, p in model.named_parameters()}
    plan = step_plan(config)

    triplets = load_triplets(triplet_shards, feature_config, model_config.lon_bin_edges)
    n_trip = len(triplets)
    if n_trip < config.min_triplets:
        raise FinetuneError(
            f"finetune: {n_trip} triplet(s) in {len(triplet_shards)} shard(s), fewer than "
            f"min_triplets = {config.min_triplets}"
        )
    _check_targets("anchor", triplets.anchor, triplets.anchor_targets, model)
    if plan.use_pos:
        _check_targets("positive", triplets.positive, triplets.positive_targets, model)
    labeled = np.asarray(triplets.negative_labeled)
    negative_targets = triplets.negative_targets
    assert negative_targets is not None  # TripletBatch fills in absent labels
    if plan.neg_imitation and labeled.any():
        rows = np.flatnonzero(labeled)
        _check_targets(
            "negative",
            {k: v[rows] for k, v in triplets.negative.items()},
            {k: v[rows] for k, v in negative_targets.items()},
            model,
        )
    per_step = min(config.batch_size, n_trip)
    imitated = per_step * (1 + int(plan.use_pos)) + (
        per_step * float(labeled.mean()) if plan.neg_imitation else 0.0
    )
    n_replay = config.replay_per_step(imitated)
    replay = None
    if n_replay > 0:
        if not replay_dirs:
            raise FinetuneError(
                f"finetune: replay_ratio = {config.replay_ratio} but no replay data given"
            )
        replay = _load_replay(replay_dirs, model)
    distill = _load_replay(distill_dirs, model) if (distill_dirs and plan.stab) else None

    trip_t = {
        "anchor": to_tensors({**triplets.anchor, **triplets.anchor_targets}, device),
        "positive": to_tensors({**triplets.positive, **triplets.positive_targets}, device),
        "negative": {
            **to_tensors({**triplets.negative, **negative_targets}, device),
            "labeled": torch.as_tensor(labeled, device=device),
            "distinct": torch.as_tensor(np.asarray(triplets.negative_distinct), device=device),
        },
    }
    wanted = ("anchor", *(("positive",) if plan.use_pos else ()),
              *(("negative",) if plan.use_neg else ()))  # fmt: skip
    rng = np.random.default_rng([config.seed, 11])
    trip_cycle = _Cycler(n_trip, rng)
    # (arrays, their cycler) of the replayed and the distilled samples, where used.
    replay_draw = (replay.arrays, _Cycler(replay.num_samples, rng)) if replay is not None else None
    distill_draw = (
        (distill.arrays, _Cycler(distill.num_samples, rng)) if distill is not None else None
    )
    generator = torch.Generator().manual_seed(config.seed)
    n_distill = max(n_replay, per_step)

    def next_parts(roles: Sequence[str] = wanted) -> dict[str, dict[str, Tensor]]:
        idx = torch.from_numpy(trip_cycle.take(per_step)).to(device)
        parts = {role: {k: v[idx] for k, v in trip_t[role].items()} for role in roles}
        if replay_draw is not None and "replay" not in roles:
            arrays, cycle = replay_draw
            keys = (*bk.FEATURE_KEYS, *bk.TARGET_KEYS)
            parts["replay"] = to_tensors(_rows(arrays, cycle.take(n_replay), keys), device)
        if distill_draw is not None:
            arrays, cycle = distill_draw
            parts["distill"] = to_tensors(
                _rows(arrays, cycle.take(n_distill), bk.FEATURE_KEYS), device
            )
        return parts

    def keep_for(parts: Mapping[str, Mapping[str, Tensor]]) -> Tensor | None:
        rate = feature_config.state_dropout
        if not (config.shared_state_dropout and rate > 0):
            return None
        keep = state_keep(per_step, len(wanted), rate, generator)
        if "replay" in parts:
            n = len(parts["replay"][bk.EGO_STATE])
            keep = torch.cat([keep, torch.rand(n, generator=generator) >= rate])
        return keep.to(device)

    warmup_history: list[dict[str, float]] = []
    g_steps = int(config.option("g_warmup_steps")) if plan.contrast else 0
    if g_steps:
        neg_roles = ("anchor", "positive", "negative")
        warmup_history = _warm_up_projection(
            model, lambda: next_parts(neg_roles), plan, config, g_steps
        )

    w2 = config.w2
    w2_info: dict[str, float] | None = None
    model.train()
    if plan.contrast and config.option("w2_grad_ratio"):
        parts = next_parts()
        (l_imit, l_cl), _ = step_loss(
            model, teacher, reference, config, parts, plan=plan, keep=keep_for(parts), pieces=True
        )
        ratio, n_imit, n_cl = grad_ratio(model, l_imit, l_cl)
        w2 = config.w2 * min(max(ratio, 1e-2), 1e2)
        w2_info = {"ratio": ratio, "grad_imitation": n_imit, "grad_contrastive": n_cl, "w2": w2}

    optimizer = _optimizer(model, config)
    steps = config.steps_for(n_trip)
    scheduler = warmup_cosine(optimizer, steps, config.warmup_fraction, config.lr, config.min_lr)
    history: list[dict[str, Any]] = []
    selections: list[dict[str, Any]] = []
    best: tuple[tuple[bool, float], int, dict[str, Tensor]] | None = None
    t0 = time.perf_counter()
    for step in range(steps):
        parts = next_parts()
        try:
            loss, terms = step_loss(
                model, teacher, reference, config, parts, plan=plan, keep=keep_for(parts), w2=w2
            )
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
        try:
            grad_norm = float(
                optimizer_step(model, optimizer, loss, config.grad_clip, check_finite=True)
            )
        except FloatingPointError as exc:
            raise FloatingPointError(
                f"finetune step {step}: {exc}; stopped, no checkpoint written ({policy_dir} "
                "stays the policy)"
            ) from exc
        history.append(
            {"step": step + 1, "loss": value, **terms, "grad_norm": grad_norm,
             "lr": scheduler.get_last_lr()[0]}
        )  # fmt: skip
        scheduler.step()
        done = step + 1
        if (
            selector is not None
            and config.select_every
            and (done % config.select_every == 0 or done == steps)
        ):
            judged = _judge(selector, model, feature_config, model_config, out, done)
            selections.append({"step": done, **judged[1]})
            key = judged[0]
            if best is None or key > best[0]:
                best = (key, done, {n: t.detach().clone() for n, t in model.state_dict().items()})
    seconds = time.perf_counter() - t0

    selected_step = steps
    if best is not None:
        model.load_state_dict(best[2])
        selected_step = best[1]
    n_rows = per_step * len(wanted) + n_replay
    samples = steps * n_rows
    metrics: dict[str, Any] = {
        "command": command,
        "method": config.method,
        "finetune": config.resolved(),
        "policy": str(policy_dir),
        "policy_sha256": checkpoint_sha256(policy_dir),
        "policy_version": meta.get("extra", {}).get("version"),
        "grown_ego_path": model_config.ego_query_residual
        and not meta.get("model_config", {}).get("ego_query_residual", False),
        "triplet_shards": [str(s) for s in triplet_shards],
        "triplets": n_trip,
        "negatives_labeled": int(labeled.sum()),
        "negatives_distinct": int(np.asarray(triplets.negative_distinct).sum()),
        "triplets_per_step": per_step,
        "steps_run": steps,
        "replay": [str(d) for d in replay_dirs],
        "replay_samples": replay.num_samples if replay is not None else 0,
        "replay_per_step": n_replay,
        "distill": [str(d) for d in distill_dirs] if distill is not None else [],
        "distill_samples": distill.num_samples if distill is not None else 0,
        "w2_effective": w2,
        "w2_grad_ratio": w2_info,
        "g_warmup": _tail_means(warmup_history) if warmup_history else None,
        "selections": selections,
        "selected_step": selected_step,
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
               "method": config.method, "finetune": config.resolved(), "command": command,
               "selected_step": selected_step},
    )  # fmt: skip
    metrics_path = out / METRICS_FILE
    write_json_atomic(metrics_path, metrics)
    return FinetuneResult(candidate=candidate, metrics_path=metrics_path, metrics=metrics)


def _judge(
    selector: Selector,
    model: PlutoModel,
    feature_config: Any,
    model_config: Any,
    out: Path,
    step: int,
) -> tuple[tuple[bool, float], dict[str, Any]]:
    """Save the model as a temporary checkpoint, let ``selector`` judge it, remove it."""
    import shutil

    folder = out / ".selection" / f"step-{step:05d}"
    was_training = model.training
    model.eval()
    try:
        save_checkpoint(folder, model, feature_config, model_config, metrics={})
        verdict = selector(step, folder)
    finally:
        model.train(was_training)
        shutil.rmtree(out / ".selection", ignore_errors=True)
    detail = {"eligible": verdict.eligible, "value": verdict.value, **dict(verdict.detail)}
    return (bool(verdict.eligible), float(verdict.value)), detail


def _tail_means(history: list[dict[str, Any]], last: int = 10) -> dict[str, float]:
    """Mean of every term over the last ``last`` steps (a less noisy 'final' value)."""
    tail = history[-last:]
    keys = [k for k in tail[0] if k != "step"] if tail else []
    return {k: float(np.mean([row[k] for row in tail if k in row])) for k in keys}


__all__ = [
    "CANDIDATE_DIR",
    "CONTRAST_ON",
    "METHODS",
    "METHOD_DEFAULTS",
    "METRICS_FILE",
    "FinetuneConfig",
    "FinetuneError",
    "FinetuneResult",
    "Selection",
    "Selector",
    "finetune",
    "load_triplets",
]
