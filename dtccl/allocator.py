"""A setting of the whole process that only a program, never the library, may choose: glibc's
allocator keeping freed memory for the simulator's large temporaries (docs/BENCHMARKS.md)."""

from __future__ import annotations

import os
import sys

_ALLOCATOR_TUNED = False


def keep_freed_memory() -> bool:
    """Ask glibc's allocator to keep freed memory for reuse, once per process; True if it
    took effect.

    A batched step allocates and frees many temporaries of 0.1-30 MB (the expert's
    ``(B, P, F, ...)`` tensors). By default glibc serves such sizes with ``mmap`` (or trims
    the heap after them) and hands the pages back to the kernel on ``free``, so each call
    page-faults them in afresh: about 10 % of a B = 256 rollout on the development VM (see
    docs/BENCHMARKS.md). With a fixed mmap threshold of 32 MB and no trimming below 1 GiB
    the pages are reused instead (the process keeps its peak heap).

    This changes the malloc settings of the whole process, so no library code calls it:
    programs opt in at their start (the ``dtccl`` command does, and so ``dtccl bench sim``).
    No-op off Linux / glibc or with ``DTCCL_MALLOC_DEFAULT=1`` in the environment.
    """
    global _ALLOCATOR_TUNED
    if _ALLOCATOR_TUNED:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("DTCCL_MALLOC_DEFAULT") == "1":
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
        ok = libc.mallopt(m_mmap_threshold, 32 << 20) == 1
        ok &= libc.mallopt(m_trim_threshold, 1 << 30) == 1
        ok &= libc.mallopt(m_top_pad, 64 << 20) == 1
    except (OSError, AttributeError):
        return False
    _ALLOCATOR_TUNED = bool(ok)
    return _ALLOCATOR_TUNED
