"""Store-and-forward: every clip is on disk before it is sent and leaves only when acked.

Layout: ``<dir>/<clip_id>.mcap`` (the bytes) and ``<dir>/<clip_id>.json`` (a ``SpoolEntry``:
sequence number, length, sha256, policy version). Both are written to a temp file, fsynced
and renamed, the ``.json`` last: it is the commit, so a clip without one was never spooled and
is removed on start, as are temp files (a crash in the middle of a write). Removal goes the
other way: the ``.json`` is renamed to a hidden ``.<clip_id>.gone`` (cheap and atomic: the
clip is no longer spooled), then a background thread unlinks both files, because unlinking a
freshly fsynced file costs ~3.5 ms on this VM's ext4, and an ack handler that waited for it
capped a bus at ~150 acks/s. Leftover ``.gone`` files are deleted on start.

Size cap (``max_bytes``, the clips' bytes): when a new clip does not fit,

- ``drop_oldest`` (default): the oldest clips are deleted until it fits: a bus that cannot
  reach the cloud for days keeps its most recent disengagements, the ones of the model it runs
- ``reject_new``: the new clip is refused (``SpoolFull``) and the queue stays as it was

Either way every clip lost is counted in ``dropped`` and logged. A clip larger than the whole
cap is always refused.
"""

from __future__ import annotations

import builtins
import contextlib
import json
import logging
import os
import queue
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

from dtccl.atomic import atomic_file
from dtccl.errors import DtcclError
from dtccl.protocol.keys import check_id

log = logging.getLogger(__name__)

Policy = Literal["drop_oldest", "reject_new"]


class SpoolFull(DtcclError, RuntimeError):
    """A clip did not fit in the spool and was not stored."""


@dataclass(frozen=True)
class SpoolEntry:
    clip_id: str
    seq: int
    length: int
    sha256: str
    policy_version: str = ""


def _write_atomic(path: Path, data: bytes) -> None:
    with atomic_file(path, permissions=None) as f:  # spooled clips stay private (0600)
        f.write(data)


class Spool:
    def __init__(
        self, root: str | os.PathLike[str], max_bytes: int, policy: Policy = "drop_oldest"
    ) -> None:
        if max_bytes < 1:
            raise ValueError(f"spool max_bytes must be >= 1, got {max_bytes}")
        if policy not in ("drop_oldest", "reject_new"):
            raise ValueError(f"spool policy {policy!r}: use drop_oldest or reject_new")
        self.root, self.max_bytes, self.policy = Path(root), max_bytes, policy
        self.root.mkdir(parents=True, exist_ok=True)
        self.dropped = 0
        self._lock = threading.RLock()
        self._entries: dict[str, SpoolEntry] = {}  # oldest first
        self._bytes = 0  # the sum of the entries' lengths
        self._doomed: queue.SimpleQueue[tuple[Path, ...] | None] = queue.SimpleQueue()
        self._reaper: threading.Thread | None = None
        self._recover()
        self._seq = max((e.seq for e in self._entries.values()), default=0)

    def _recover(self) -> None:
        for pattern in (".*.tmp", ".*.gone"):
            for p in self.root.glob(pattern):
                p.unlink(missing_ok=True)
        found: list[SpoolEntry] = []
        for meta in self.root.glob("*.json"):
            try:
                entry = SpoolEntry(**json.loads(meta.read_text()))
                data = self.root / f"{entry.clip_id}.mcap"
                if data.stat().st_size != entry.length:
                    raise ValueError("length differs")
            except (OSError, ValueError, TypeError) as exc:
                log.warning("spool: removing unreadable entry %s (%s)", meta.name, exc)
                meta.unlink(missing_ok=True)
                continue
            found.append(entry)
        # Kept oldest first (puts append in sequence order), so listing needs no sort.
        self._entries = {e.clip_id: e for e in sorted(found, key=lambda e: e.seq)}
        self._bytes = sum(e.length for e in found)
        for data in self.root.glob("*.mcap"):
            if data.stem not in self._entries:  # never committed
                data.unlink(missing_ok=True)

    @property
    def depth(self) -> int:
        return len(self._entries)

    @property
    def bytes(self) -> int:
        return self._bytes

    def entries(self) -> list[SpoolEntry]:
        """Oldest first (a snapshot)."""
        with self._lock:
            return list(self._entries.values())

    def get(self, clip_id: str) -> SpoolEntry | None:
        return self._entries.get(clip_id)

    def put(
        self, clip_id: str, data: builtins.bytes, sha256: str, policy_version: str = ""
    ) -> list[str]:
        """Spool a clip (durably, before returning); returns the ids dropped to make room.
        ``SpoolFull`` if it does not fit (``reject_new``, or larger than the cap)."""
        check_id(clip_id, "clip id")
        with self._lock:
            if clip_id in self._entries:
                raise ValueError(f"clip {clip_id!r} is already spooled")
            if len(data) > self.max_bytes:
                self.dropped += 1
                raise SpoolFull(f"clip {clip_id} ({len(data)} B) exceeds the spool cap")
            dropped: list[str] = []
            while self.bytes + len(data) > self.max_bytes:
                if self.policy == "reject_new":
                    self.dropped += 1
                    raise SpoolFull(
                        f"spool full ({self.bytes} of {self.max_bytes} B): clip {clip_id} refused"
                    )
                oldest = next(iter(self._entries.values()))
                self.remove(oldest.clip_id)
                self.dropped += 1
                dropped.append(oldest.clip_id)
                log.warning("spool full: dropped the oldest clip %s", oldest.clip_id)
            self._seq += 1
            entry = SpoolEntry(clip_id, self._seq, len(data), sha256, policy_version)
            _write_atomic(self.root / f"{clip_id}.mcap", data)
            _write_atomic(self.root / f"{clip_id}.json", json.dumps(asdict(entry)).encode())
            self._entries[clip_id] = entry
            self._bytes += entry.length
            return dropped

    def read(self, clip_id: str) -> builtins.bytes:  # (``bytes`` is a method here)
        return (self.root / f"{clip_id}.mcap").read_bytes()

    def remove(self, clip_id: str) -> bool:
        """Delete a clip (acked or dropped); ``False`` if it was not spooled. The files go in
        the background (module docstring); ``close`` waits for them."""
        with self._lock:
            entry = self._entries.pop(clip_id, None)
            if entry is None:
                return False
            self._bytes -= entry.length
            gone = self.root / f".{clip_id}.gone"
            with contextlib.suppress(FileNotFoundError):
                os.replace(self.root / f"{clip_id}.json", gone)
            if self._reaper is None:
                self._reaper = threading.Thread(target=self._reap, name="spool-reaper", daemon=True)
                self._reaper.start()
            self._doomed.put((gone, self.root / f"{clip_id}.mcap"))
            return True

    def _reap(self) -> None:
        while (paths := self._doomed.get()) is not None:
            for p in paths:
                with contextlib.suppress(OSError):
                    p.unlink(missing_ok=True)

    def close(self) -> None:
        """Finish the pending deletions (idempotent)."""
        with self._lock:
            reaper, self._reaper = self._reaper, None
        if reaper is not None:
            self._doomed.put(None)
            reaper.join(timeout=30)


__all__ = ["Spool", "SpoolEntry", "SpoolFull"]
