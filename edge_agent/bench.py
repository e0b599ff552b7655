"""The link benchmark: clips per second and MB/s from N buses to one subscriber on loopback,
beside raw Zenoh puts of the same payloads.

Both runs use an in-process router and one client session per bus plus one for the cloud;
with ``tls`` every session is mutual TLS with the fleet's access control (a throwaway CA), as
in production, the raw runs included (they put under the buses' own clip keys).

- ``raw``: each bus puts its payloads (``CongestionControl.BLOCK``) to a subscriber that
  counts them; the clock stops when the last one has arrived
- ``raw_sha256``: the same, but the subscriber also hashes each payload (sha256, on as many
  threads as the receiver has workers) and the clock stops when the last one is hashed: what
  any link that verifies every byte end to end can reach here, the receiver's sha256 being
  as costly as the transfer itself on loopback
- ``protocol``: the clips are spooled first (not timed: that is the bus's disk, not the link),
  then each bus's ``Forwarder`` sends them (header, BLOCK, at most ``max_in_flight`` awaiting
  an ack) to a ``ClipReceiver`` (key and header checks, sha256, dedupe, store in memory, ack);
  the clock stops when every bus's spool is empty, i.e. every clip was acked and deleted

Each is run ``repeats`` times, interleaved, and the median run is reported (a shared
machine's load moves both). The payload is seeded random bytes of a typical clip's size (or a
real clip file).
"""

from __future__ import annotations

import contextlib
import hashlib
import random
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dtccl.benchmarks import machine
from dtccl.protocol.identity import Identity
from dtccl.protocol.keys import ALL_CLIPS, clip_key, parse_fleet_key
from dtccl.protocol.link import ZenohLink
from dtccl.protocol.receiver import ClipReceiver, MemoryClipStore
from dtccl.protocol.router import InProcessRouter
from edge_agent.sender import Backoff, Forwarder
from edge_agent.spool import Spool

DEFAULT_PAYLOAD = 650_000  # bytes: the 131-frame clip of docs/CLIPS.md is ~656 kB


def wait_until(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.001)
    return pred()


def _figures(n: int, size: int, seconds: float, cpu_s: float) -> dict[str, float | None]:
    """Rates over the timed phase, and the CPU the whole process (buses, router and cloud:
    all in-process) spent in it: ``cores_busy`` near the machine's core count means the run
    was bound by CPU, not by waiting."""
    return {
        "seconds": round(seconds, 4),
        "clips_per_s": round(n / seconds, 1),
        "mb_per_s": round(n * size / seconds / 1e6, 1),
        "cpu_s": round(cpu_s, 4),
        "cpu_ms_per_clip": round(1e3 * cpu_s / n, 3) if n else None,
        "cores_busy": round(cpu_s / seconds, 2),
    }


# The raw runs put under the buses' own clip keys, which the fleet's access control lets a
# bus put and only ingest receive, so the same runs work over TLS + ACL (``tls=True``).
RAW_KEYS = ALL_CLIPS  # the raw runs' subscription: the puts and the probes
_PROBE = "probe"  # the clip id of a bus's probe


def bench_bus_id(bus: int) -> str:
    return f"bus-{bus:03d}"


def probe_key(bus: int) -> str:
    """Bus ``bus``'s probe: once one arrives, that bus's puts have a route (raw puts have no
    resend: one sent before the route is dropped, not blocked)."""
    return clip_key(bench_bus_id(bus), _PROBE)


def probed_bus(key: str) -> int | None:
    """The bus whose probe ``key`` is, or None for a payload."""
    bus_id, item = parse_fleet_key(key, "clips")
    return int(bus_id.removeprefix("bus-")) if item == _PROBE else None


def put_raw(link: ZenohLink, bus: int, per_bus: int, payload: bytes) -> None:
    """Bus ``bus``'s raw puts (``BLOCK``)."""
    for j in range(per_bus):
        link.put(clip_key(bench_bus_id(bus), f"raw-{j}"), payload, block=True)


@dataclass(frozen=True)
class BenchNet:
    """The router and who connects to it: plain TCP, or (``tls``) the identities of a
    throwaway fleet CA, the router enforcing mutual TLS and the fleet's access control as
    in production; the cloud end is ingest, the buses ``bus-000`` ..."""

    router: InProcessRouter
    cloud: Identity | None = None
    buses: tuple[Identity, ...] = ()

    def cloud_link(self) -> ZenohLink:
        return ZenohLink.connect([self.router.endpoint], tls=self.cloud)

    def bus_link(self, bus: int) -> ZenohLink:
        tls = self.buses[bus] if self.buses else None
        return ZenohLink.connect([self.router.endpoint], tls=tls)


def tls_net(folder: Path, buses: int) -> BenchNet:
    """A fleet CA under ``folder`` with a router, ingest and ``buses`` bus identities, and an
    unstarted TLS + ACL router on its roster."""
    from dtccl.protocol import identity as ident

    ca = folder / "ca"
    ident.create_ca(ca)
    router_id = ident.enroll_cloud(ca, folder / "router", "router")
    ingest = ident.enroll_cloud(ca, folder / "ingest", "ingest")
    ids = tuple(
        ident.enroll_bus(ca, folder / bench_bus_id(i), bench_bus_id(i), vehicle_class="bench")
        for i in range(buses)
    )
    router = InProcessRouter(tls=router_id, roster=ident.read_roster(ca))
    return BenchNet(router, ingest, ids)


def spooled_forwarder(
    link: ZenohLink,
    root: Path,
    bus: int,
    per_bus: int,
    payload: bytes,
    digest: str,
    max_bytes: int,
    max_in_flight: int = 16,
) -> Forwarder:
    """Bus ``bus``'s spool under ``root``, holding ``per_bus`` clips of ``payload``, and its
    forwarder."""
    spool = Spool(root / bench_bus_id(bus), max_bytes=max_bytes)
    for j in range(per_bus):
        spool.put(f"{bench_bus_id(bus)}-c{j:05d}", payload, digest)
    return Forwarder(
        link,
        spool,
        bench_bus_id(bus),
        backoff=Backoff(5.0, 5.0),  # no resend unless an ack is really lost
        max_in_flight=max_in_flight,
        seed=bus,
    )


def drain(forwarder: Forwarder) -> None:
    """Pump until the spool is empty (every clip acked)."""
    while forwarder.spool.depth:
        forwarder.wake.clear()
        if not forwarder.pump():
            forwarder.wake.wait(0.05)  # until an ack frees a slot


def raw_run(
    net: BenchNet, buses: int, per_bus: int, payload: bytes, hash_workers: int = 0
) -> dict[str, Any]:
    """Raw puts to a counting subscriber. With ``hash_workers`` > 0 the subscriber also
    sha256-hashes every payload on that many threads, as the receiver does, and a payload
    counts once hashed: the floor any hash-verified link has on this machine."""
    got = [0]
    probed: set[int] = set()  # the buses whose probe arrived: their puts have a route
    lock = threading.Lock()
    pool = ThreadPoolExecutor(hash_workers) if hash_workers > 0 else None

    def arrived() -> None:
        with lock:
            got[0] += 1

    def hashed(data: bytes) -> None:
        hashlib.sha256(data).hexdigest()
        arrived()

    def count(sample) -> None:
        bus = probed_bus(sample.key)
        if bus is not None:
            with lock:
                probed.add(bus)
        elif pool is not None:
            pool.submit(hashed, sample.payload)
        else:
            arrived()

    total = buses * per_bus
    with net.cloud_link() as cloud:
        cloud.subscribe(RAW_KEYS, count)
        links = [net.bus_link(i) for i in range(buses)]
        try:
            for link in (cloud, *links):
                link.wait_connected(30.0)
            # Until every bus's puts have a route. Per bus: a late probe of the bus before
            # must not pass for this one's.
            for i, link in enumerate(links):
                give_up = time.monotonic() + 30.0
                while not wait_until(lambda i=i: i in probed, 0.2):
                    if time.monotonic() > give_up:  # e.g. an access control that drops them
                        raise RuntimeError(f"bench: bus {i}'s probes never arrived in 30 s")
                    link.put(probe_key(i), b"?")

            t0, c0 = time.perf_counter(), time.process_time()
            threads = [
                threading.Thread(target=put_raw, args=(link, i, per_bus, payload))
                for i, link in enumerate(links)
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            complete = wait_until(lambda: got[0] >= total, 60.0)
            seconds, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        finally:
            for link in links:
                link.close()
            if pool is not None:
                pool.shutdown(wait=True)
    return {
        **_figures(got[0], len(payload), seconds, cpu_s),
        "received": got[0],
        "complete": complete,
    }


def protocol_run(
    net: BenchNet,
    buses: int,
    per_bus: int,
    payload: bytes,
    max_in_flight: int,
    workers: int,
    spool_dir: str | None = None,
) -> dict[str, Any]:
    digest = hashlib.sha256(payload).hexdigest()
    total = buses * per_bus
    with (
        tempfile.TemporaryDirectory(prefix="dtccl-bench-", dir=spool_dir) as tmp,
        net.cloud_link() as cloud,
    ):
        store = MemoryClipStore(keep_bytes=False)
        receiver = ClipReceiver(cloud, store, workers=workers)
        links = [net.bus_link(i) for i in range(buses)]
        forwarders: list[Forwarder] = []
        try:
            for i, link in enumerate(links):
                forwarders.append(
                    spooled_forwarder(
                        link, Path(tmp), i, per_bus, payload, digest,
                        max_bytes=total * len(payload) + 1, max_in_flight=max_in_flight,
                    )
                )  # fmt: skip
            for link in (cloud, *links):
                link.wait_connected(30.0)
            time.sleep(0.5)  # let the subscriptions reach the router

            t0, c0 = time.perf_counter(), time.process_time()
            threads = [threading.Thread(target=drain, args=(f,)) for f in forwarders]
            for t in threads:
                t.start()
            for t in threads:
                t.join(timeout=120)
            wait_until(lambda: sum(f.counters["acked"] for f in forwarders) >= total, 10.0)
            seconds, cpu_s = time.perf_counter() - t0, time.process_time() - c0
            acked = sum(f.counters["acked"] for f in forwarders)
            resent = sum(f.counters["resent"] for f in forwarders)
        finally:
            receiver.close()
            for link in links:
                link.close()
            for f in forwarders:
                f.spool.close()
    return {
        **_figures(acked, len(payload), seconds, cpu_s),
        "acked": acked,
        "stored": receiver.counters["stored"],
        "resent": resent,
        "complete": acked == total,
    }


def _median(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median rate, and every run's rate and completeness beside it (an
    incomplete run is visible even when the median hides it)."""
    ordered = sorted(runs, key=lambda r: r["clips_per_s"])
    return {
        **ordered[len(ordered) // 2],
        "runs_clips_per_s": [r["clips_per_s"] for r in runs],
        "runs_complete": [r["complete"] for r in runs],
    }


def bench_link(
    *,
    buses: int = 4,
    per_bus: int = 25,
    payload_bytes: int = DEFAULT_PAYLOAD,
    clip_file: str | None = None,
    max_in_flight: int = 16,
    workers: int = 2,
    repeats: int = 3,
    seed: int = 0,
    spool_dir: str | None = None,
    tls: bool = False,
) -> dict[str, Any]:
    """``spool_dir``: the folder the buses' spools go under (default: the system temp
    folder), to see what the bus's disk costs (docs/BENCHMARKS.md, "Link"). ``tls``: every
    run over mutual TLS with the fleet's access control (a throwaway CA), raw Zenoh too."""
    if buses < 1 or per_bus < 1:
        raise ValueError(f"--buses and --per-bus must be >= 1, got {buses} and {per_bus}")
    if clip_file:
        payload = Path(clip_file).read_bytes()
    else:
        if payload_bytes < 1:
            raise ValueError(f"--payload-kb must be > 0, got {payload_bytes} bytes")
        payload = random.Random(seed).randbytes(payload_bytes)
    if repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    if spool_dir is not None and not Path(spool_dir).is_dir():
        raise ValueError(f"--spool-dir {spool_dir!r} is not a folder")
    raws, hashed, protos = [], [], []
    with contextlib.ExitStack() as stack:
        if tls:
            pki = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dtccl-pki-")))
            net = tls_net(pki, buses)
        else:
            net = BenchNet(InProcessRouter())
        stack.enter_context(net.router)
        for _ in range(repeats):  # interleaved, so that a busy moment hits all three
            raws.append(raw_run(net, buses, per_bus, payload))
            hashed.append(raw_run(net, buses, per_bus, payload, hash_workers=max(workers, 1)))
            protos.append(
                protocol_run(net, buses, per_bus, payload, max_in_flight, workers, spool_dir)
            )
    raw, raw_hashed, proto = _median(raws), _median(hashed), _median(protos)

    def over_protocol(base: dict[str, Any]) -> float | None:
        return (
            round(base["clips_per_s"] / proto["clips_per_s"], 2) if proto["clips_per_s"] else None
        )

    ratio = over_protocol(raw)
    return {
        "buses": buses,
        "clips_per_bus": per_bus,
        "payload_bytes": len(payload),
        "max_in_flight": max_in_flight,
        "receiver_workers": workers,
        "repeats": repeats,
        "spool_dir": str(Path(spool_dir or tempfile.gettempdir()).resolve()),
        "tls": tls,
        "raw_zenoh": raw,
        "raw_zenoh_sha256": raw_hashed,
        "protocol": proto,
        "raw_over_protocol": ratio,
        "raw_sha256_over_protocol": over_protocol(raw_hashed),
        # The median runs' CPU per clip. clips/s = cores busy / CPU per clip, so raw / protocol
        # = (protocol's CPU per clip / raw's) x (raw's cores busy / protocol's): on a machine
        # whose cores both runs keep busy, the CPU ratio is the rate ratio (docs/BENCHMARKS.md,
        # "Link", "CPU per clip").
        "cpu_ms_per_clip": {
            name: run["cpu_ms_per_clip"]
            for name, run in (
                ("raw_zenoh", raw),
                ("raw_zenoh_sha256", raw_hashed),
                ("protocol", proto),
            )
        },
        "goal": {"clips_per_s": 200, "within_x_of_raw": 2.0},
        "goal_met": bool(
            proto["complete"] and proto["clips_per_s"] >= 200 and (ratio or 99) <= 2.0
        ),
        "machine": machine(),
    }


__all__ = ["BenchNet", "bench_link", "tls_net"]
