"""The link with the buses in their own process: ``python bench/link_processes.py``.

An experiment beside ``dtccl bench link``: the same in-process router, cloud session and
payloads, but the buses' four sessions (and, for ``protocol``, their spools and forwarders)
run in a child process, as they would on other machines. Each side's CPU during the timed
phase is measured apart (``time.process_time`` in each process), so the CPU per clip splits
into the buses' and the cloud's (router included):

- ``raw``: the buses put their payloads (``BLOCK``) to a subscriber that counts them
- ``protocol``: spooled clips, forwarders, the ``ClipReceiver`` on 2 threads, acks; the clock
  stops when every spool is empty (every clip acked)

Rounds are interleaved; prints one JSON document (docs/BENCHMARKS.md, "Link", "CPU per clip").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import random
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from dtccl.benchmarks import machine
from dtccl.protocol.router import InProcessRouter
from edge_agent.bench import (
    DEFAULT_PAYLOAD,
    RAW_KEYS,
    drain,
    probe_key,
    probed_bus,
    put_raw,
    spooled_forwarder,
    wait_until,
)

MODES = ("raw", "protocol")


def _buses(
    endpoint: str, mode: str, buses: int, per_bus: int, seed: int, probed, ready, go, done, out
) -> None:
    """The child: connect, spool (untimed), wait for ``go``, send, report (end, CPU s), and
    keep the sessions open until the parent is ``done`` counting: a ``BLOCK`` put returns once
    queued, so closing at once could drop the last puts still in the session's queue.

    ``probed[i]`` is set by the parent when bus ``i``'s probe arrived: raw puts have no
    resend, so each bus probes until its puts have a route to the subscriber (a sleep was
    not enough under load: CI lost a raw put)."""
    from dtccl.protocol.link import ZenohLink
    from edge_agent.sender import Forwarder

    payload = random.Random(seed).randbytes(DEFAULT_PAYLOAD)
    digest = hashlib.sha256(payload).hexdigest()
    links = [ZenohLink.connect([endpoint]) for _ in range(buses)]
    forwarders: list[Forwarder] = []
    with tempfile.TemporaryDirectory(prefix="dtccl-buses-") as tmp:
        try:
            for link in links:
                link.wait_connected(30.0)
            if mode == "raw":
                for i, link in enumerate(links):
                    while not probed[i].wait(0.2):
                        link.put(probe_key(i), b"?")
            if mode == "protocol":
                max_bytes = buses * per_bus * len(payload) + 1
                for i, link in enumerate(links):
                    forwarders.append(
                        spooled_forwarder(link, Path(tmp), i, per_bus, payload, digest, max_bytes)
                    )
            time.sleep(0.5)  # let the subscriptions reach the router
            ready.set()
            go.wait()
            c0 = time.process_time()

            threads = (
                [threading.Thread(target=drain, args=(f,)) for f in forwarders]
                if mode == "protocol"
                else [
                    threading.Thread(target=put_raw, args=(link, i, per_bus, payload))
                    for i, link in enumerate(links)
                ]
            )
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            out.put((time.perf_counter(), time.process_time() - c0))
            done.wait(60)
        finally:
            for f in forwarders:
                f.spool.close()
            for link in links:
                link.close()


def run_once(
    router: InProcessRouter, mode: str, buses: int, per_bus: int, seed: int = 0
) -> dict[str, Any]:
    from dtccl.protocol.link import ZenohLink
    from dtccl.protocol.receiver import ClipReceiver, MemoryClipStore

    ctx = mp.get_context("spawn")  # a fresh interpreter: no state shared with this one
    ready, go, done, out = ctx.Event(), ctx.Event(), ctx.Event(), ctx.Queue()
    probed = [ctx.Event() for _ in range(buses)]
    total = buses * per_bus
    got, last = [0], [0.0]
    lock = threading.Lock()

    def count(sample) -> None:
        bus = probed_bus(sample.key)
        if bus is not None:
            probed[bus].set()
            return
        with lock:
            got[0] += 1
            last[0] = time.perf_counter()

    with ZenohLink.connect([router.endpoint]) as cloud:
        cloud.wait_connected(30.0)
        receiver = None
        if mode == "raw":
            cloud.subscribe(RAW_KEYS, count)
        else:
            receiver = ClipReceiver(cloud, MemoryClipStore(keep_bytes=False), workers=2)
        child = ctx.Process(
            target=_buses,
            args=(router.endpoint, mode, buses, per_bus, seed, probed, ready, go, done, out),
        )
        child.start()
        try:
            if not ready.wait(120):
                raise RuntimeError("the buses' process did not get ready in 120 s")
            time.sleep(0.3)
            t0, c0 = time.perf_counter(), time.process_time()
            go.set()
            end, bus_cpu = out.get(timeout=180)
            if mode == "raw":  # the last put has returned; wait for it to arrive
                wait_until(lambda: got[0] >= total, 30.0)
                end = max(end, last[0])
            cloud_cpu = time.process_time() - c0
        finally:
            done.set()
            child.join(30)
            if child.is_alive():
                child.kill()
            if receiver is not None:
                receiver.close()
    seconds = end - t0
    arrived = got[0] if mode == "raw" else (receiver.counters["stored"] if receiver else 0)
    return {
        "clips_per_s": round(total / seconds, 1),
        "complete": arrived == total,
        "cpu_ms_per_clip_buses": round(1e3 * bus_cpu / total, 3),
        "cpu_ms_per_clip_cloud": round(1e3 * cloud_cpu / total, 3),  # the router included
        "cores_busy": round((bus_cpu + cloud_cpu) / seconds, 2),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buses", type=int, default=4)
    ap.add_argument("--per-bus", type=int, default=25)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    if min(args.buses, args.per_bus, args.rounds) < 1:
        ap.error("--buses, --per-bus and --rounds must be >= 1")
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in MODES}
    with InProcessRouter() as router:
        for i in range(args.rounds):
            for mode in MODES:
                r = run_once(router, mode, args.buses, args.per_bus)
                runs[mode].append(r)
                print(f"round {i + 1}: {mode:8s} {r['clips_per_s']:8.1f} clips/s", file=sys.stderr)

    def median(mode: str, key: str) -> float:
        return statistics.median(r[key] for r in runs[mode])

    medians = {m: {k: median(m, k) for k in runs[m][0] if k != "complete"} for m in MODES}
    doc = {
        "buses": args.buses,
        "clips_per_bus": args.per_bus,
        "payload_bytes": DEFAULT_PAYLOAD,
        "runs": runs,
        "median": medians,
        "raw_over_protocol": round(
            medians["raw"]["clips_per_s"] / medians["protocol"]["clips_per_s"], 2
        ),
        "machine": machine(),
    }
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())  # its links are closed: no interpreter finalization (see there)
