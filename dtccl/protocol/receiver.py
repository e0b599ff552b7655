"""The reference clip receiver: the cloud's end of ``dtccl/fleet/*/clips/*``.

For each clip sample: parse the key, decode the ``ClipHeader`` attachment, check that the
header names the same bus and clip as the key and that the payload has the header's length and
sha256, then store it (once: a clip already stored with the same hash is a ``duplicate``) and
ack on ``dtccl/fleet/{bus}/acks/{clip}``. Ingest (services/ingest) reuses it with its own store.

Outcomes and acks:

- damaged on the way (length / hash differ from the header): ``rejected`` with ``retry``
- the clip file itself is invalid (``FileClipStore`` validates the MCAP): ``rejected``
- a key that does not parse: no ack (there is nobody to address), ``malformed`` counted
- a header that does not parse (none, garbage, another protocol version): ``rejected`` naming
  the problem but with no ``sha256``, ``malformed`` counted. A bus acts only on acks echoing
  the sha256 it sent, so this one is logged there and the clip stays spooled (resent after
  its backoff): a forged or garbled sample can never make a bus drop a clip.

Every other ack echoes the header's ``sha256`` (docs/PROTOCOL.md, "Acks").
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
import threading
from collections import Counter
from pathlib import Path
from typing import Protocol

from dtccl.errors import DtcclError
from dtccl.protocol.keys import ALL_CLIPS, KeyExprError, ack_key, parse_fleet_key
from dtccl.protocol.link import Link, Sample
from dtccl.protocol.messages import AckStatus, ClipAck, ClipHeader, MessageError, decode, encode

log = logging.getLogger(__name__)


class ClipRejected(DtcclError, ValueError):
    """A clip that arrived intact but is not a valid clip."""


class ClipStore(Protocol):
    def stored_sha256(self, bus_id: str, clip_id: str) -> str | None: ...

    def store(self, bus_id: str, clip_id: str, data: bytes, sha256: str) -> None: ...


class MemoryClipStore:
    """Clips in a dict (benchmarks, tests)."""

    def __init__(self, keep_bytes: bool = True) -> None:
        self.keep_bytes = keep_bytes
        self.clips: dict[tuple[str, str], tuple[str, bytes]] = {}

    def stored_sha256(self, bus_id: str, clip_id: str) -> str | None:
        item = self.clips.get((bus_id, clip_id))
        return None if item is None else item[0]

    def store(self, bus_id: str, clip_id: str, data: bytes, sha256: str) -> None:
        self.clips[(bus_id, clip_id)] = (sha256, data if self.keep_bytes else b"")


class FileClipStore:
    """``root/<bus>/<clip>.mcap``, written atomically (temp file, fsync, rename). With
    ``validate`` the file is checked as a clip (``dtccl.clips.inspect_clip``) and its
    metadata must name the same bus and clip before it is renamed into place."""

    def __init__(self, root: str | os.PathLike[str], *, validate: bool = True) -> None:
        self.root, self.validate = Path(root), validate

    def path(self, bus_id: str, clip_id: str) -> Path:
        return self.root / bus_id / f"{clip_id}.mcap"

    def stored_sha256(self, bus_id: str, clip_id: str) -> str | None:
        p = self.path(bus_id, clip_id)
        return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None

    def store(self, bus_id: str, clip_id: str, data: bytes, sha256: str) -> None:
        target = self.path(bus_id, clip_id)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            if self.validate:
                self._check(Path(tmp), bus_id, clip_id)
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise

    @staticmethod
    def _check(path: Path, bus_id: str, clip_id: str) -> None:
        from dtccl.clips.errors import ClipError
        from dtccl.clips.reader import inspect_clip

        try:
            m = inspect_clip(path).metadata
        except ClipError as exc:
            raise ClipRejected(f"invalid clip file ({exc.kind}): {exc.reason}") from None
        if (m.bus_id, m.clip_id) != (bus_id, clip_id):
            raise ClipRejected(
                f"clip file is {m.bus_id}/{m.clip_id}, the key says {bus_id}/{clip_id}"
            )


class ClipReceiver:
    """Subscribes to every bus's clips on ``link`` and stores / acks them into ``store``.

    ``counters``: ``received``, ``stored``, ``duplicate``, ``rejected``, ``malformed``,
    ``dropped_closing`` (a sample that arrived while ``close`` ran: not acked, so resent).

    ``workers``: with 0 each clip is handled in the Zenoh callback itself; with N > 0 by a
    pool of N threads, because Zenoh delivers one subscriber's samples from one link in
    sequence and hashing a 650 kB clip (~0.9 ms here) would then cap the receiver at ~1000
    clips/s whatever the cores. At most ``4 * N`` clips wait for a worker; beyond that the
    callback blocks, which pushes back on the senders (their puts use ``BLOCK``). With 0 the
    ack's BLOCK put runs inside the Zenoh callback, which under sustained load with large
    send windows stalls the link (docs/PROTOCOL.md): 0 is for tests.
    """

    def __init__(
        self, link: Link, store: ClipStore, *, key: str = ALL_CLIPS, workers: int = 0
    ) -> None:
        self.link, self.store = link, store
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._pool = None
        if workers > 0:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(workers, thread_name_prefix="clip-receiver")
            self._slots = threading.BoundedSemaphore(4 * workers)
        self._handle = link.subscribe(key, self._on_sample if workers > 0 else self.on_sample)

    def close(self) -> None:
        self._handle.close()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def _on_sample(self, sample: Sample) -> None:
        self._slots.acquire()

        def work() -> None:
            try:
                self.on_sample(sample)
            except Exception:  # never lose the slot; the bus resends after its backoff
                log.exception("clip receiver: handling %s failed", sample.key)
            finally:
                self._slots.release()

        assert self._pool is not None  # this callback is subscribed only with workers
        try:
            self._pool.submit(work)
        except RuntimeError:  # closing: a sample still in Zenoh's hands; the bus resends it
            self._slots.release()
            self._count("dropped_closing")

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def on_sample(self, sample: Sample) -> None:
        self._count("received")
        try:
            bus_id, clip_id = parse_fleet_key(sample.key, "clips")
        except KeyExprError as exc:
            self._count("malformed")
            log.warning("dropped a clip sample on a bad key %s: %s", sample.key, exc)
            return
        try:
            header = decode(ClipHeader, sample.attachment)
        except MessageError as exc:
            self._count("malformed")
            log.warning("malformed clip header on %s: %s", sample.key, exc)
            # Answered (the bus learns why) but without a sha256: it cannot delete anything.
            ack: ClipAck | None = ClipAck(
                bus_id=bus_id,
                clip_id=clip_id,
                status="rejected",
                reason=f"malformed clip header: {exc}",
            )
        else:
            ack = self._admit(bus_id, clip_id, header, sample.payload)
            if ack is not None:
                self._count(ack.status)
        if ack is not None:
            self.link.put(ack_key(bus_id, clip_id), encode(ack), block=True)

    def _admit(self, bus_id: str, clip_id: str, header: ClipHeader, data: bytes) -> ClipAck | None:
        """The ack for a clip whose key and header parsed (None: answer nothing). Subclasses
        add their own checks before ``_handle_clip`` (services/ingest/bridge.py)."""
        return self._handle_clip(bus_id, clip_id, header, data)

    def _handle_clip(self, bus_id: str, clip_id: str, header: ClipHeader, data: bytes) -> ClipAck:
        def ack(status: AckStatus, **kw) -> ClipAck:
            kw.setdefault("sha256", header.sha256)  # the echo a bus checks before acting
            return ClipAck(bus_id=bus_id, clip_id=clip_id, status=status, **kw)

        if (header.bus_id, header.clip_id) != (bus_id, clip_id):
            return ack(
                "rejected",
                reason=f"header names {header.bus_id}/{header.clip_id}, key {bus_id}/{clip_id}",
            )
        if len(data) != header.length:
            return ack(
                "rejected",
                retry=True,
                reason=f"payload has {len(data)} bytes, header says {header.length}",
            )
        # Hashing outside the lock: Zenoh delivers on several threads and hashlib releases
        # the GIL, so clips from different buses are hashed in parallel.
        digest = hashlib.sha256(data).hexdigest()
        if digest != header.sha256:
            return ack("rejected", retry=True, reason="payload sha256 differs from the header's")
        with self._lock:  # dedupe and store: one clip id at a time
            stored = self.store.stored_sha256(bus_id, clip_id)
            if stored == digest:
                return ack("duplicate", sha256=digest)
            if stored is not None:
                return ack("rejected", reason="a different clip with this id is already stored")
            try:
                self.store.store(bus_id, clip_id, data, digest)
            except ClipRejected as exc:
                return ack("rejected", reason=str(exc))
        return ack("stored", sha256=digest)


__all__ = ["ClipReceiver", "ClipRejected", "ClipStore", "FileClipStore", "MemoryClipStore"]
