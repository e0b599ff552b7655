"""Decompression bombs against a real ingest server: ``python bench/bench_bombs.py [--rounds N]``.

Same as ``dtccl bench bombs --json`` (default 3 rounds of 8 concurrent 400 MiB bombs); prints
one JSON document (see docs/BENCHMARKS.md, "Decompression bombs").
"""

from __future__ import annotations

import sys

from dtccl_cli import main

if __name__ == "__main__":
    args = sys.argv[1:] or ["--rounds", "3"]
    sys.exit(main(["bench", "bombs", "--json", *args]))
