"""Where the link's distance to raw Zenoh goes: ``python bench/link_gap.py [--per-bus M]``.

An experiment, not a product path: the same loopback set-up as ``dtccl bench link`` (one
in-process router, 4 bus sessions, one cloud session, 650 kB payloads), with one thing
changed per variant, interleaved round by round so that a busy moment hits all of them:

- ``raw``: raw Zenoh puts to a counting subscriber (the bench's baseline);
- ``protocol``: the bench's protocol case as shipped (spool in the temp folder, 16 unacked
  per bus, the receiver on 2 threads);
- ``spool_tmpfs``: the buses' spools on ``/dev/shm`` (no disk: what the bus's disk costs);
- ``no_hash``: the receiver's sha256 replaced by the header's own digest, i.e. no integrity
  check at all (an upper bound for what any cheaper hash could gain; never do this for real);
- ``window_64``: 64 unacked clips per bus instead of 16;
- ``in_callback``: the receiver handles each clip in the Zenoh callback (``workers=0``);
- ``in_callback_window_64``: both.

Prints one JSON document: every run's clips/s and the median per variant, with the ratio
raw / variant. Results: docs/BENCHMARKS.md, "Link", 2026-12-22 (later).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import random
import statistics
import sys
from collections.abc import Iterator
from typing import Any

import dtccl.protocol.receiver as receiver_module
from dtccl.benchmarks import machine
from dtccl.protocol.router import InProcessRouter
from edge_agent.bench import DEFAULT_PAYLOAD, BenchNet, protocol_run, raw_run


class _NoHash:
    """Stands in for ``hashlib`` inside the receiver: every "digest" is the expected one."""

    def __init__(self, digest: str) -> None:
        self.digest = digest

    def sha256(self, data: bytes) -> Any:
        digest = self.digest

        class _Done:
            def hexdigest(self) -> str:
                return digest

        return _Done()


@contextlib.contextmanager
def _receiver_without_hash(digest: str) -> Iterator[None]:
    real = receiver_module.hashlib
    receiver_module.hashlib = _NoHash(digest)  # type: ignore[assignment]
    try:
        yield
    finally:
        receiver_module.hashlib = real


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-bus", type=int, default=100)
    ap.add_argument("--buses", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    payload = random.Random(args.seed).randbytes(DEFAULT_PAYLOAD)
    digest = hashlib.sha256(payload).hexdigest()
    tmpfs = "/dev/shm" if os.path.isdir("/dev/shm") else None
    n, m = args.buses, args.per_bus

    variants: dict[str, Any] = {
        "raw": lambda r: raw_run(r, n, m, payload),
        "protocol": lambda r: protocol_run(r, n, m, payload, 16, 2),
        "window_64": lambda r: protocol_run(r, n, m, payload, 64, 2),
        "in_callback": lambda r: protocol_run(r, n, m, payload, 16, 0),
        "in_callback_window_64": lambda r: protocol_run(r, n, m, payload, 64, 0),
    }
    if tmpfs:
        variants["spool_tmpfs"] = lambda r: protocol_run(r, n, m, payload, 16, 2, tmpfs)

    def no_hash(r: InProcessRouter) -> dict[str, Any]:
        with _receiver_without_hash(digest):
            return protocol_run(r, n, m, payload, 16, 2)

    variants["no_hash"] = no_hash

    runs: dict[str, list[float]] = {k: [] for k in variants}
    cpu: dict[str, list[float]] = {k: [] for k in variants}
    complete: dict[str, list[bool]] = {k: [] for k in variants}
    with InProcessRouter() as router:
        net = BenchNet(router)
        for i in range(args.rounds):
            for name, run in variants.items():
                result = run(net)
                runs[name].append(result["clips_per_s"])
                cpu[name].append(result["cpu_ms_per_clip"])
                complete[name].append(bool(result["complete"]))
                print(f"round {i + 1}: {name:22s} {result['clips_per_s']:8.1f} clips/s",
                      file=sys.stderr)  # fmt: skip
    medians = {k: statistics.median(v) for k, v in runs.items()}
    doc = {
        "buses": n,
        "clips_per_bus": m,
        "payload_bytes": len(payload),
        "rounds": args.rounds,
        "clips_per_s": runs,
        "complete": complete,
        "median_clips_per_s": medians,
        "cpu_ms_per_clip": cpu,
        "median_cpu_ms_per_clip": {k: statistics.median(v) for k, v in cpu.items()},
        "raw_over_variant": {
            k: round(medians["raw"] / v, 2) for k, v in medians.items() if k != "raw" and v
        },
        "machine": machine(),
    }
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())  # its links are closed: no interpreter finalization (see there)
