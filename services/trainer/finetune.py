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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dtccl.atomic import write_json_atomic
from dtccl.errors import DtcclError
from dtccl.planners.learned import batch_keys as K
from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint, save_checkpoint
from dtccl.planners.learned.config import ConfigError
from dtccl.planners.learned.dataset import DatasetError, LoadedDataset
from dtccl.planners.learned.model import PlutoModel, grow_ego_query_residual
from dtccl.planners.learned.tensors import to_tensors
from services.augment.triplets import ShardError, TripletBatch, read_shard
from services.trainer import losses
from services.trainer.pretrain import adamw, lr_factor, union_datasets

METHODS = ("direct-il", "augmented-il", "dtccl", "dtccl-plus")
CONTRAST_ON = ("ego", "plan")
CANDIDATE_DIR = "candidate"
METRICS_FILE = "metrics.json"

# Options whose default depends on the method (None in ``FinetuneConfig``): the paper's
# DTCCL contrasts the encoded ego token with one fixed negative and no action; DTCCL-plus
# contrasts the decoded plan, with in-batch negatives, imitates the negatives' own actions,
# warms the projection head up, sets w2 from the gradient norms and grows the ego → query
# path into the policy (docs/LEARNING.md, "DTCCL-plus").
METHOD_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {
        "contrast_on": "ego",
        "in_batch_negatives": False,
        "negative_imitation": False,
        "g_warmup_steps": 0,
        "w2_grad_ratio": False,
        "grow_ego_path": False,
    },
    "dtccl-plus": {
        "contrast_on": "plan",
        "in_batch_negatives": True,
        "negative_imitation": True,
        "g_warmup_steps": 50,
        "w2_grad_ratio": True,
        "grow_ego_path": True,
    },
}
# The encoder's modules (``PlutoModel``), trained at ``encoder_lr_factor`` × lr.
ENCODER_MODULES = (
    "ego_encoder", "agent_encoder", "map_encoder", "pose_embedding", "token_type",
    "encoder_layers", "encoder_norm",
)  # fmt: skip
# Modules the contrastive and the imitation gradients cannot both reach (w2_grad_ratio
# compares the two over the rest).
_HEADS = ("projection", "trajectory_head", "score_head")


class FinetuneError(DtcclError, ValueError):
    """The fine-tuning inputs are unusable (no / too few triplets, mismatched features ...)."""


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning configuration; validates itself (``ConfigError``).

    ``steps`` and ``batch_size`` (triplets per step, capped at the number of triplets) are
    the budget, the same for every method; ``max_epochs`` (None: no cap) caps it at that
    many passes over the triplets, ``ceil(max_epochs · triplets / batch)`` steps, so that a
    small round (a handful of clips) is not drilled hundreds of times over the same anchors;
    ``replay_ratio``: replayed pretraining samples per imitated disengagement sample (the
    same ratio for every method: direct-il imitates anchors, the others anchors and
    positives, dtccl-plus also the labelled negatives); ``w3`` (any method; None: 1 for
    the contrastive methods, 0 for the others): weight of ``L_stab``; ``stab_l2``: weight of
    the L2 weight penalty inside ``L_stab``; ``min_triplets``: fewer triplets is an error.

    Method-dependent options (None: ``METHOD_DEFAULTS``; ``option(name)`` resolves them):
    ``contrast_on`` ("ego": the encoded ego token, the paper; "plan": the decoded queries
    the heads read), ``in_batch_negatives``, ``negative_imitation`` (imitate each labelled
    negative's expert plan), ``g_warmup_steps`` (steps training the projection head alone
    before the update), ``w2_grad_ratio`` (w2 × ‖∇L_BC‖ / ‖∇L_CL‖ over the shared weights,
    measured on the first batch), ``grow_ego_path`` (add the zero-initialised ego → query
    path to a policy that lacks it). ``encoder_lr_factor``: the encoder's learning rate
    relative to ``lr``; ``stab_eval_mode``: the student of ``L_stab`` runs in eval mode (no
    state dropout), as the teacher; ``shared_state_dropout``: a triplet's three views share
    one state-dropout draw; ``select_every``: with a selector (``finetune(selector=...)``),
    judge a checkpoint every that many steps (and at the end) and keep the selector's best.
    """

    method: str = "dtccl"
    w1: float = 1.0
    w2: float = 1.0
    w3: float | None = None  # None: 1 for the contrastive methods, 0 for the others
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
    contrast_on: str | None = None
    in_batch_negatives: bool | None = None
    negative_imitation: bool | None = None
    g_warmup_steps: int | None = None
    w2_grad_ratio: bool | None = None
    grow_ego_path: bool | None = None
    encoder_lr_factor: float = 1.0
    stab_eval_mode: bool = True
    shared_state_dropout: bool = True
    select_every: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"FinetuneConfig.method {self.method!r} not in {METHODS}")
        for name in ("w1", "w2", "w3", "replay_ratio", "stab_l2", "weight_decay", "min_lr"):
            v = self.option(name) if name == "w3" else getattr(self, name)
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
        if self.contrast_on is not None and self.contrast_on not in CONTRAST_ON:
            raise ConfigError(
                f"FinetuneConfig.contrast_on {self.contrast_on!r} not in {CONTRAST_ON}"
            )
        if self.g_warmup_steps is not None and not (
            isinstance(self.g_warmup_steps, int) and self.g_warmup_steps >= 0
        ):
            raise ConfigError(
                "FinetuneConfig.g_warmup_steps must be an integer >= 0, got "
                f"{self.g_warmup_steps!r}"
            )
        if not (math.isfinite(self.encoder_lr_factor) and 0 < self.encoder_lr_factor <= 1):
            raise ConfigError(
                f"FinetuneConfig.encoder_lr_factor must be in (0, 1], got {self.encoder_lr_factor}"
            )
        if not (isinstance(self.select_every, int) and self.select_every >= 0):
            raise ConfigError(
                f"FinetuneConfig.select_every must be an integer >= 0, got {self.select_every!r}"
            )
        if self.contrastive and self.w1 + self.w2 + self.stab_weight == 0:
            raise ConfigError(f"FinetuneConfig: {self.method} needs w1, w2 or w3 > 0")
        if self.stab_weight > 0 and self.replay_ratio == 0 and not self.stab_l2:
            raise ConfigError(
                "FinetuneConfig: w3 > 0 but L_stab has nothing to act on "
                "(replay_ratio = 0 and stab_l2 = 0)"
            )

    @property
    def contrastive(self) -> bool:
        """A method with the contrastive term (``dtccl``, ``dtccl-plus``)."""
        return self.method in ("dtccl", "dtccl-plus")

    @property
    def stab_weight(self) -> float:
        """``w3`` resolved: the weight of ``L_stab`` in this run."""
        return float(self.option("w3"))

    def option(self, name: str) -> Any:
        """A method-dependent option: its value, or the method's default when None."""
        value = getattr(self, name)
        if value is not None:
            return value
        if name == "w3":
            return 1.0 if self.contrastive else 0.0
        return METHOD_DEFAULTS["dtccl-plus" if self.method == "dtccl-plus" else "paper"][name]

    def resolved(self) -> dict[str, Any]:
        """Every field with the method-dependent options resolved (what a run used)."""
        out = self.to_dict()
        for name in (*METHOD_DEFAULTS["paper"], "w3"):
            out[name] = self.option(name)
        return out

    @property
    def uses_positives(self) -> bool:
        return self.method != "direct-il"

    @property
    def uses_negatives(self) -> bool:
        """The step needs the negatives' features (contrast or imitation)."""
        return self.contrastive and (self.w2 > 0 or bool(self.option("negative_imitation")))

    def steps_for(self, triplets: int) -> int:
        """The steps a run on ``triplets`` triplets takes: ``steps``, capped by ``max_epochs``."""
        if self.max_epochs is None:
            return self.steps
        per_step = min(self.batch_size, triplets)
        return max(1, min(self.steps, math.ceil(self.max_epochs * triplets / per_step)))

    def replay_per_step(self, imitated_per_step: float) -> int:
        """Replayed samples per step for ``imitated_per_step`` imitated disengagement rows."""
        return round(self.replay_ratio * imitated_per_step)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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

# Rows of the joint forward pass of a step, in order (those the method uses).
_ROLES = ("anchor", "positive", "negative", "replay")


@dataclass(frozen=True)
class _Plan:
    """What a run's steps compute, resolved once from the config."""

    use_pos: bool
    use_neg: bool
    contrast: bool  # the contrastive term is on (w2 > 0)
    contrast_on: str
    in_batch: bool
    neg_imitation: bool
    stab: bool


def _plan(config: FinetuneConfig) -> _Plan:
    return _Plan(
        use_pos=config.uses_positives,
        use_neg=config.uses_negatives,
        contrast=config.contrastive and config.w2 > 0,
        contrast_on=config.option("contrast_on"),
        in_batch=bool(config.option("in_batch_negatives")),
        neg_imitation=config.contrastive and bool(config.option("negative_imitation")),
        stab=config.stab_weight > 0,
    )


def _flat_mode(targets: Mapping[str, Tensor], num_modes: int) -> Tensor:
    return targets[K.TARGET_REF] * num_modes + targets[K.TARGET_LON]  # (N,)


def _state_keep(n: int, roles: int, rate: float, generator: torch.Generator) -> Tensor:
    """``(roles · n,) bool``: one state-dropout draw per triplet, shared by its views."""
    keep = torch.rand(n, generator=generator) >= rate
    return keep.repeat(roles)


def _joint(
    model: PlutoModel,
    parts: Mapping[str, Mapping[str, Tensor]],
    keep: Tensor | None,
) -> tuple[dict[str, tuple[int, int]], dict[str, Tensor], Any, Any]:
    """One forward pass over the step's rows: their bounds, features, encoding and modes."""
    order = [r for r in _ROLES if r in parts]
    sizes = [len(parts[r][K.EGO_STATE]) for r in order]
    ends = np.cumsum(sizes)
    bounds = {r: (int(e - n), int(e)) for r, n, e in zip(order, sizes, ends, strict=True)}
    features = _cat([parts[r] for r in order], K.FEATURE_KEYS)
    encoding = model.encode(features, keep)
    modes = model.decode(features, encoding)
    return bounds, features, encoding, modes


def _imitation(
    model: PlutoModel,
    parts: Mapping[str, Mapping[str, Tensor]],
    bounds: Mapping[str, tuple[int, int]],
    features: Mapping[str, Tensor],
    modes: Any,
    plan: _Plan,
) -> tuple[Tensor, dict[str, float]]:
    """Imitation of the disengagement rows (anchors, positives, labelled negatives) and of
    the replayed samples, weighted by their counts."""
    rows, targets = [], []
    for role in ("anchor", "positive") if plan.use_pos else ("anchor",):
        lo, hi = bounds[role]
        rows.append(torch.arange(lo, hi))
        targets.append({k: parts[role][k] for k in K.TARGET_KEYS})
    if plan.neg_imitation:
        lo, _ = bounds["negative"]
        labeled = parts["negative"]["labeled"]
        idx = torch.nonzero(labeled, as_tuple=False)[:, 0]
        rows.append(lo + idx)
        targets.append({k: parts["negative"][k][idx] for k in K.TARGET_KEYS})
    dis_rows = torch.cat(rows)
    dis_batch = {
        **{k: v[dis_rows] for k, v in features.items()},
        **_cat(targets, K.TARGET_KEYS),
    }
    l_dis, t_dis = losses.bc_loss(model, dis_batch, losses.select_modes(modes, dis_rows))
    terms = {"bc": t_dis["loss"], "bc_ade": t_dis["ade"], "imitated": float(len(dis_rows))}
    loss, n_dis = l_dis, len(dis_rows)
    if "replay" in parts:
        r0, r1 = bounds["replay"]
        replay_batch = {**{k: v[r0:r1] for k, v in features.items()}, **parts["replay"]}
        l_rep, t_rep = losses.bc_loss(model, replay_batch, losses.slice_modes(modes, r0, r1))
        terms["bc_replay"] = t_rep["loss"]
        loss = (n_dis * l_dis + (r1 - r0) * l_rep) / (n_dis + r1 - r0)
    terms["imitation"] = float(loss.detach())
    return loss, terms


def _contrastive(
    model: PlutoModel,
    parts: Mapping[str, Mapping[str, Tensor]],
    bounds: Mapping[str, tuple[int, int]],
    encoding: Any,
    modes: Any,
    plan: _Plan,
    tau: float,
) -> tuple[Tensor, dict[str, float]]:
    """``L_CL``: the paper's triplet InfoNCE on the encoded ego token, or DTCCL-plus's
    InfoNCE on the decoded plan with the anchor's own negative (where it asks for another
    action) and in-batch negatives (other triplets' anchors and positives of another mode)."""
    z = model.project(encoding.ego) if plan.contrast_on == "ego" else model.plan_embedding(modes)
    za, zp, zn = (z[slice(*bounds[r])] for r in ("anchor", "positive", "negative"))
    if not plan.in_batch and plan.contrast_on == "ego":
        l_cl = losses.infonce_triplet(za, zp, zn, tau)
        with torch.no_grad():
            s_pos, s_neg = losses.triplet_similarities(za, zp, zn)
        return l_cl, {
            "cl": float(l_cl.detach()),
            "cl_accuracy": float((s_pos > s_neg).float().mean()),
            "sim_pos": float(s_pos.mean()),
            "sim_neg": float(s_neg.mean()),
        }
    n = za.shape[0]
    own = torch.eye(n, dtype=torch.bool) & parts["negative"]["distinct"][:, None]
    blocks, cands = [own], [zn]
    if plan.in_batch:
        m = model.num_modes
        mode_a = _flat_mode(parts["anchor"], m)
        mode_p = _flat_mode(parts["positive"], m)
        blocks += [losses.different_modes(mode_a, mode_a), losses.different_modes(mode_a, mode_p)]
        cands += [za, zp]
    l_cl, terms = losses.infonce_multi(za, zp, torch.cat(cands), torch.cat(blocks, dim=1), tau)
    return l_cl, {"cl": float(l_cl.detach()), **terms}


def _stability(
    model: PlutoModel,
    teacher: PlutoModel,
    reference: Mapping[str, Tensor],
    config: FinetuneConfig,
    stab_rows: Mapping[str, Tensor] | None,
) -> tuple[Tensor, dict[str, float]]:
    """``L_stab`` on ``stab_rows`` (π_t's own states, or the replayed samples), the student
    in eval mode when ``stab_eval_mode`` (the teacher always is)."""
    batch = None if stab_rows is None else {k: stab_rows[k] for k in K.FEATURE_KEYS}
    student_modes = None
    if batch is not None and config.stab_eval_mode:
        was_training = model.training
        model.eval()
        try:
            student_modes = model.decode(batch, model.encode(batch))
        finally:
            model.train(was_training)
    return losses.stability_loss(
        model, teacher, batch, student_modes=student_modes, l2=config.stab_l2, reference=reference
    )


def _step_loss(
    model: PlutoModel,
    teacher: PlutoModel,
    reference: Mapping[str, Tensor],
    config: FinetuneConfig,
    parts: dict[str, dict[str, Tensor]],
    *,
    plan: _Plan | None = None,
    keep: Tensor | None = None,
    w2: float | None = None,
    pieces: bool = False,
) -> tuple[Tensor, dict[str, float]]:
    """The step's loss from its parts (``anchor``, ``positive``, ``negative``, ``replay``,
    ``distill``), the first four encoded in one forward pass; ``w2``: the contrastive
    weight in force (default ``config.w2``); ``pieces``: return ``(imitation, contrastive)``
    as a pair in the first slot instead (for the gradient-norm ratio)."""
    plan = plan or _plan(config)
    joint = {r: parts[r] for r in _ROLES if r in parts}
    bounds, features, encoding, modes = _joint(model, joint, keep)
    l_imit, terms = _imitation(model, joint, bounds, features, modes, plan)
    l_cl = None
    if plan.contrast:
        l_cl, t_cl = _contrastive(model, joint, bounds, encoding, modes, plan, config.tau)
        terms.update(t_cl)
    if pieces:
        return (l_imit, l_cl), terms  # type: ignore[return-value]
    loss = config.w1 * l_imit if config.contrastive else l_imit
    if l_cl is not None:
        loss = loss + (config.w2 if w2 is None else w2) * l_cl
    if plan.stab:
        stab_rows = parts.get("distill", parts.get("replay"))
        l_stab, t_stab = _stability(model, teacher, reference, config, stab_rows)
        loss = loss + config.stab_weight * l_stab
        terms.update(t_stab)
    return loss, terms


def _grad_ratio(model: PlutoModel, l_imit: Tensor, l_cl: Tensor) -> tuple[float, float, float]:
    """``‖∇L_BC‖ / ‖∇L_CL‖`` over the weights both reach (not the heads), and the norms."""
    shared = [
        p for n, p in model.named_parameters() if p.requires_grad and not n.startswith(_HEADS)
    ]
    g_imit = torch.autograd.grad(l_imit, shared, retain_graph=True, allow_unused=True)
    g_cl = torch.autograd.grad(l_cl, shared, retain_graph=False, allow_unused=True)

    def norm(grads: Sequence[Tensor | None]) -> float:
        return float(torch.sqrt(sum((g.square().sum() for g in grads if g is not None),
                                    torch.zeros(()))))  # fmt: skip

    n_imit, n_cl = norm(g_imit), norm(g_cl)
    return (n_imit / n_cl if n_cl > 0 else 1.0), n_imit, n_cl


def _warm_up_projection(
    model: PlutoModel,
    batches: Callable[[], dict[str, dict[str, Tensor]]],
    plan: _Plan,
    config: FinetuneConfig,
    steps: int,
) -> list[dict[str, float]]:
    """Train the projection head ``g`` alone on ``L_CL`` (the rest frozen, eval mode): π_0's
    ``g`` was never trained, and a random head's gradient only adds noise at first."""
    params = list(model.projection.parameters())
    opt = torch.optim.AdamW(params, lr=1e-3, weight_decay=0.0)
    history = []
    was_training = model.training
    model.eval()
    try:
        for _ in range(steps):
            parts = batches()
            joint = {r: parts[r] for r in ("anchor", "positive", "negative")}
            with torch.no_grad():
                bounds, _, encoding, modes = _joint(model, joint, None)
            l_cl, terms = _contrastive(model, joint, bounds, encoding, modes, plan, config.tau)
            opt.zero_grad(set_to_none=True)
            l_cl.backward()
            opt.step()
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
    enc, rest = [], []
    for name, p in model.named_parameters():
        (enc if name.split(".")[0] in ENCODER_MODULES else rest).append(p)
    groups = [
        {"params": enc, "lr": config.lr * config.encoder_lr_factor},
        {"params": rest, "lr": config.lr},
    ]
    return torch.optim.AdamW(groups, lr=config.lr, weight_decay=config.weight_decay, fused=True)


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
    plan = _plan(config)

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
    if plan.neg_imitation and labeled.any():
        rows = np.flatnonzero(labeled)
        _check_targets(
            "negative",
            {k: v[rows] for k, v in triplets.negative.items()},
            {k: v[rows] for k, v in triplets.negative_targets.items()},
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
            **to_tensors({**triplets.negative, **triplets.negative_targets}, device),
            "labeled": torch.as_tensor(labeled, device=device),
            "distinct": torch.as_tensor(np.asarray(triplets.negative_distinct), device=device),
        },
    }
    wanted = ("anchor", *(("positive",) if plan.use_pos else ()),
              *(("negative",) if plan.use_neg else ()))  # fmt: skip
    rng = np.random.default_rng([config.seed, 11])
    trip_cycle = _Cycler(n_trip, rng)
    replay_cycle = _Cycler(replay.num_samples, rng) if replay is not None else None
    distill_cycle = _Cycler(distill.num_samples, rng) if distill is not None else None
    generator = torch.Generator().manual_seed(config.seed)
    n_distill = max(n_replay, per_step)

    def next_parts(roles: Sequence[str] = wanted) -> dict[str, dict[str, Tensor]]:
        idx = torch.from_numpy(trip_cycle.take(per_step)).to(device)
        parts = {role: {k: v[idx] for k, v in trip_t[role].items()} for role in roles}
        if replay_cycle is not None and "replay" not in roles:
            ridx = replay_cycle.take(n_replay)
            keys = (*K.FEATURE_KEYS, *K.TARGET_KEYS)
            parts["replay"] = to_tensors(_rows(replay.arrays, ridx, keys), device)
        if distill_cycle is not None:
            didx = distill_cycle.take(n_distill)
            parts["distill"] = to_tensors(_rows(distill.arrays, didx, K.FEATURE_KEYS), device)
        return parts

    def keep_for(parts: Mapping[str, Mapping[str, Tensor]]) -> Tensor | None:
        rate = feature_config.state_dropout
        if not (config.shared_state_dropout and rate > 0):
            return None
        keep = _state_keep(per_step, len(wanted), rate, generator)
        if "replay" in parts:
            n = len(parts["replay"][K.EGO_STATE])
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
        (l_imit, l_cl), _ = _step_loss(
            model, teacher, reference, config, parts, plan=plan, keep=keep_for(parts), pieces=True
        )
        ratio, n_imit, n_cl = _grad_ratio(model, l_imit, l_cl)
        w2 = config.w2 * min(max(ratio, 1e-2), 1e2)
        w2_info = {"ratio": ratio, "grad_imitation": n_imit, "grad_contrastive": n_cl, "w2": w2}

    optimizer = _optimizer(model, config)
    steps = config.steps_for(n_trip)
    warmup = int(config.warmup_fraction * steps)
    min_ratio = config.min_lr / config.lr
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, steps, warmup, min_ratio)
    )
    history: list[dict[str, Any]] = []
    selections: list[dict[str, Any]] = []
    best: tuple[tuple[bool, float], int, dict[str, Tensor]] | None = None
    t0 = time.perf_counter()
    for step in range(steps):
        parts = next_parts()
        try:
            loss, terms = _step_loss(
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
