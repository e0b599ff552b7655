"""Model updates: announcement -> verify -> fetch -> verify -> stage -> swap at a safe point.

``on_announcement`` (a Zenoh callback) only queues; ``process()`` (the agent's link thread)
checks the manifest (``dtccl.protocol.release.check_manifest``: signature against the pinned
keys, vehicle class, model, expiry, version and release counter strictly increasing, length
under the download limit) before asking for a byte, then fetches the artifact piece by piece
from the keys the signed manifest names (``keys.artifact_key``), judging each reply as it
arrives (its exact length and the manifest's sha256 for that piece): a bad reply is dropped
and the next one tried, so memory stays within the manifest's length plus one piece, and a
replier with junk cannot block the release; if no good reply came for a piece, the release
is asked for again later (every ``FETCH_RETRY_S``, doubling up to ``LATEST_PERIOD_S``). The
whole artifact's sha256 is checked before it is unpacked.

Release keys under a pinned root (``dtccl.protocol.keyring``): with ``root_keys`` given, an
announcement's root-signed release-key list is checked first, before its manifest and its
statement. A newer valid list replaces the release keys (the configured ``trusted_keys`` are
only the keys until the first list) and is kept in the models dir, so a restart keeps it and
an older list stays refused; a release key it no longer names is revoked (its releases are
refused ``unknown_key``, and a release it signed that is staged but not yet swapped in is
dropped). Without ``root_keys`` the lists are ignored and the pinned keys are all there is.

The driving thread calls ``swap()`` between scenes: the staged release becomes current (the
old one stays as previous), the new policy is loaded and smoke-checked; if that fails the
store rolls back and the old policy drives on.

Every outcome is reported on ``dtccl/fleet/{bus}/updates`` (``UpdateReport``) and kept in
``reports``: ``installed``, ``rejected`` with its reason, ``rolled_back`` (``smoke_failed``).
A ``wrong_length`` / ``wrong_hash`` / ``fetch_failed`` rejection is of the replies, and the
release is tried again; the others are final for that signed manifest.

Every announcement and ``latest`` reply may carry the cloud's short-lived signed "latest"
statement (``dtccl.protocol.timestamp``); ``update_channel()`` says whether a valid one is
within its lifetime, which the bus reports in its status: a freeze (only an old valid
release answers, or nothing) shows as ``stale`` within that lifetime.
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
from dtccl.protocol.keyring import (
    KeyList,
    KeyListRejected,
    SignedKeyList,
    check_key_list,
    trusted_release_keys,
)
from dtccl.protocol.keys import announce_key, artifact_key, latest_key, updates_key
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
    RETRYABLE,
    Installed,
    Reason,
    ReleaseRejected,
    check_artifact,
    check_chunk,
    check_manifest,
)
from dtccl.protocol.timestamp import (
    Freshness,
    FreshnessClock,
    TimestampRejected,
    check_timestamp,
)
from edge_agent.models import ModelStore

log = logging.getLogger(__name__)

LATEST_PERIOD_S = 60.0
# A "latest" query nobody answered (the gate not up yet, or its queryable not yet known to the
# router) is asked again after 2 s, doubling up to LATEST_PERIOD_S.
LATEST_RETRY_S = 2.0
# A release whose pieces no replier served correctly is asked for again after 2 s, doubling.
FETCH_RETRY_S = 2.0

# Loads a checkpoint directory as a planner and smoke-checks it; raises if it is unusable.
PolicyLoader = Callable[[Path], Any]


@dataclass(frozen=True)
class Staged:
    manifest: Manifest
    path: Path
    key_id: str = ""  # the release key that signed it (a revocation unstages it)
    signature: str = ""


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
        root_keys: Mapping[str, Ed25519PublicKey] | None = None,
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
        # (signature, counter) already judged -> the reason it was refused
        self._refused: dict[tuple[str, int], str] = {}
        self._lock = threading.Lock()
        self.clock = clock
        self._next_latest = 0.0  # clock time of the next "latest" query
        self._latest_retry_s = LATEST_RETRY_S
        self._fetch_retry_s = FETCH_RETRY_S
        self.freshness = FreshnessClock()
        self._channel: Freshness = "unknown"
        self.root_keys = dict(root_keys or {})
        self.key_list: KeyList | None = None  # the newest root-signed list taken
        self._key_list_signed: SignedKeyList | None = None
        self._refused_lists: set[str] = set()  # signatures: counted and logged once each
        if self.root_keys:
            self._restore_key_list()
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
            self._note_key_list(a)  # first: it decides which keys the other two need
            self._note_timestamp(a)
            self._consider(a)

    def _restore_key_list(self) -> None:
        """The list kept in the models dir, checked again against the pinned root (a damaged
        or foreign file is refused and logged: the configured keys are used)."""
        try:
            signed = self.store.load_release_keys()
            if signed is None:
                return
            kl = check_key_list(signed, root_keys=self.root_keys, installed_version=0)
        except KeyListRejected as exc:
            self.counters["key_lists_refused"] += 1
            log.error("the kept release-key list is refused, using the configured keys: %s", exc)
            return
        self._take_key_list(signed, kl)

    def _note_key_list(self, a: ModelAnnouncement) -> None:
        """Take the announcement's root-signed release-key list if it is newer than the one
        held (``keyring.check_key_list``): kept on disk first, then trusted."""
        signed = a.release_keys
        if signed is None or not self.root_keys or signed == self._key_list_signed:
            return  # none, no root pinned, or the list held carried again
        if signed.signature in self._refused_lists:
            return  # refused already (a replay repeats with every "latest" reply)
        held = 0 if self.key_list is None else self.key_list.version
        try:
            kl = check_key_list(signed, root_keys=self.root_keys, installed_version=held)
        except KeyListRejected as exc:
            self._refused_lists.add(signed.signature)
            self.counters["key_lists_refused"] += 1
            log.warning("refused a release-key list: %s", exc)
            return
        self.store.save_release_keys(signed)  # before it is used: a restart keeps it
        self._take_key_list(signed, kl)
        self.counters["key_lists"] += 1
        log.info("release keys: list %d, keys %s", kl.version, ", ".join(kl.key_ids()))

    def _take_key_list(self, signed: SignedKeyList, kl: KeyList) -> None:
        self.key_list, self._key_list_signed = kl, signed
        self.trusted_keys = trusted_release_keys(kl)
        # A release refused for an unknown key may be signed by one this list adds.
        self._refused = {s: r for s, r in self._refused.items() if r != Reason.UNKNOWN_KEY}
        with self._lock:
            staged = self.staged
            if staged is not None and staged.key_id in self.trusted_keys:
                staged = None  # still trusted: it stays staged
            elif staged is not None:
                self.staged = None
        if staged is not None:  # signed by a key this list revokes: never swapped in
            m = staged.manifest
            self.store.discard_unpacked(staged.path)  # its unpacked files go too
            self._refused[(staged.signature, m.release_counter)] = Reason.UNKNOWN_KEY
            detail = f"signed by key {staged.key_id}, revoked by key list {kl.version}"
            self._report(m, "rejected", Reason.UNKNOWN_KEY, detail)

    def _note_timestamp(self, a: ModelAnnouncement) -> None:
        """Take the announcement's signed "latest" statement as news of a live channel if it
        checks out (``timestamp.check_timestamp``); a replayed or expired one is not."""
        if a.timestamp is None:
            return
        try:
            ts = check_timestamp(
                a.timestamp,
                trusted_keys=self.trusted_keys,
                vehicle_class=self.vehicle_class,
                manifest=a.release.manifest,
                now=self.now(),
                last_issued=self.freshness.last_issued,
            )
        except TimestampRejected as exc:
            self.counters["timestamps_refused"] += 1
            log.warning('refused a "latest" statement: %s', exc)
            return
        self.freshness.accept(ts)
        self.counters["timestamps"] += 1

    def update_channel(self) -> Freshness:
        """``fresh`` while a valid signed "latest" statement is within its lifetime, ``stale``
        once it has lapsed (frozen: only old statements, or none, reach this bus), ``unknown``
        before the first one. Logged once when it turns stale."""
        state = self.freshness.state(self.now())
        if state == "stale" and self._channel != "stale":
            log.warning(
                'update channel stale: no valid "latest" statement since %s (frozen?)',
                self.freshness.last_issued,
            )
        self._channel = state
        return state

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
            data = self._fetch(checked)
            try:
                check_artifact(data, checked)
            except ReleaseRejected as exc:  # every piece matched, the whole did not
                raise ReleaseRejected(
                    Reason.MALFORMED, f"the manifest is inconsistent: {exc}"
                ) from None
            try:
                path = self.store.unpack(checked, data)
            except ArtifactError as exc:
                raise ReleaseRejected(Reason.MALFORMED, str(exc)) from None
        except ReleaseRejected as exc:
            if exc.reason in RETRYABLE:  # the replies were bad, not the release: ask again
                self._next_latest = min(self._next_latest, self.clock() + self._fetch_retry_s)
                self._fetch_retry_s = min(2 * self._fetch_retry_s, LATEST_PERIOD_S)
            else:
                self._refused[seen] = exc.reason
            self._report(m, "rejected", exc.reason, exc.detail)
            return
        self._fetch_retry_s = FETCH_RETRY_S
        with self._lock:  # the driving thread takes it at its safe point
            self.staged = Staged(checked, path, a.release.key_id, a.release.signature)
        log.info("staged %s %s (release %d)", m.model, m.version, m.release_counter)

    def staged_release(self) -> Installed | None:
        """A staged release counts as installed for the next announcement's checks."""
        if self.staged is None:
            return None
        m = self.staged.manifest
        return Installed(m.model, m.version, m.release_counter)

    def _fetch(self, m: Manifest) -> bytes:
        """The artifact, piece by piece; a piece takes the first reply that checks out.
        ``ReleaseRejected`` (a ``RETRYABLE`` reason) if a piece had none: the last bad
        reply's reason, or ``fetch_failed`` if nobody answered."""
        out = bytearray()
        for index in range(len(m.chunks)):
            key = artifact_key(m.vehicle_class, m.model, m.version, index)
            refusal = ReleaseRejected(Reason.FETCH_FAILED, f"no reply for {key}")
            for reply in self.link.query(key, timeout_s=self.fetch_timeout_s):
                try:
                    check_chunk(reply.payload, m, index)
                except ReleaseRejected as exc:
                    refusal = exc
                    self.counters["bad_replies"] += 1
                    log.warning("dropped a bad reply for %s: %s", key, exc)
                    continue
                out += reply.payload
                break
            else:
                raise refusal
        return bytes(out)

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
