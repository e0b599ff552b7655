"""Clip intake: validate -> dedupe -> store -> registry row -> enqueue. No HTTP, no Zenoh:
the REST route (``services.ingest.routes``) and the Zenoh bridge call ``intake_clip`` alike and
map its ``IntakeError.kind`` to their own answers.

Order, and why:

1. **Stage** the bytes in the object store's ``tmp/`` (hashing them; over ``max_bytes`` ->
   ``too_large``). Nothing is visible yet.
2. **Resend?** The sha256 is stored already: ack with the existing row (``created=False``)
   without validating again (those bytes passed before); re-enqueue it if its enqueue
   never went through. The row must belong to the sending bus (``wrong_bus``).
3. **Validate** with the clip reader (``read_clip``: MCAP structure, CRCs, version, schemas,
   content) -> ``invalid_clip`` with the reader's reason and kind. The clip's own
   ``bus_id`` must be the authenticated bus (``wrong_bus``); its metadata must fit the
   registry's columns (``invalid_clip``).
4. **Conflict?** The clip id is stored with other bytes -> ``conflict``, before anything is
   published.
5. **Publish** the object (atomic rename), then **insert** the row. A crash or a lost race
   between the two leaves an object without a row: invisible (nothing lists objects, only
   rows), reused by the resend, and removable by a sweep of unreferenced keys. The reverse,
   a row whose object is missing, cannot happen.
6. **Enqueue** the pipeline (after commit). If that fails the clip stays stored with
   ``enqueued_at`` NULL: it is still acked (the bus may delete its copy) and
   ``Registry.clips_to_enqueue`` finds it again; a resend retries it too. Enqueueing is
   at-least-once (a resend racing the first enqueue may enqueue again): the pipeline's tasks
   are idempotent per clip.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields

from dtccl.clips.errors import SIZE, ClipError
from dtccl.clips.record import ClipRecord, check_ids
from dtccl.errors import DtcclError
from services.registry.errors import ConflictError, NotFoundError
from services.registry.models import Clip
from services.registry.records import ClipEntry, NewClip
from services.registry.repository import Registry
from services.store.objects import FilesystemObjectStore, ObjectTooLargeError, StagedObject

log = logging.getLogger(__name__)

# IntakeError kinds (the adapters map them: HTTP 413 / 422 / 403 / 409 / 401).
TOO_LARGE = "too_large"
INVALID_CLIP = "invalid_clip"
WRONG_BUS = "wrong_bus"
CONFLICT = "conflict"
UNKNOWN_BUS = "unknown_bus"

Enqueue = Callable[[ClipEntry], None]


class IntakeError(DtcclError):
    """A refused clip. ``detail`` is for the sender; ``clip_error_kind`` is the clip reader's
    ``ClipError.kind`` when the reader refused it."""

    def __init__(self, kind: str, detail: str, *, clip_error_kind: str | None = None) -> None:
        super().__init__(detail)
        self.kind, self.detail, self.clip_error_kind = kind, detail, clip_error_kind


@dataclass(frozen=True)
class IntakeResult:
    clip: ClipEntry
    created: bool  # False: a resend of stored bytes, acked without storing twice


@dataclass
class EnqueueRecorder:
    """The default enqueue hook: remembers what it was given (tests, the embedded demo
    before the Celery pipeline is wired in)."""

    clip_ids: list[str] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __call__(self, clip: ClipEntry) -> None:
        with self._lock:
            self.clip_ids.append(clip.id)


def _read(staged: StagedObject, max_bytes: int, max_inflate_bytes: int | None) -> ClipRecord:
    from dtccl.clips.reader import MAX_INFLATE_BYTES, read_clip  # mcap / zstandard: only here

    try:
        return read_clip(
            staged.path,
            max_bytes=max_bytes,
            max_inflate_bytes=max_inflate_bytes or MAX_INFLATE_BYTES,
        )
    except ClipError as e:
        # e.reason, not str(e): the latter names our staging file
        kind = TOO_LARGE if e.kind == SIZE else INVALID_CLIP
        refusal = IntakeError(kind, f"invalid clip ({e.kind}): {e.reason}", clip_error_kind=e.kind)
    except Exception as e:  # the reader should only raise ClipError; never crash on a clip
        log.exception("clip reader failed unexpectedly")
        refusal = IntakeError(INVALID_CLIP, f"unreadable clip ({type(e).__name__})")
    # Raised here, outside the handler, so that it carries no __context__: the reader's
    # traceback holds its frames, whose locals hold the file and its inflated chunks, and
    # an exception chain kept alive by a reference cycle would keep them until the next
    # garbage collection (a server's RSS stayed 280 MiB up after 8 budget-sized bombs).
    raise refusal


_LIMITS = {c.name: getattr(c.type, "length", None) for c in Clip.__table__.columns}


def new_clip_row(record: ClipRecord, staged: StagedObject) -> NewClip:
    """The registry row of a validated clip; ``IntakeError`` if a field cannot be stored."""
    m = record.metadata
    row = NewClip(
        id=m.clip_id,
        sha256=staged.sha256,
        size_bytes=staged.size,
        bus_id=m.bus_id,
        route=m.route,
        network=m.network,
        place=m.place,
        scenario_kind=m.scenario_kind,
        scenario_id=m.scenario_id,
        policy_version=m.policy_version,
        trigger_reason=m.trigger_reason,
        takeover_frame=m.takeover_frame,
        takeover_time_ns=m.takeover_time_ns,
        start_time_ns=m.start_time_ns,
        frames=record.num_frames,
        format_version=m.format_version,
        software_version=m.software_version,
    )
    try:  # the reader checked it; it goes into paths, keys and a Location header
        check_ids(m)
    except ValueError as e:
        raise IntakeError(INVALID_CLIP, f"invalid clip: {e}") from None
    for f in fields(row):
        value, limit = getattr(row, f.name), _LIMITS.get(f.name)
        if isinstance(value, str):
            if limit is not None and len(value) > limit:
                raise IntakeError(
                    INVALID_CLIP,
                    f"invalid clip: metadata {f.name} has {len(value)} characters, at most {limit}",
                )
            if "\x00" in value:  # PostgreSQL text cannot hold NUL
                raise IntakeError(INVALID_CLIP, f"invalid clip: metadata {f.name} holds NUL")
        elif isinstance(value, int) and not -(2**63) <= value < 2**63:
            raise IntakeError(INVALID_CLIP, f"invalid clip: metadata {f.name} out of range")
    return row


def _enqueue(registry: Registry, enqueue: Enqueue, clip: ClipEntry) -> ClipEntry:
    try:
        enqueue(clip)
    except Exception:  # stored and acked all the same; clips_to_enqueue finds it again
        log.exception("enqueue failed for clip %s; it stays stored, not enqueued", clip.id)
        return clip
    registry.mark_enqueued(clip.id)
    return registry.get_clip(clip.id)


def _check_id(clip_id: str, expected: str | None) -> None:
    if expected is not None and clip_id != expected:
        raise IntakeError(
            INVALID_CLIP, f"invalid clip: the file is clip {clip_id!r}, sent as {expected!r}"
        )


def intake_clip(
    data: bytes | Iterable[bytes],
    *,
    bus_id: str,
    registry: Registry,
    store: FilesystemObjectStore,
    max_bytes: int,
    enqueue: Enqueue,
    expect_clip_id: str | None = None,
    max_inflate_bytes: int | None = None,
) -> IntakeResult:
    """Take in one clip file sent by ``bus_id`` (authenticated by the caller). Raises
    ``IntakeError``; on any error nothing new is visible (module docstring).
    ``expect_clip_id``: the id the sender filed it under (the Zenoh key); the file's own
    clip id must be that one (``invalid_clip`` otherwise), as the bus deletes its copy by it.
    ``max_inflate_bytes``: the absolute bound of the clip's decompression budget (default
    the reader's, ``dtccl.clips.reader.inflate_budget``)."""
    try:
        with store.stage(data, max_bytes=max_bytes) as staged:
            return _intake_staged(
                staged,
                bus_id,
                registry,
                store,
                max_bytes,
                enqueue,
                expect_clip_id,
                max_inflate_bytes,
            )
    except ObjectTooLargeError:
        raise IntakeError(
            TOO_LARGE, f"clip over the limit of {max_bytes} bytes (max_clip_bytes)"
        ) from None


def _intake_staged(
    staged: StagedObject,
    bus_id: str,
    registry: Registry,
    store: FilesystemObjectStore,
    max_bytes: int,
    enqueue: Enqueue,
    expect_clip_id: str | None = None,
    max_inflate_bytes: int | None = None,
) -> IntakeResult:
    if staged.size == 0:
        raise IntakeError(INVALID_CLIP, "invalid clip (not_mcap): empty body")
    existing = registry.find_clip_by_sha256(staged.sha256)
    if existing is not None:
        if existing.bus_id != bus_id:
            raise IntakeError(WRONG_BUS, "this clip was sent by another bus")  # name none
        _check_id(existing.id, expect_clip_id)
        store.publish(staged)  # no-op, unless the stored copy went missing: heal it
        if existing.enqueued_at is None:
            existing = _enqueue(registry, enqueue, existing)
        return IntakeResult(existing, created=False)

    row = new_clip_row(_read(staged, max_bytes, max_inflate_bytes), staged)
    if row.bus_id != bus_id:
        raise IntakeError(
            WRONG_BUS, f"clip {row.id!r} is from bus {row.bus_id!r}, sent as bus {bus_id!r}"
        )
    _check_id(row.id, expect_clip_id)
    try:
        clash = registry.get_clip(row.id)
    except NotFoundError:
        clash = None
    if clash is not None and clash.sha256 == staged.sha256:
        return IntakeResult(clash, created=False)  # a concurrent copy just won the insert
    if clash is not None:
        raise IntakeError(
            CONFLICT,
            f"clip id {row.id!r} is stored already with other content (sha256 "
            f"{clash.sha256[:12]}...); a clip id names one file",
        )
    store.publish(staged)
    try:
        added = registry.add_clip(row)
    except ConflictError as e:
        raise IntakeError(CONFLICT, str(e)) from None
    except NotFoundError as e:
        raise IntakeError(UNKNOWN_BUS, str(e)) from None
    clip = added.clip
    if added.created or clip.enqueued_at is None:
        clip = _enqueue(registry, enqueue, clip)
    return IntakeResult(clip, created=added.created)


__all__ = [
    "CONFLICT",
    "INVALID_CLIP",
    "TOO_LARGE",
    "UNKNOWN_BUS",
    "WRONG_BUS",
    "Enqueue",
    "EnqueueRecorder",
    "IntakeError",
    "IntakeResult",
    "intake_clip",
    "new_clip_row",
]
