"""One fine-tuning step's loss: the rows of the step in one forward pass (anchors, positives,
negatives, replayed samples), then each method's terms on them (imitation, ``L_CL``,
``L_stab``) and the gradient-norm ratio DTCCL-plus sets ``w2`` from (docs/LEARNING.md)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.model import PlutoModel
from services.trainer import losses
from services.trainer.finetune_config import FinetuneConfig


def cat_rows(parts: Sequence[Mapping[str, Tensor]], keys) -> dict[str, Tensor]:
    return {k: torch.cat([p[k] for p in parts]) for k in keys}


# Modules the contrastive and the imitation gradients cannot both reach (w2_grad_ratio
# compares the two over the rest).
HEADS = ("projection", "trajectory_head", "score_head")


# Rows of the joint forward pass of a step, in order (those the method uses).
ROLES = ("anchor", "positive", "negative", "replay")


@dataclass(frozen=True)
class StepPlan:
    """What a run's steps compute, resolved once from the config."""

    use_pos: bool
    use_neg: bool
    contrast: bool  # the contrastive term is on (w2 > 0)
    contrast_on: str
    in_batch: bool
    neg_imitation: bool
    stab: bool


def step_plan(config: FinetuneConfig) -> StepPlan:
    return StepPlan(
        use_pos=config.uses_positives,
        use_neg=config.uses_negatives,
        contrast=config.contrastive and config.w2 > 0,
        contrast_on=config.option("contrast_on"),
        in_batch=bool(config.option("in_batch_negatives")),
        neg_imitation=config.contrastive and bool(config.option("negative_imitation")),
        stab=config.stab_weight > 0,
    )


def flat_mode(targets: Mapping[str, Tensor], num_modes: int) -> Tensor:
    return targets[bk.TARGET_REF] * num_modes + targets[bk.TARGET_LON]  # (N,)


def state_keep(n: int, roles: int, rate: float, generator: torch.Generator) -> Tensor:
    """``(roles · n,) bool``: one state-dropout draw per triplet, shared by its views."""
    keep = torch.rand(n, generator=generator) >= rate
    return keep.repeat(roles)


def joint_forward(
    model: PlutoModel,
    parts: Mapping[str, Mapping[str, Tensor]],
    keep: Tensor | None,
) -> tuple[dict[str, tuple[int, int]], dict[str, Tensor], Any, Any]:
    """One forward pass over the step's rows: their bounds, features, encoding and modes."""
    order = [r for r in ROLES if r in parts]
    sizes = [len(parts[r][bk.EGO_STATE]) for r in order]
    ends = np.cumsum(sizes)
    bounds = {r: (int(e - n), int(e)) for r, n, e in zip(order, sizes, ends, strict=True)}
    features = cat_rows([parts[r] for r in order], bk.FEATURE_KEYS)
    encoding = model.encode(features, keep)
    modes = model.decode(features, encoding)
    return bounds, features, encoding, modes


def imitation_term(
    model: PlutoModel,
    parts: Mapping[str, Mapping[str, Tensor]],
    bounds: Mapping[str, tuple[int, int]],
    features: Mapping[str, Tensor],
    modes: Any,
    plan: StepPlan,
) -> tuple[Tensor, dict[str, float]]:
    """Imitation of the disengagement rows (anchors, positives, labelled negatives) and of
    the replayed samples, weighted by their counts."""
    rows, targets = [], []
    for role in ("anchor", "positive") if plan.use_pos else ("anchor",):
        lo, hi = bounds[role]
        rows.append(torch.arange(lo, hi))
        targets.append({k: parts[role][k] for k in bk.TARGET_KEYS})
    if plan.neg_imitation:
        lo, _ = bounds["negative"]
        labeled = parts["negative"]["labeled"]
        idx = torch.nonzero(labeled, as_tuple=False)[:, 0]
        rows.append(lo + idx)
        targets.append({k: parts["negative"][k][idx] for k in bk.TARGET_KEYS})
    dis_rows = torch.cat(rows)
    dis_batch = {
        **{k: v[dis_rows] for k, v in features.items()},
        **cat_rows(targets, bk.TARGET_KEYS),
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


def contrastive_term(
    model: PlutoModel,
    parts: Mapping[str, Mapping[str, Tensor]],
    bounds: Mapping[str, tuple[int, int]],
    encoding: Any,
    modes: Any,
    plan: StepPlan,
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
        mode_a = flat_mode(parts["anchor"], m)
        mode_p = flat_mode(parts["positive"], m)
        blocks += [losses.different_modes(mode_a, mode_a), losses.different_modes(mode_a, mode_p)]
        cands += [za, zp]
    l_cl, terms = losses.infonce_multi(za, zp, torch.cat(cands), torch.cat(blocks, dim=1), tau)
    return l_cl, {"cl": float(l_cl.detach()), **terms}


def stability_term(
    model: PlutoModel,
    teacher: PlutoModel,
    reference: Mapping[str, Tensor],
    config: FinetuneConfig,
    stab_rows: Mapping[str, Tensor] | None,
) -> tuple[Tensor, dict[str, float]]:
    """``L_stab`` on ``stab_rows`` (π_t's own states, or the replayed samples), the student
    in eval mode when ``stab_eval_mode`` (the teacher always is)."""
    batch = None if stab_rows is None else {k: stab_rows[k] for k in bk.FEATURE_KEYS}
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


def step_loss(
    model: PlutoModel,
    teacher: PlutoModel,
    reference: Mapping[str, Tensor],
    config: FinetuneConfig,
    parts: dict[str, dict[str, Tensor]],
    *,
    plan: StepPlan | None = None,
    keep: Tensor | None = None,
    w2: float | None = None,
    pieces: bool = False,
) -> tuple[Tensor, dict[str, float]]:
    """The step's loss from its parts (``anchor``, ``positive``, ``negative``, ``replay``,
    ``distill``), the first four encoded in one forward pass; ``w2``: the contrastive
    weight in force (default ``config.w2``); ``pieces``: return ``(imitation, contrastive)``
    as a pair in the first slot instead (for the gradient-norm ratio)."""
    plan = plan or step_plan(config)
    joint = {r: parts[r] for r in ROLES if r in parts}
    bounds, features, encoding, modes = joint_forward(model, joint, keep)
    l_imit, terms = imitation_term(model, joint, bounds, features, modes, plan)
    l_cl = None
    if plan.contrast:
        l_cl, t_cl = contrastive_term(model, joint, bounds, encoding, modes, plan, config.tau)
        terms.update(t_cl)
    if pieces:
        return (l_imit, l_cl), terms  # type: ignore[return-value]
    loss = config.w1 * l_imit if config.contrastive else l_imit
    if l_cl is not None:
        loss = loss + (config.w2 if w2 is None else w2) * l_cl
    if plan.stab:
        stab_rows = parts.get("distill", parts.get("replay"))
        l_stab, t_stab = stability_term(model, teacher, reference, config, stab_rows)
        loss = loss + config.stab_weight * l_stab
        terms.update(t_stab)
    return loss, terms


def grad_ratio(model: PlutoModel, l_imit: Tensor, l_cl: Tensor) -> tuple[float, float, float]:
    """``‖∇L_BC‖ / ‖∇L_CL‖`` over the weights both reach (not the heads), and the norms."""
    shared = [p for n, p in model.named_parameters() if p.requires_grad and not n.startswith(HEADS)]
    g_imit = torch.autograd.grad(l_imit, shared, retain_graph=True, allow_unused=True)
    g_cl = torch.autograd.grad(l_cl, shared, retain_graph=False, allow_unused=True)

    def norm(grads: Sequence[Tensor | None]) -> float:
        return float(torch.sqrt(sum((g.square().sum() for g in grads if g is not None),
                                    torch.zeros(()))))  # fmt: skip

    n_imit, n_cl = norm(g_imit), norm(g_cl)
    return (n_imit / n_cl if n_cl > 0 else 1.0), n_imit, n_cl
