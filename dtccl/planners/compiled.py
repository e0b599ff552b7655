"""Access to the compiled kernels (``dtccl.planners.kernels``) without importing numba
before they are needed."""

from __future__ import annotations

import os
from functools import cache
from types import ModuleType


@cache
def kernels() -> ModuleType | None:
    """``dtccl.planners.kernels`` (numba, imported on first use), or None where numba is
    missing or ``DTCCL_KERNELS=0``: the numpy references then run, with the same values."""
    if os.environ.get("DTCCL_KERNELS", "1") == "0":
        return None
    try:
        from dtccl.planners import kernels as module
    except ImportError:
        return None
    return module
