"""What every benchmark figure is stored with: the machine it was measured on. The benchmarks
themselves live beside what they measure (``dtccl.sim_bench``, ``dtccl.fleet.bench``,
``dtccl.imitation.bench``, ``edge_agent.bench``, ...); docs/BENCHMARKS.md."""

from __future__ import annotations

import os
import platform

import numpy as np


def machine() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        numba = version("numba")  # the compiled kernels (without it: the numpy references)
    except PackageNotFoundError:
        numba = None
    try:  # numpy's SIMD paths for arctan2, hypot, cos / sin in float64 need AVX-512
        from numpy._core._multiarray_umath import __cpu_features__

        avx512: bool | None = bool(__cpu_features__.get("AVX512F"))
    except ImportError:  # a private module: absent from some numpy builds
        avx512 = None
    return {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "avx512": avx512,
        "numpy": np.__version__,
        "numba": numba,
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],  # 1, 5, 15 min
    }
