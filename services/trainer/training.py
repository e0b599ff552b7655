"""The training machinery pretraining (``pretrain``) and fine-tuning (``finetune``) share.

- ``adamw``: the optimiser, AdamW with the fused kernel, over a module or parameter groups;
- ``warmup_cosine`` (``lr_factor``): linear warm-up to the base rate, then cosine decay to
  ``min_lr``, stepped once per optimiser step;
- ``optimizer_step``: one update, zero_grad → backward → gradient-norm clip → step;
- ``union_datasets``: the concatenation of several built datasets' split.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dtccl.planners.learned.config import ConfigError
from dtccl.planners.learned.dataset import DatasetError, LoadedDataset, load_dataset


def lr_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """Linear warm-up to 1, then cosine down to ``min_ratio`` at ``total``."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def adamw(
    params: torch.nn.Module | Iterable[dict[str, Any]], lr: float, weight_decay: float
) -> torch.optim.AdamW:
    """AdamW over every parameter of a module, or over parameter groups (each may set its
    own ``lr``)."""
    groups = params.parameters() if isinstance(params, torch.nn.Module) else params
    # The fused kernel (CPU and CUDA) saves ~1.5 ms per step here; same update rule.
    return torch.optim.AdamW(groups, lr=lr, weight_decay=weight_decay, fused=True)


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


def optimizer_step(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    loss: Tensor,
    grad_clip: float,
    *,
    check_finite: bool = False,
) -> Tensor:
    """One update of ``model`` on ``loss``: zero the gradients, backpropagate, clip the total
    gradient norm at ``grad_clip``, step; returns the norm before clipping.

    ``check_finite``: raise ``FloatingPointError`` instead of stepping when that norm is NaN
    or infinite (the weights stay as they were)."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    if check_finite and not math.isfinite(float(grad_norm)):
        raise FloatingPointError(f"gradient norm is {float(grad_norm)}")
    optimizer.step()
    return grad_norm


def union_datasets(dirs: list[Path], split: str) -> LoadedDataset:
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


__all__ = ["adamw", "lr_factor", "optimizer_step", "union_datasets", "warmup_cosine"]
