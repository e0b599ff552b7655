"""Numpy feature / target batches -> torch tensors with the contract's dtypes."""

from __future__ import annotations

import numpy as np
import torch

from dtccl.planners.learned import batch_keys as K

INT_KEYS = (K.AGENT_KIND, K.MAP_TYPE, K.MAP_ON_ROUTE, K.MAP_LIGHT, K.TARGET_REF, K.TARGET_LON)
BOOL_KEYS = (K.AGENT_MASK, K.MAP_MASK, K.REF_MASK)


def to_tensors(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    """float16 storage -> float32; ints -> int64; masks -> bool; other keys are dropped."""
    out = {}
    for k, v in batch.items():
        if k in INT_KEYS:
            t = torch.from_numpy(np.ascontiguousarray(v, dtype=np.int64))
        elif k in BOOL_KEYS:
            t = torch.from_numpy(np.ascontiguousarray(v, dtype=bool))
        elif k in K.FEATURE_KEYS or k in K.TARGET_KEYS:
            t = torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))
        else:
            continue
        out[k] = t.to(device, non_blocking=True)
    return out
