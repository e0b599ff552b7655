"""``dtccl bench ingest``: clips per second into the registry (SQLite) and the object store,
three ways, each on a fresh database and store:

- **direct**: ``intake_clip`` called in a loop (the floor: what both adapters add to)
- **zenoh**: a bus-side Zenoh client puts the clips (``ClipHeader``, BLOCK) through an
  in-process router to the ``ClipBridge`` on another client session; the clock stops at the
  last ack. At most ``max_in_flight`` clips await an ack, as the edge agent's forwarder does
- **rest**: ``POST /clips`` to the ingest app served by uvicorn on 127.0.0.1 (a free port,
  its own thread), one keep-alive HTTP connection (httpx), one clip at a time

The clips are real: one clip file (``clip_file``, or one made by a short blind drive) read
once and rewritten under ``3 × clips`` distinct clip ids (untimed), so nothing dedupes.
"""

from __future__ import annotations

import hashlib
import logging
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

BUS = "bus-bench"


def _variants(record: Any, n: int, folder: Path) -> list[tuple[str, bytes]]:
    from dtccl.clips.writer import write_clip

    out = []
    for i in range(n):
        clip_id = f"{BUS}-c{i:05d}"
        rec = replace(record, metadata=replace(record.metadata, clip_id=clip_id, bus_id=BUS))
        out.append((clip_id, write_clip(rec, folder / f"{clip_id}.mcap").read_bytes()))
    return out


def _base_record(clip_file: str | None, folder: Path, seed: int) -> Any:
    from dtccl.clips.reader import read_clip

    if clip_file:
        return read_clip(clip_file)
    from services.augment.bench import make_clips

    for km in (2.0, 6.0):
        paths = make_clips(folder / f"drive-{km}", buses=1, km=km, seed=seed)
        if paths:
            return read_clip(paths[0])
    raise RuntimeError("bench_ingest: the drive made no clip; pass a clip file")


class _Cloud:
    """A fresh registry (SQLite) with the bench bus, a store and an enqueue recorder."""

    def __init__(self, folder: Path) -> None:
        from services.ingest.intake import EnqueueRecorder
        from services.registry import Registry, upgrade_database
        from services.store import FilesystemObjectStore

        folder.mkdir(parents=True)
        self.url = f"sqlite:///{folder / 'registry.db'}"
        upgrade_database(self.url)
        self.registry = Registry(self.url)
        _, self.token = self.registry.register_bus(BUS)
        self.store = FilesystemObjectStore(folder / "store")
        self.recorder = EnqueueRecorder()
        self.folder = folder

    def rows(self) -> int:
        return self.registry.list_clips(limit=1).total

    def close(self) -> None:
        self.registry.dispose()


def _direct(cloud: _Cloud, clips: list[tuple[str, bytes]], max_bytes: int) -> float:
    from services.ingest.intake import intake_clip

    t0 = time.perf_counter()
    for _, data in clips:
        intake_clip(
            [data], bus_id=BUS, registry=cloud.registry, store=cloud.store,
            max_bytes=max_bytes, enqueue=cloud.recorder,
        )  # fmt: skip
    return time.perf_counter() - t0


def _zenoh(
    cloud: _Cloud, clips: list[tuple[str, bytes]], max_bytes: int, workers: int, in_flight: int
) -> tuple[float, dict[str, int]]:
    from dtccl.protocol.keys import acks_of, clip_key
    from dtccl.protocol.link import ZenohLink
    from dtccl.protocol.messages import CLIP_ENCODING, ClipAck, ClipHeader, decode, encode
    from dtccl.protocol.router import InProcessRouter
    from services.ingest.bridge import ClipBridge

    statuses: dict[str, int] = {}
    done = threading.Condition()

    def on_ack(sample) -> None:
        status = decode(ClipAck, sample.payload).status
        with done:
            statuses[status] = statuses.get(status, 0) + 1
            done.notify_all()

    def acked() -> int:
        return sum(statuses.values())

    with InProcessRouter() as router:
        cloud_link = ZenohLink.connect([router.endpoint])
        bus = ZenohLink.connect([router.endpoint])
        try:
            if not (cloud_link.wait_connected(20) and bus.wait_connected(20)):
                raise RuntimeError("bench_ingest: no Zenoh session on the loopback router")
            bridge = ClipBridge(
                cloud_link, registry=cloud.registry, store=cloud.store, max_bytes=max_bytes,
                enqueue=cloud.recorder, workers=workers,
            )  # fmt: skip
            bus.subscribe(acks_of(BUS), on_ack)
            time.sleep(0.3)  # let the subscriptions reach the router before the first put
            headers = [
                encode(ClipHeader(bus_id=BUS, clip_id=c, sha256=hashlib.sha256(d).hexdigest(),
                                  length=len(d)))
                for c, d in clips
            ]  # fmt: skip
            t0 = time.perf_counter()
            for sent, ((clip_id, data), header) in enumerate(zip(clips, headers, strict=True)):

                def room(sent: int = sent) -> bool:
                    return sent - acked() < in_flight

                with done:  # the forwarder's window: at most in_flight unacked
                    done.wait_for(room, timeout=60)
                bus.put(clip_key(BUS, clip_id), data, attachment=header,
                        encoding=CLIP_ENCODING, block=True)  # fmt: skip
            with done:
                if not done.wait_for(lambda: acked() >= len(clips), timeout=300):
                    raise RuntimeError(f"bench_ingest: {acked()} of {len(clips)} acks")
            seconds = time.perf_counter() - t0
            bridge.close()
        finally:
            bus.close()
            cloud_link.close()
    return seconds, statuses


def _rest(cloud: _Cloud, clips: list[tuple[str, bytes]], max_bytes: int) -> tuple[float, dict]:
    import httpx
    import uvicorn

    from dtccl.protocol.router import free_port
    from services.ingest.app import create_app
    from services.ingest.config import IngestSettings

    settings = IngestSettings(
        data_dir=cloud.folder, database_url=cloud.url, max_clip_bytes=max_bytes,
        migrate_on_start=False,
    )  # fmt: skip
    app = create_app(settings, registry=cloud.registry, store=cloud.store, enqueue=cloud.recorder)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="bench-uvicorn", daemon=True)
    thread.start()
    codes: dict[int, int] = {}
    try:
        end = time.monotonic() + 20
        while not server.started and time.monotonic() < end:
            time.sleep(0.02)
        if not server.started:
            raise RuntimeError("bench_ingest: uvicorn did not start")
        headers = {"X-Bus-Id": BUS, "Authorization": f"Bearer {cloud.token}",
                   "Content-Type": "application/octet-stream"}  # fmt: skip
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as client:
            t0 = time.perf_counter()
            for _, data in clips:
                code = client.post("/clips", content=data, headers=headers).status_code
                codes[code] = codes.get(code, 0) + 1
            seconds = time.perf_counter() - t0
    finally:
        server.should_exit = True
        thread.join(10)
    return seconds, codes


def _figures(n: int, nbytes: int, seconds: float) -> dict[str, float]:
    return {
        "seconds": round(seconds, 3),
        "clips_per_s": round(n / seconds, 1),
        "ms_per_clip": round(1000 * seconds / n, 2),
        "mb_per_s": round(nbytes / seconds / 1e6, 1),
    }


def bench_ingest(
    *,
    clips: int = 25,
    clip_file: str | None = None,
    workers: int = 2,
    max_in_flight: int = 16,
    repeats: int = 1,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Clips per second through ``intake_clip``, the Zenoh bridge and REST (module doc)."""
    if clips < 1 or repeats < 1:
        raise ValueError("bench ingest: --per-bus (clips) and --repeats must be >= 1")
    say = progress or (lambda m: log.info("%s", m))
    max_bytes = 64 << 20
    runs: dict[str, list[dict[str, Any]]] = {"direct": [], "zenoh": [], "rest": []}
    with tempfile.TemporaryDirectory(prefix="dtccl-bench-ingest-") as tmp:
        folder = Path(tmp)
        say("bench ingest: preparing clips")
        record = _base_record(clip_file, folder, seed)
        ids = _variants(record, clips, folder / "clips")
        nbytes = sum(len(d) for _, d in ids)
        for r in range(repeats):
            for path in ("direct", "zenoh", "rest"):
                cloud = _Cloud(folder / f"{path}-{r}")
                try:
                    say(f"bench ingest: {path} run {r + 1}/{repeats}")
                    extra: dict[str, Any] = {}
                    if path == "direct":
                        seconds = _direct(cloud, ids, max_bytes)
                    elif path == "zenoh":
                        seconds, extra = _zenoh(cloud, ids, max_bytes, workers, max_in_flight)
                        extra = {"acks": extra}
                    else:
                        seconds, codes = _rest(cloud, ids, max_bytes)
                        extra = {"http_status": {str(k): v for k, v in codes.items()}}
                    stored = cloud.rows()
                    runs[path].append({
                        **_figures(clips, nbytes, seconds), **extra, "rows": stored,
                        "objects": sum(1 for _ in cloud.store.iter_keys()),
                        "enqueued": len(cloud.recorder.clip_ids),
                    })  # fmt: skip
                    if stored != clips:
                        raise RuntimeError(f"bench ingest: {path} stored {stored} of {clips}")
                finally:
                    cloud.close()
    doc: dict[str, Any] = {
        "clips": clips,
        "clip_bytes": round(nbytes / clips),
        "repeats": repeats,
        "bridge_workers": workers,
        "max_in_flight": max_in_flight,
        "database": "sqlite",
    }
    for path, rs in runs.items():
        best = sorted(rs, key=lambda x: x["clips_per_s"])[len(rs) // 2]  # the median run
        doc[f"{path}_clips_per_s"] = best["clips_per_s"]
        doc[path] = {**best, "all_clips_per_s": [x["clips_per_s"] for x in rs]}
    doc["zenoh_vs_direct"] = round(doc["zenoh_clips_per_s"] / doc["direct_clips_per_s"], 2)
    doc["rest_vs_direct"] = round(doc["rest_clips_per_s"] / doc["direct_clips_per_s"], 2)
    return doc


def bench_ingest_doc(args: Any) -> dict[str, Any]:
    """``dtccl bench ingest``: the link bench's options, ``--per-bus`` as the clip count."""
    import sys

    return bench_ingest(
        clips=getattr(args, "per_bus", 25),
        clip_file=getattr(args, "clip_file", None),
        workers=getattr(args, "receiver_workers", 2),
        max_in_flight=getattr(args, "max_in_flight", 16),
        repeats=getattr(args, "repeats", 1),
        seed=getattr(args, "seed", 0),
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )


__all__ = ["bench_ingest", "bench_ingest_doc"]
