"""Content-addressed object storage for clips and artifacts (see docs/INGEST.md).

- ``objects``: ``FilesystemObjectStore``, the embedded default (sha256 keys, sharded folders,
  atomic publish, verified reads); an S3-compatible store can implement the same methods.
"""

from __future__ import annotations

from services.store.objects import (
    CorruptObjectError,
    FilesystemObjectStore,
    ObjectNotFoundError,
    ObjectTooLargeError,
    StagedObject,
    is_object_key,
)

__all__ = [
    "CorruptObjectError",
    "FilesystemObjectStore",
    "ObjectNotFoundError",
    "ObjectTooLargeError",
    "StagedObject",
    "is_object_key",
]
