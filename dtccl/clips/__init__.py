"""MCAP clips of disengagement events: the record, the writer, the reader (see docs/CLIPS.md).

- ``record``: ``ClipRecord`` / ``ClipMetadata``, the in-memory contract with the fleet code
- ``writer.write_clip``: a record -> one MCAP file (atomic, deterministic)
- ``reader.read_clip`` / ``reader.inspect_clip``: a file -> the record / a summary, validated
- ``render.render_clip``: a PNG of a clip at its takeover

The writer and reader are imported lazily (they pull in ``mcap`` / ``zstandard``), so that
importing the record, as the fleet protocol does, stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dtccl.clips.errors import ClipError
from dtccl.clips.record import CLIP_FORMAT_VERSION, ClipMetadata, ClipRecord

if TYPE_CHECKING:
    from dtccl.clips.reader import ClipSummary, SalvagedClip, inspect_clip, read_clip
    from dtccl.clips.render import render_clip
    from dtccl.clips.writer import write_clip

_LAZY = {
    "write_clip": "dtccl.clips.writer",
    "read_clip": "dtccl.clips.reader",
    "inspect_clip": "dtccl.clips.reader",
    "ClipSummary": "dtccl.clips.reader",
    "SalvagedClip": "dtccl.clips.reader",
    "render_clip": "dtccl.clips.render",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dtccl.clips' has no attribute {name!r}")


__all__ = [
    "CLIP_FORMAT_VERSION",
    "ClipError",
    "ClipMetadata",
    "ClipRecord",
    "ClipSummary",
    "SalvagedClip",
    "inspect_clip",
    "read_clip",
    "render_clip",
    "write_clip",
]
