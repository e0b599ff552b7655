"""Atomic file writes: a reader sees the old file or the complete new one, never a part.

Write to a temp file beside the target, flush and fsync it, then ``os.replace`` it into
place; on any failure the temp file is removed and an existing target is left untouched.
"""

from __future__ import annotations

import contextlib
import json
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


def write_json_atomic(path: str | os.PathLike[str], doc: Any, *, compact: bool = False) -> Path:
    """``doc`` as JSON and a newline, atomically. Default: indented (documents people read:
    metrics, manifests, reports). ``compact``: no spaces and no NaN / inf (the world's scene
    and trajectory files, which a strict reader must be able to parse); its folder is made."""
    target = Path(path)
    if compact:
        target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(target, "w", encoding="utf-8") as f:
        if compact:
            json.dump(doc, f, allow_nan=False, separators=(",", ":"))
            f.write("\n")
        else:
            f.write(json.dumps(doc, indent=2) + "\n")
    return target


def torch_save_atomic(obj: Any, path: str | os.PathLike[str]) -> None:
    """``torch.save(obj)`` to ``path`` atomically (a checkpoint is never half-written)."""
    import torch  # here, not at the top: most users of this module never load torch

    with atomic_file(path) as f:
        torch.save(obj, f)


__all__ = ["atomic_file", "torch_save_atomic", "write_json_atomic"]
