"""Small helpers the trainer's modules share: a silent log and path-safe names."""

from __future__ import annotations

import re
from collections.abc import Callable

Log = Callable[[str], None]


def quiet(_: str) -> None:
    """A ``Log`` that says nothing."""
    return None


def slug(name: str) -> str:
    """A variant name as one path component: ``dtccl w/o L_stab`` -> ``dtccl-w-o-L_stab``."""
    return re.sub(r"[^A-Za-z0-9_]+", "-", name).strip("-")


__all__ = ["Log", "quiet", "slug"]
