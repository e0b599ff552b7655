"""Closed-loop figures of a policy on a set of scenes, kept for the next gate call.

The gate judges each candidate against the champion on the same held-out sets, and the
champion stays the same across rejections: without a cache every gate call drives the
champion through every scene again, although the nominal set (a fixed seed) and, between
two calls, most held-out clips are the same. A policy's figures on a split are a pure
function of its artifact (sha256), the scenes (``set_digest``: bit for bit), the simulator
mode, the batch size and torch's thread count (a different reduction order can change the
last bits, and closed loop amplifies them), so equal keys give equal figures.

The cache is this process's memory, bounded (least recently used out), never a file: a new
deployment is a new process, so figures from older code are never reused.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SplitKey:
    """What a policy's figures on one split depend on."""

    policy: str  # the artifact's sha256
    scenes: str  # set_digest of the split's scenes, in order
    reactive: bool
    batch_size: int
    torch_threads: int


class EvaluationCache:
    """``SplitKey -> value`` (a ``harness.SplitEvaluation``), at most ``max_entries``."""

    def __init__(self, max_entries: int = 32) -> None:
        if max_entries < 1:
            raise ValueError(f"EvaluationCache: max_entries must be >= 1, got {max_entries}")
        self.max_entries = max_entries
        self._items: OrderedDict[SplitKey, Any] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: SplitKey) -> Any | None:
        with self._lock:
            value = self._items.get(key)
            if value is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return value

    def put(self, key: SplitKey, value: Any) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.max_entries:
                self._items.popitem(last=False)

    def __len__(self) -> int:
        return len(self._items)


__all__ = ["EvaluationCache", "SplitKey"]
