"""Model updates: announcement -> verify -> fetch -> verify -> stage -> swap at a safe point.

``on_announcement`` (a Zenoh callback) only queues; ``process()`` (the agent's link thread)
checks the manifest (``dtccl.protocol.release.check_manifest``: signature against the pinned
keys, vehicle class, model, expiry, version and release counter strictly increasing, length
under the download limit) before asking for a byte, fetches the artifact from its queryable,
checks its length and sha256 and unpacks it. The driving thread calls ``swap()`` between
scenes: the staged release becomes current (the old one stays as previous), the new policy is
loaded and smoke-checked; if that fails the store rolls back and the old policy drives on.

Every outcome is reported on ``dtccl/fleet/{bus}/updates`` (``UpdateReport``) and kept in
``reports``: ``installed``, ``rejected`` with its reason, ``rolled_back`` (``smoke_failed``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from dtccl.protocol.artifact import ArtifactError
from dtccl.protocol.keys import announce_key, latest_key, updates_key
from dtccl.protocol.link import Link, Sample
from dtccl.protocol.manifest import Manifest, utc_now
from dtccl.protocol.messages import (
    MessageError,
    ModelAnnouncement,
    UpdateOutcome,
    UpdateReport,
    decode,
    encode,
)
from dtccl.protocol.release import (
    Installed,
    Reason,
    ReleaseRejected,
    check_artifact,
    check_manifest,
)
from edge_agent.models import ModelStore

log = logging.getLogger(__name__)

LATEST_PERIOD_S = 60.0
# A "latest" query nobody answered (the gate not up yet, or its queryable not yet known to the
# router) is asked again after 2 s, doubling up to LATEST_PERIOD_S.
LATEST_RETRY_S = 2.0

# Loads a checkpoint directory as a planner and smoke-checks it; raises if it is unusable.
PolicyLoader = Callable[[Path], Any]


@dataclass(frozen=True)
class Staged:
    manifest: Manifest
    path: Path


class Updater:
    def __init__(
        self,
        link: Link,
        store: ModelStore,
        *,
        bus_id: str,
        vehicle_class: str,
        trusted_keys: Mapping[str, Ed25519PublicKey],
        max_bytes: int,
        fetch_timeout_s: float = 30.0,
        now: Callable[[], datetime] = utc_now,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link, self.store, self.bus_id = link, store, bus_id
        self.vehicle_class, self.trusted_keys = vehicle_class, dict(trusted_keys)
        self.max_bytes, self.fetch_timeout_s, self.now = max_bytes, fetch_timeout_s, now
        self.reports: list[UpdateReport] = []
        self.counters: Counter[str] = Counter()
        self.staged: Staged | None = None
        self._queue: list[ModelAnnouncement] = []
        self._refused: set[tuple[str, int]] = set()  # (signature, counter) already judged
        self._lock = threading.Lock()
        self.clock = clock
        self._next_latest = 0.0  # clock time of the next "latest" query
        self._latest_retry_s = LATEST_RETRY_S
        self._handle = link.subscribe(announce_key(vehicle_class), self.on_announcement)

    def close(self) -> None:
        self._handle.close()

    def on_announcement(self, sample: Sample) -> None:
        try:
            a = decode(ModelAnnouncement, sample.payload)
        except MessageError as exc:
            self.counters["malformed"] += 1
            log.warning("dropped a malformed announcement on %s: %s", sample.key, exc)
            return
        with self._lock:
            self._queue.append(a)

    def process(self) -> None:
        """Handle queued announcements. Every ``LATEST_PERIOD_S`` (and first thing once
        connected) ask for the latest release too: an announcement put while this bus was off
        or its router down is never delivered again. An unanswered ask is repeated sooner
        (``LATEST_RETRY_S``, doubling): a bus that starts beside a gate that is starting too
        would otherwise wait a minute for a release it could have had."""
        now = self.clock()
        if now >= self._next_latest and self.link.connected:
            replies = self.link.query(latest_key(self.vehicle_class), timeout_s=2.0)
            if replies:
                self._next_latest, self._latest_retry_s = now + LATEST_PERIOD_S, LATEST_RETRY_S
            else:
                self._next_latest = now + self._latest_retry_s
                self._latest_retry_s = min(2 * self._latest_retry_s, LATEST_PERIOD_S)
            for s in replies:
                self.on_announcement(s)
        with self._lock:
            queue, self._queue = self._queue, []
        for a in queue:
            self._consider(a)

    def _consider(self, a: ModelAnnouncement) -> None:
        m = a.release.manifest
        seen = (a.release.signature, m.release_counter)
        current = self.store.state.current.release
        if seen in self._refused or (self.staged and self.staged.manifest == m):
            return  # already judged (re-announcements, the "latest" query)
        if (m.model, m.version) == (current.model, current.version) and (
            m.release_counter == current.release_counter
        ):
            return  # the release this bus runs: re-announced, nothing to do
        try:
            if m.release_counter in self.store.state.failed_counters:
                raise ReleaseRejected(
                    Reason.SMOKE_FAILED, f"release {m.release_counter} failed here before"
                )
            installed = self.staged_release() or current
            checked = check_manifest(
                a.release,
                trusted_keys=self.trusted_keys,
                installed=installed,
                vehicle_class=self.vehicle_class,
                now=self.now(),
                max_bytes=self.max_bytes,
            )
            data = self._fetch(a.artifact_key)
            check_artifact(data, checked)
            try:
                path = self.store.unpack(checked, data)
            except ArtifactError as exc:
                raise ReleaseRejected(Reason.MALFORMED, str(exc)) from None
        except ReleaseRejected as exc:
            if exc.reason != Reason.FETCH_FAILED:  # a fetch is retried on the next announcement
                self._refused.add(seen)
            self._report(m, "rejected", exc.reason, exc.detail)
            return
        with self._lock:  # the driving thread takes it at its safe point
            self.staged = Staged(checked, path)
        log.info("staged %s %s (release %d)", m.model, m.version, m.release_counter)

    def staged_release(self) -> Installed | None:
        """A staged release counts as installed for the next announcement's checks."""
        if self.staged is None:
            return None
        m = self.staged.manifest
        return Installed(m.model, m.version, m.release_counter)

    def _fetch(self, key: str) -> bytes:
        replies = self.link.query(key, timeout_s=self.fetch_timeout_s)
        if not replies:
            raise ReleaseRejected(Reason.FETCH_FAILED, f"no reply for {key}")
        return replies[0].payload

    def swap(self, loader: PolicyLoader) -> Any | None:
        """At a safe point: install the staged release and return its loaded policy, or
        ``None`` if there is nothing staged or the new model failed (rolled back)."""
        with self._lock:
            staged, self.staged = self.staged, None
        if staged is None:
            return None
        m = staged.manifest
        self.store.commit(m, staged.path)
        try:
            policy = loader(staged.path)
        except Exception as exc:  # any failure to load or run: the old model drives on
            self.store.rollback()
            self._report(m, "rolled_back", Reason.SMOKE_FAILED, f"{type(exc).__name__}: {exc}")
            return None
        self._report(m, "installed", "", "")
        return policy

    def _report(self, m: Manifest, outcome: UpdateOutcome, reason: str, detail: str) -> None:
        report = UpdateReport(
            bus_id=self.bus_id,
            model=m.model,
            version=m.version,
            release_counter=m.release_counter,
            outcome=outcome,
            reason=str(reason),
            detail=detail,
            time_ns=time.time_ns(),
        )
        self.reports.append(report)
        self.counters[outcome] += 1
        level = logging.INFO if outcome == "installed" else logging.WARNING
        log.log(level, "update %s %s: %s %s %s", m.model, m.version, outcome, reason, detail)
        self.link.put(updates_key(self.bus_id), encode(report), block=True)


__all__ = ["PolicyLoader", "Staged", "Updater"]
