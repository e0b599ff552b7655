"""Atomic file writes: a reader sees the old file or the complete new one, never a part.

Write to a temp file beside the target, flush and fsync it, then ``os.replace`` it into
place; on any failure the temp file is removed and an existing target is left untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


@contextlib.contextmanager
def atomic_file(
    path: str | os.PathLike[str],
    mode: str = "wb",
    *,
    permissions: int | None = 0o644,
    encoding: str | None = None,
) -> Iterator[IO[Any]]:
    """Yield a file opened in ``mode`` that becomes ``path`` when the block ends without an
    exception. ``permissions``: the new file's mode (``mkstemp`` makes 0600 files; ``None``
    keeps that, for private data such as a bus's spool)."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        if permissions is not None:
            os.fchmod(fd, permissions)
        with os.fdopen(fd, mode, encoding=encoding) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


__all__ = ["atomic_file"]
