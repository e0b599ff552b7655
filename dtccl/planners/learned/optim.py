"""How the learned planner is trained, step by step: pretraining, fine-tuning and the
training-speed bench all update it through these.

- ``adamw``: the optimiser, AdamW with the fused kernel, over a module or parameter groups;
- ``warmup_cosine`` (``lr_factor``): linear warm-up to the base rate, then cosine decay to
  ``min_lr``, stepped once per optimiser step;
- ``optimizer_step``: one update, zero_grad → backward → gradient-norm clip (when given) →
  step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, overload

import torch
from torch import Tensor


def lr_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """Linear warm-up to 1, then cosine down to ``min_ratio`` at ``total``."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def adamw(
    params: torch.nn.Module | Iterable[dict[str, Any]] | Iterable[torch.nn.Parameter],
    lr: float,
    weight_decay: float,
    *,
    fused: bool = True,
) -> torch.optim.AdamW:
    """AdamW over every parameter of a module, or over parameters or parameter groups (a
    group may set its own ``lr``).

    ``fused``: the fused kernel (CPU and CUDA) saves ~1.5 ms per step here; same update
    rule, but not the same last bits as the unfused one, so a run keeps the kernel it was
    measured with."""
    groups: list[Any] = list(params.parameters() if isinstance(params, torch.nn.Module) else params)
    if fused:
        try:
            return torch.optim.AdamW(groups, lr=lr, weight_decay=weight_decay, fused=True)
        except (RuntimeError, TypeError):  # a torch without the CPU kernel (before 2.4)
            pass
    return torch.optim.AdamW(groups, lr=lr, weight_decay=weight_decay)


def warmup_cosine(
    optimizer: torch.optim.Optimizer,
    total: int,
    warmup_fraction: float,
    lr: float,
    min_lr: float,
) -> torch.optim.lr_scheduler.LambdaLR:
    """``lr_factor`` over ``total`` steps, the first ``warmup_fraction`` of them warm-up,
    down to ``min_lr`` (relative to the base ``lr``)."""
    warmup = int(warmup_fraction * total)
    min_ratio = min_lr / lr
    # A lambda, not a partial: LambdaLR's state_dict leaves functions out (a callable
    # object's attributes would go into every saved train state).
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: lr_factor(step, total, warmup, min_ratio)
    )


@overload
def optimizer_step(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    loss: Tensor,
    grad_clip: float,
    *,
    check_finite: bool = False,
) -> Tensor: ...
@overload
def optimizer_step(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    loss: Tensor,
    grad_clip: None,
    *,
    check_finite: bool = False,
) -> None: ...
def optimizer_step(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    loss: Tensor,
    grad_clip: float | None,
    *,
    check_finite: bool = False,
) -> Tensor | None:
    """One update of ``model`` on ``loss``: zero the gradients, backpropagate, clip the total
    gradient norm at ``grad_clip`` (None: no clip), step; returns the norm before clipping
    (None when not clipped).

    ``check_finite`` (with a clip): raise ``FloatingPointError`` instead of stepping when that
    norm is NaN or infinite (the weights stay as they were)."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = None
    if grad_clip is not None:
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        if check_finite and not math.isfinite(float(grad_norm)):
            raise FloatingPointError(f"gradient norm is {float(grad_norm)}")
    optimizer.step()
    return grad_norm


__all__ = ["adamw", "lr_factor", "optimizer_step", "warmup_cosine"]
