"""Numpy feature / target batches -> torch tensors with the contract's dtypes."""

from __future__ import annotations

import numpy as np
import torch

from dtccl.planners.learned import batch_keys as bk

INT_KEYS = (bk.AGENT_KIND, bk.MAP_TYPE, bk.MAP_ON_ROUTE, bk.MAP_LIGHT, bk.TARGET_REF, bk.TARGET_LON)
BOOL_KEYS = (bk.AGENT_MASK, bk.MAP_MASK, bk.REF_MASK)


def to_tensors(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    """float16 storage -> float32; ints -> int64; masks -> bool; other keys are dropped."""
    out = {}
    for k, v in batch.items():
        if k in INT_KEYS:
            t = torch.from_numpy(np.ascontiguousarray(v, dtype=np.int64))
        elif k in BOOL_KEYS:
            t = torch.from_numpy(np.ascontiguousarray(v, dtype=bool))
        elif k in bk.FEATURE_KEYS or k in bk.TARGET_KEYS:
            t = torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))
        else:
            continue
        out[k] = t.to(device, non_blocking=True)
    return out
