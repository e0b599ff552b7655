"""What one ``Forwarder.pump`` costs with a long spool: ``python bench/forwarder_pump.py``.

A pump follows every ack, so its cost with a full send window (nothing to send) is paid once
per clip while a bus drains a backlog, e.g. after a long outage. The spool holds ``N`` small
clips on the memory link, with no receiver (nothing is acked): the window fills at the first
pump, and the later pumps only check what is due. Prints one JSON document: microseconds per
pump for each spool size (docs/BENCHMARKS.md, "Link").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time

from dtccl.benchmarks import machine
from dtccl.protocol.link import MemoryHub
from edge_agent.sender import Backoff, Forwarder
from edge_agent.spool import Spool


def pump_cost_us(spooled: int, pumps: int) -> float:
    data = b"c" * 100
    digest = hashlib.sha256(data).hexdigest()
    with tempfile.TemporaryDirectory(prefix="dtccl-pump-") as tmp:
        spool = Spool(tmp, max_bytes=1 << 30)
        try:
            for i in range(spooled):
                spool.put(f"c{i:06d}", data, digest)
            forwarder = Forwarder(MemoryHub().link(), spool, "bus-1", backoff=Backoff(1e6, 1e6))
            forwarder.pump()  # the window fills; no ack will come
            t0 = time.perf_counter()
            for _ in range(pumps):
                forwarder.pump()
            return 1e6 * (time.perf_counter() - t0) / pumps
        finally:
            spool.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 100, 1000, 4000])
    ap.add_argument("--pumps", type=int, default=200)
    args = ap.parse_args(argv)
    if min(args.sizes) < 1 or args.pumps < 1:
        ap.error("--sizes and --pumps must be >= 1")
    doc = {
        "pumps": args.pumps,
        "us_per_pump": {str(n): round(pump_cost_us(n, args.pumps), 1) for n in args.sizes},
        "machine": machine(),
    }
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
