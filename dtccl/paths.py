"""Output paths named after ids (clip ids, bus ids) that can never leave their folder.

Ids come from files and from the network. The clip reader and the fleet protocol already hold
them to the id rule (``dtccl.protocol.keys.check_id``: no ``/``, no leading ``.``); this is the
last check where a path is made, so that a record built some other way cannot write outside
the folder the user named.
"""

from __future__ import annotations

import os
from pathlib import Path

from dtccl.errors import DtcclError


class UnsafeNameError(DtcclError, ValueError):
    """A name that is not one plain path component."""


def child_path(folder: str | os.PathLike[str], name: str, suffix: str = "") -> Path:
    """``folder / (name + suffix)``; ``UnsafeNameError`` if ``name`` is empty, ``.`` or ``..``,
    holds a path separator or NUL, or the result would not lie directly in ``folder``."""
    bad = (
        not name
        or name in (".", "..")
        or any(sep in name for sep in ("/", "\\", "\x00"))
        or (os.altsep is not None and os.altsep in name)
    )
    path = Path(folder) / f"{name}{suffix}"
    if bad or path.parent != Path(folder) or path.name in (".", ".."):
        raise UnsafeNameError(f"{name!r} cannot name a file in {str(folder)!r}")
    return path


__all__ = ["UnsafeNameError", "child_path"]
