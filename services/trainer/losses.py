"""Losses of continual fine-tuning (``../shared/ANCHORS.md`` §1, §3; docs/LEARNING.md).

- ``infonce_triplet``: the two-way InfoNCE of DTCCL / PLUTO on the projection head:
  ``-log(e^{s+/τ} / (e^{s+/τ} + e^{s-/τ}))`` with ``s± = cos(z_a, z_±)`` (L2-normalised
  projections), mean over the batch;
- ``infonce_multi``: the same with any number of negatives per anchor (its own negative and
  in-batch ones, chosen by a mask): ``-log(e^{s+/τ} / (e^{s+/τ} + Σ_j e^{s_j/τ}))``;
- ``different_modes``: which in-batch candidates may serve as an anchor's negatives (other
  triplets whose target mode differs: another action, not a near-copy of the same one);
- ``bc_loss``: the model's own imitation loss (smooth-L1 on the target mode + cross-entropy
  over the modes) on samples with targets (anchors and positives, replayed samples);
- ``stability_loss``: keeps π_{t+1} near the frozen π_t: distillation of π_t's best-mode
  trajectory and mode scores on replayed pretraining samples, plus an optional L2 penalty
  on the distance of the weights to π_t's.

Pure torch functions of tensors / models: no I/O, no optimiser.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.model import ModeOutput, PlutoModel, SceneEncoding


def check_tau(tau: float) -> float:
    """``tau`` as a float; ``ValueError`` unless it is finite and > 0."""
    tau = float(tau)
    if not (math.isfinite(tau) and tau > 0.0):
        raise ValueError(f"InfoNCE temperature tau must be finite and > 0, got {tau}")
    return tau


def triplet_similarities(z_anchor: Tensor, z_pos: Tensor, z_neg: Tensor) -> tuple[Tensor, Tensor]:
    """Cosine similarities ``s+ = cos(a, p)``, ``s- = cos(a, n)``, each ``(N,)``."""
    if z_anchor.ndim != 2 or z_anchor.shape != z_pos.shape or z_anchor.shape != z_neg.shape:
        raise ValueError(
            "infonce_triplet: z_anchor, z_pos, z_neg must share one (N, D) shape, got "
            f"{tuple(z_anchor.shape)}, {tuple(z_pos.shape)}, {tuple(z_neg.shape)}"
        )
    if z_anchor.shape[0] == 0:
        raise ValueError("infonce_triplet: empty batch (N = 0)")
    a, p, n = (F.normalize(z, dim=-1, eps=1e-8) for z in (z_anchor, z_pos, z_neg))
    return (a * p).sum(-1), (a * n).sum(-1)


def infonce_triplet(z_anchor: Tensor, z_pos: Tensor, z_neg: Tensor, tau: float = 0.1) -> Tensor:
    """Two-way InfoNCE ``mean_i -log(e^{s+_i/τ} / (e^{s+_i/τ} + e^{s-_i/τ}))``.

    ``z_* (N, D)``: projections of anchor, positive and negative (normalised here, so raw or
    already unit vectors both work). Equals PLUTO's cross-entropy of ``[s+, s-] / τ`` with
    label 0; computed as ``softplus((s- - s+) / τ)`` (stable for small τ).
    """
    tau = check_tau(tau)
    s_pos, s_neg = triplet_similarities(z_anchor, z_pos, z_neg)
    return F.softplus((s_neg - s_pos) / tau).mean()


def infonce_multi(
    z_anchor: Tensor, z_pos: Tensor, z_cand: Tensor, mask: Tensor, tau: float = 0.1
) -> tuple[Tensor, dict[str, float]]:
    """InfoNCE with several negatives: ``mean_i -log(e^{s+_i/τ} / (e^{s+_i/τ} + Σ_j
    mask_ij e^{s_ij/τ}))``, ``s_ij = cos(z_a_i, z_cand_j)``.

    ``z_anchor``, ``z_pos (N, D)``; ``z_cand (C, D)`` candidates; ``mask (N, C) bool``:
    which candidates are anchor ``i``'s negatives. Anchors with no negative contribute 0
    (nothing to contrast against) but still count in the mean. Returns the loss and
    ``accuracy`` (share of anchors whose positive beats every negative), ``negatives``
    (mean negatives per anchor), ``sim_pos`` / ``sim_neg`` (mean cosines).
    """
    tau = check_tau(tau)
    if z_anchor.ndim != 2 or z_anchor.shape != z_pos.shape or z_cand.ndim != 2:
        raise ValueError(
            f"infonce_multi: z_anchor, z_pos (N, D) and z_cand (C, D), got "
            f"{tuple(z_anchor.shape)}, {tuple(z_pos.shape)}, {tuple(z_cand.shape)}"
        )
    if tuple(mask.shape) != (z_anchor.shape[0], z_cand.shape[0]):
        raise ValueError(f"infonce_multi: mask has shape {tuple(mask.shape)}, want (N, C)")
    a, p, c = (F.normalize(z, dim=-1, eps=1e-8) for z in (z_anchor, z_pos, z_cand))
    s_pos = (a * p).sum(-1, keepdim=True)  # (N, 1)
    s_cand = a @ c.T  # (N, C)
    neg_logits = (s_cand / tau).masked_fill(~mask, -torch.inf)
    logits = torch.cat([s_pos / tau, neg_logits], dim=1)  # (N, 1 + C)
    has_neg = mask.any(dim=1)
    per_anchor = torch.logsumexp(logits, dim=1) - s_pos[:, 0] / tau  # (N,) ≥ 0
    loss = torch.where(has_neg, per_anchor, torch.zeros_like(per_anchor)).mean()
    with torch.no_grad():
        best_neg = s_cand.masked_fill(~mask, -torch.inf).amax(dim=1)
        beats = (s_pos[:, 0] > best_neg) | ~has_neg
        n_neg = mask.sum(dim=1).to(s_pos.dtype)
        sim_neg = (s_cand * mask).sum() / mask.sum().clamp_min(1)
    terms = {
        "cl_accuracy": float(beats.float().mean()),
        "negatives": float(n_neg.mean()),
        "sim_pos": float(s_pos.detach().mean()),
        "sim_neg": float(sim_neg),
    }
    return loss, terms


def different_modes(anchor_modes: Tensor, cand_modes: Tensor) -> Tensor:
    """``(N, N) bool``: in-batch candidate ``j`` (a view of anchor ``j``) may be a negative of
    anchor ``i``: another triplet (``i != j``) whose target mode differs from anchor ``i``'s.
    A candidate with the same target mode asks for the same action: no negative."""
    n = anchor_modes.shape[0]
    if tuple(cand_modes.shape) != (n,):
        raise ValueError(
            f"different_modes: {tuple(cand_modes.shape)} candidate modes for {n} anchors"
        )
    eye = torch.eye(n, dtype=torch.bool, device=anchor_modes.device)
    return (anchor_modes[:, None] != cand_modes[None, :]) & ~eye


def bc_loss(
    model: PlutoModel, batch: Mapping[str, Tensor], modes: ModeOutput | None = None
) -> tuple[Tensor, dict[str, float]]:
    """Imitation loss of ``model`` on ``batch`` (features + ``TARGET_KEYS``): the model's own
    ``imitation_loss`` (``reg + cls_weight · cls``); ``modes``: a ``decode`` output for these
    rows to reuse (else encoded and decoded here). Raises ``FloatingPointError`` if non-finite.
    """
    batch = dict(batch)
    if modes is None:
        modes = model.decode(batch, model.encode(batch))
    return model.imitation_loss(batch, modes)


def _ref_points(batch: Mapping[str, Tensor]) -> Tensor:
    """``REF_POINTS (B, R, NR, 8)`` zeroed on invalid lines (as the model reads them)."""
    return torch.where(batch[bk.REF_MASK][..., None, None], batch[bk.REF_POINTS], 0.0)


def distillation_loss(
    student: PlutoModel,
    teacher: PlutoModel,
    batch: Mapping[str, Tensor],
    student_modes: ModeOutput | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """π_t → π_{t+1} distillation on ``batch`` (features only; replayed nominal samples).

    With ``k`` = the teacher's best mode (``teacher.plan``, no gradient):
    ``traj = smooth_L1(τ_{t+1}[k], τ_t[k])`` (π_{t+1}'s trajectory of that mode against π_t's
    best-mode trajectory; equal to "best mode against best mode" wherever π_{t+1} still ranks
    k first) and ``kl = KL(p_t ‖ p_{t+1})`` of the mode scores. Both are exactly 0 when
    π_{t+1} = π_t (same weights, eval mode). Returns ``traj + cls_weight · kl``.
    """
    batch = dict(batch)
    with torch.no_grad():
        plan = teacher.plan(batch)
    if student_modes is None:
        student_modes = student.decode(batch, student.encode(batch))
    b = student_modes.logits.shape[0]
    rows = torch.arange(b, device=student_modes.logits.device)
    best = plan.best_mode  # (B,) flat r * M + m
    chosen = student_modes.queries.flatten(1, 2)[rows, best]  # (B, D)
    refs = _ref_points(batch)[rows, best // student.num_modes]  # (B, NR, 8)
    predicted = student.trajectories(chosen, refs)  # (B, T, 4)
    traj = F.smooth_l1_loss(predicted, plan.trajectory)
    log_q = F.log_softmax(student_modes.logits.flatten(1), dim=-1)
    kl = F.kl_div(log_q, plan.scores, reduction="batchmean")
    loss = traj + student.model_config.cls_weight * kl
    return loss, {"distill_traj": float(traj.detach()), "distill_kl": float(kl.detach())}


def weight_penalty(model: nn.Module, reference: Mapping[str, Tensor]) -> Tensor:
    """``Σ_θ ‖θ - θ_t‖²`` over the trainable parameters (``reference``: π_t's, by name)."""
    terms = []
    for name, p in model.named_parameters():
        if p.requires_grad:
            if name not in reference:
                raise KeyError(f"weight_penalty: reference lacks parameter {name!r}")
            terms.append((p - reference[name].to(p.device)).square().sum())
    if not terms:
        return torch.zeros(())
    return torch.stack(terms).sum()


def stability_loss(
    student: PlutoModel,
    teacher: PlutoModel,
    batch: Mapping[str, Tensor] | None,
    *,
    student_modes: ModeOutput | None = None,
    l2: float = 0.0,
    reference: Mapping[str, Tensor] | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """``L_stab = distillation(batch) + l2 · Σ ‖θ - θ_t‖²``; 0 when π_{t+1} = π_t.

    ``batch``: replayed samples for the distillation (``None``: no distillation term);
    ``reference``: π_t's parameters (default: ``teacher``'s). Returns the loss and its terms.
    """
    if l2 < 0 or not math.isfinite(l2):
        raise ValueError(f"stability_loss: l2 must be finite and >= 0, got {l2}")
    dev = next(student.parameters()).device
    loss = torch.zeros((), device=dev)
    terms: dict[str, float] = {"distill_traj": 0.0, "distill_kl": 0.0, "l2": 0.0}
    if batch is not None:
        distill, parts = distillation_loss(student, teacher, batch, student_modes)
        loss = loss + distill
        terms.update(parts)
    if l2 > 0:
        ref = reference if reference is not None else dict(teacher.named_parameters())
        penalty = weight_penalty(student, ref)
        loss = loss + l2 * penalty
        terms["l2"] = float(penalty.detach())
    terms["stab"] = float(loss.detach())
    return loss, terms


def slice_encoding(encoding: SceneEncoding, start: int, stop: int) -> SceneEncoding:
    """Rows ``[start, stop)`` of an encoder output (to decode only some of a joint forward)."""
    return SceneEncoding(
        tokens=encoding.tokens[start:stop],
        padding_mask=encoding.padding_mask[start:stop],
        ego=encoding.ego[start:stop],
    )


def slice_modes(modes: ModeOutput, start: int, stop: int) -> ModeOutput:
    """Rows ``[start, stop)`` of a decoder output."""
    return ModeOutput(queries=modes.queries[start:stop], logits=modes.logits[start:stop])


def select_modes(modes: ModeOutput, rows: Tensor) -> ModeOutput:
    """Rows ``rows (K,) int64`` of a decoder output."""
    return ModeOutput(queries=modes.queries[rows], logits=modes.logits[rows])


__all__ = [
    "bc_loss",
    "check_tau",
    "different_modes",
    "distillation_loss",
    "infonce_multi",
    "infonce_triplet",
    "select_modes",
    "slice_encoding",
    "slice_modes",
    "stability_loss",
    "triplet_similarities",
    "weight_penalty",
]
