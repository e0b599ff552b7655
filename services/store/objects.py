"""A content-addressed object store on the local filesystem.

An object's key is the sha256 of its bytes (64 lowercase hex digits); it lives at
``<root>/objects/<k[0:2]>/<k[2:4]>/<k>`` so that no folder grows past 65 536 entries per level.

Writing is two-step so that a caller can look at the bytes before they become visible:
``stage(chunks)`` streams them into ``<root>/tmp/`` (hashing on the way, with a byte cap),
fsyncs the file and returns a ``StagedObject`` whose ``path`` can be validated; ``publish``
then renames it into place and fsyncs the folder. A reader therefore sees an object whole or
not at all, never a partial one; a crash leaves at most a stray file in ``tmp/`` (swept by
``sweep_tmp``). Publishing a key that exists already is a no-op: same key, same bytes.
Reads verify the hash, so a bit flip on disk is an error, not a silently wrong clip.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from dtccl.errors import DtcclError

_KEY = re.compile(r"[0-9a-f]{64}")
_CHUNK = 1 << 20


class ObjectNotFoundError(DtcclError, KeyError):
    """No object under this key."""


class CorruptObjectError(DtcclError, ValueError):
    """The stored bytes no longer hash to their key."""


class ObjectTooLargeError(DtcclError, ValueError):
    """More bytes than the cap given to ``stage``."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"more than {limit} bytes")
        self.limit = limit


def is_object_key(key: str) -> bool:
    return bool(_KEY.fullmatch(key))


@dataclass(frozen=True)
class StagedObject:
    """Bytes written and fsynced under ``tmp/``, not yet visible as an object."""

    path: Path
    sha256: str
    size: int


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class FilesystemObjectStore:
    """Objects under ``root`` (created on first use)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self._objects = self.root / "objects"
        self._tmp = self.root / "tmp"

    # -- paths --------------------------------------------------------------------------------

    def path_of(self, key: str) -> Path:
        if not is_object_key(key):
            raise ValueError(f"not an object key (64 lowercase hex digits): {key!r}")
        return self._objects / key[0:2] / key[2:4] / key

    def _ensure(self) -> None:
        self._objects.mkdir(parents=True, exist_ok=True)
        self._tmp.mkdir(parents=True, exist_ok=True)

    # -- writing ------------------------------------------------------------------------------

    @contextlib.contextmanager
    def stage(
        self, chunks: Iterable[bytes] | bytes, *, max_bytes: int | None = None
    ) -> Iterator[StagedObject]:
        """Write ``chunks`` to a temp file and yield it; the file is removed on exit unless
        ``publish`` moved it into place. Raises ``ObjectTooLargeError`` past ``max_bytes``."""
        self._ensure()
        if isinstance(chunks, bytes | bytearray | memoryview):
            chunks = [bytes(chunks)]
        fd, name = tempfile.mkstemp(dir=self._tmp, prefix="stage-", suffix=".part")
        path = Path(name)
        try:
            digest, size = hashlib.sha256(), 0
            with os.fdopen(fd, "wb") as f:
                for chunk in chunks:
                    size += len(chunk)
                    if max_bytes is not None and size > max_bytes:
                        raise ObjectTooLargeError(max_bytes)
                    digest.update(chunk)
                    f.write(chunk)
                f.flush()
                os.fsync(f.fileno())
            yield StagedObject(path=path, sha256=digest.hexdigest(), size=size)
        finally:
            path.unlink(missing_ok=True)

    def publish(self, staged: StagedObject) -> str:
        """Move ``staged`` into place under its key (atomic rename) and return the key."""
        target = self.path_of(staged.sha256)
        if target.exists():  # content-addressed: the same bytes are there already
            return staged.sha256
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staged.path, target)
        _fsync_dir(target.parent)
        return staged.sha256

    def put_bytes(self, data: bytes) -> str:
        with self.stage(data) as staged:
            return self.publish(staged)

    def put_file(self, path: str | os.PathLike[str]) -> str:
        def chunks() -> Iterator[bytes]:
            with open(path, "rb") as f:
                while block := f.read(_CHUNK):
                    yield block

        with self.stage(chunks()) as staged:
            return self.publish(staged)

    # -- reading ------------------------------------------------------------------------------

    def exists(self, key: str) -> bool:
        return self.path_of(key).is_file()

    def size(self, key: str) -> int:
        try:
            return self.path_of(key).stat().st_size
        except FileNotFoundError:
            raise ObjectNotFoundError(key) from None

    def get_bytes(self, key: str) -> bytes:
        """The object's bytes, checked against its key."""
        try:
            data = self.path_of(key).read_bytes()
        except FileNotFoundError:
            raise ObjectNotFoundError(key) from None
        got = hashlib.sha256(data).hexdigest()
        if got != key:
            raise CorruptObjectError(f"object {key} hashes to {got}: the stored copy is damaged")
        return data

    def verify(self, key: str) -> None:
        """Raise unless the object exists and hashes to its key (streamed, any size)."""
        digest = hashlib.sha256()
        try:
            with open(self.path_of(key), "rb") as f:
                while block := f.read(_CHUNK):
                    digest.update(block)
        except FileNotFoundError:
            raise ObjectNotFoundError(key) from None
        if digest.hexdigest() != key:
            raise CorruptObjectError(f"object {key} hashes to {digest.hexdigest()}")

    def iter_keys(self) -> Iterator[tuple[str, float]]:
        """``(key, mtime)`` of every object (for a sweep of unreferenced keys)."""
        if not self._objects.is_dir():
            return
        for path in self._objects.glob("??/??/*"):
            if is_object_key(path.name):
                with contextlib.suppress(FileNotFoundError):
                    yield path.name, path.stat().st_mtime

    def delete(self, key: str) -> bool:
        """Remove an object (garbage collection of unreferenced keys); True if it existed."""
        try:
            self.path_of(key).unlink()
        except FileNotFoundError:
            return False
        return True

    # -- health and housekeeping ---------------------------------------------------------------

    def check_writable(self) -> None:
        """Raise ``OSError`` unless a file can be created, synced and removed under ``tmp/``."""
        self._ensure()
        with self.stage(b"probe"):
            pass

    def sweep_tmp(self, *, older_than_s: float = 3600.0) -> int:
        """Remove staging files left by crashed writers; returns how many."""
        if not self._tmp.is_dir():
            return 0
        cutoff, removed = time.time() - older_than_s, 0
        for entry in self._tmp.iterdir():
            with contextlib.suppress(FileNotFoundError):
                if entry.stat().st_mtime < cutoff:
                    entry.unlink()
                    removed += 1
        return removed
