"""Closed-loop simulation throughput: ``python bench/bench_sim.py [--scenarios N]``.

Same as ``dtccl bench sim --json``; prints one JSON document (see docs/BENCHMARKS.md).
"""

from __future__ import annotations

import sys

from dtccl_cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "sim", "--json", *sys.argv[1:]]))
