"""How many clips one ingest process takes in at once: ``IntakeLimiter``.

Validating a clip holds its bytes and their decompressed contents in memory (the clip
reader's decompression budget bounds the latter per clip), so the number of clips in
validation at once is what bounds the process's memory. The REST route and the Zenoh bridge
of one process share one limiter (``shared_limiter``): the REST route asks without waiting and
answers 503 + ``Retry-After`` when it is full (before reading the body); the bridge's workers
wait for a slot (back pressure on the buses' puts, as the receiver's bounded queue already
does), and give up after ``wait`` seconds without an ack, so the bus resends later.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from dtccl.errors import DtcclError

DEFAULT_INTAKE_SLOTS = 2  # = the bridge's default workers; 2 cores validate 2 clips at a time


class IntakeBusy(DtcclError):
    """No intake slot came free in time."""


class IntakeLimiter:
    """At most ``slots`` intakes at once. ``busy`` counts the refusals (``slot`` raising)."""

    def __init__(self, slots: int = DEFAULT_INTAKE_SLOTS) -> None:
        if slots < 1:
            raise ValueError(f"intake slots must be >= 1, got {slots}")
        self.slots = slots
        self._sem = threading.BoundedSemaphore(slots)
        self._lock = threading.Lock()
        self.busy = 0

    @contextmanager
    def slot(self, *, wait: float = 0.0) -> Iterator[None]:
        """Hold one slot for the ``with`` block; ``IntakeBusy`` if none is free within
        ``wait`` seconds (0: do not wait)."""
        got = self._sem.acquire(timeout=wait) if wait > 0 else self._sem.acquire(blocking=False)
        if not got:
            with self._lock:
                self.busy += 1
            raise IntakeBusy(f"all {self.slots} intake slots are busy")
        try:
            yield
        finally:
            self._sem.release()


_shared: dict[int, IntakeLimiter] = {}
_shared_lock = threading.Lock()


def shared_limiter(slots: int = DEFAULT_INTAKE_SLOTS) -> IntakeLimiter:
    """The process's limiter of ``slots`` slots (one per size asked for), so that a REST app
    and a bridge built in one process (the embedded demo) share one cap without wiring."""
    with _shared_lock:
        return _shared.setdefault(slots, IntakeLimiter(slots))


__all__ = [
    "DEFAULT_INTAKE_SLOTS",
    "IntakeBusy",
    "IntakeLimiter",
    "shared_limiter",
]
