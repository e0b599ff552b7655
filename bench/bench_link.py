"""Fleet-link throughput: ``python bench/bench_link.py [--buses N] [--per-bus M]``.

Same as ``dtccl bench link --json``; prints one JSON document (see docs/BENCHMARKS.md, "Link").
"""

from __future__ import annotations

import sys

from dtccl_cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "link", "--json", *sys.argv[1:]]))
