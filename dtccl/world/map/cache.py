"""On-disk cache of built maps and route references (pickles).

Entries live under ``$DTCCL_CACHE_DIR`` (default ``~/.cache/dtccl``) as
``<kind>/<name>-<key>.pkl``, where ``key`` hashes everything the entry was built from (the
source file's sha256, the builder's version, ...): a changed input is a new file, never a
stale hit. Writes go to a temporary file in the same folder and are then ``os.replace``-d,
so readers never see half a file; an entry that fails to load (truncated, corrupt, another
Python) is rebuilt and overwritten. Storing an entry deletes the entries of the same kind and
name with other keys (built from older inputs).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from dtccl.atomic import atomic_file

CACHE_ENV = "DTCCL_CACHE_DIR"
T = TypeVar("T")


def cache_dir() -> Path:
    """The cache root: ``$DTCCL_CACHE_DIR`` if set, else ``~/.cache/dtccl``."""
    root = os.environ.get(CACHE_ENV)
    return Path(root).expanduser() if root else Path.home() / ".cache" / "dtccl"


_SHA_MEMO: dict[tuple[str, int, int], str] = {}


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes (remembered per path, size and mtime in this process)."""
    st = os.stat(path)
    memo_key = (os.fspath(path), st.st_size, st.st_mtime_ns)
    hit = _SHA_MEMO.get(memo_key)
    if hit is not None:
        return hit
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    _SHA_MEMO[memo_key] = h.hexdigest()
    return _SHA_MEMO[memo_key]


def cache_key(*parts: object) -> str:
    """A stable hex key for JSON-serialisable ``parts``."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:24]


def cache_path(kind: str, name: str, key: str) -> Path:
    """Where the entry ``kind/name`` with ``key`` lives (it may not exist)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    return cache_dir() / kind / f"{safe}-{key}.pkl"


def load_entry(path: Path, expected_type: type[T]) -> T | None:
    """The object pickled at ``path``, or None when absent, unreadable or of another type."""
    try:
        with open(path, "rb") as f:
            obj = pickle.load(f)
    except FileNotFoundError:
        return None
    except Exception as exc:  # truncated or corrupt: any unpickling error means "rebuild"
        print(
            f"dtccl: ignoring unreadable cache entry {path} ({type(exc).__name__})", file=sys.stderr
        )
        return None
    return obj if isinstance(obj, expected_type) else None


def store_entry(path: Path, obj: object) -> None:
    """Pickle ``obj`` to ``path`` atomically (``dtccl.atomic``; a 0600 file, as before)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, permissions=None) as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)


def cached(kind: str, name: str, key: str, build: Callable[[], T], expected_type: type[T]) -> T:
    """The cached entry ``kind/name@key``, built with ``build()`` and stored when missing.

    A cache folder that cannot be written only costs the rebuild next time (a warning on
    stderr), never the result.
    """
    path = cache_path(kind, name, key)
    obj = load_entry(path, expected_type)
    if obj is not None:
        return obj
    obj = build()
    try:
        store_entry(path, obj)
        _prune_siblings(path)
    except OSError as exc:
        print(f"dtccl: could not write cache entry {path}: {exc}", file=sys.stderr)
    return obj


def _prune_siblings(path: Path) -> None:
    """Delete entries of the same kind and name built from other inputs (stale keys)."""
    name = path.name.rsplit("-", 1)[0]
    pattern = re.compile(re.escape(name) + r"-[0-9a-f]{24}\.pkl")
    for other in path.parent.iterdir():
        if other != path and pattern.fullmatch(other.name):
            with contextlib.suppress(OSError):
                other.unlink()
