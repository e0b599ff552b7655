"""Housekeeping that keeps intake's promises (docs/INGEST.md), run periodically (a Celery
beat task later, or by hand):

- ``requeue_pending``: clips stored whose enqueue failed are handed to the pipeline again;
- ``sweep_unreferenced``: objects no row points at (an intake that crashed between publishing
  its object and inserting its row) are deleted once older than ``older_than_s``, so that an
  intake in flight right now is never robbed of its object; stale staging files too.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from services.ingest.intake import Enqueue
from services.registry.repository import Registry
from services.store.objects import FilesystemObjectStore

log = logging.getLogger(__name__)


def requeue_pending(registry: Registry, enqueue: Enqueue, *, limit: int = 100) -> int:
    """Enqueue up to ``limit`` clips never enqueued; returns how many went through."""
    done = 0
    for clip in registry.clips_to_enqueue(limit=limit):
        try:
            enqueue(clip)
        except Exception:
            log.exception("enqueue failed again for clip %s", clip.id)
            continue
        registry.mark_enqueued(clip.id)
        done += 1
    return done


@dataclass(frozen=True)
class SweepReport:
    kept: int
    deleted: tuple[str, ...]
    staging_removed: int


def sweep_unreferenced(
    registry: Registry, store: FilesystemObjectStore, *, older_than_s: float = 3600.0
) -> SweepReport:
    """Delete objects that no clip, augmented set or model version references and that are
    older than ``older_than_s``."""
    referenced = registry.referenced_object_keys()
    cutoff = time.time() - older_than_s
    deleted, kept = [], 0
    for key, mtime in list(store.iter_keys()):
        if key in referenced or mtime >= cutoff:
            kept += 1
            continue
        # Re-check just before deleting: a row may have arrived since the first read.
        if key not in registry.referenced_object_keys() and store.delete(key):
            deleted.append(key)
    return SweepReport(kept, tuple(deleted), store.sweep_tmp(older_than_s=older_than_s))


__all__ = ["SweepReport", "requeue_pending", "sweep_unreferenced"]
