"""The model publisher: the cloud's end of model releases (the gate reuses it).

``publish(signed, artifact)`` keeps the artifact, serves its pieces on their artifact keys (a
queryable, so a bus fetches it when it is ready, not when it is announced; one
``Manifest.chunk_bytes`` piece per query, so no reply is larger than that), answers ``latest``
queries (a bus that was off when a release was announced asks on start) and puts the
announcement; both carry a freshly signed "latest" statement when it has a ``timestamper``,
and the fleet's signed release-key list when it has a ``key_list`` (``keyring.py``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from dtccl.protocol.keyring import SignedKeyList
from dtccl.protocol.keys import (
    KeyExprError,
    announce_key,
    artifacts_of,
    latest_key,
    parse_artifact_key,
)
from dtccl.protocol.link import Handle, Link
from dtccl.protocol.manifest import Manifest, SignedManifest
from dtccl.protocol.messages import ARTIFACT_ENCODING, JSON_ENCODING, ModelAnnouncement, encode
from dtccl.protocol.timestamp import SignedTimestamp


def announcement_for(signed: SignedManifest) -> ModelAnnouncement:
    return ModelAnnouncement(release=signed)


class ModelPublisher:
    """Serves the artifacts and the latest announcement of one vehicle class on ``link``."""

    def __init__(
        self,
        link: Link,
        vehicle_class: str,
        *,
        timestamper: Callable[[Manifest], SignedTimestamp] | None = None,
        key_list: SignedKeyList | None = None,
    ) -> None:
        """``timestamper`` signs the short-lived "latest" statement each announcement and
        ``latest`` reply carries (``timestamp.sign_timestamp`` with the release key); without
        one they carry none and buses report their update channel ``unknown``.
        ``key_list``: the root-signed release-key list each of them carries (assign
        ``self.key_list`` to hand out a newer one); without one they carry none."""
        self.link, self.vehicle_class, self.timestamper = link, vehicle_class, timestamper
        self.key_list = key_list
        self.artifacts: dict[tuple[str, str], tuple[int, bytes]] = {}  # (model, version)
        self.latest: ModelAnnouncement | None = None
        self.served = 0
        self._lock = threading.Lock()
        self._handles: list[Handle] = [
            link.serve(artifacts_of(vehicle_class), self._artifact),
            link.serve(latest_key(vehicle_class), self._latest),
        ]

    def publish(
        self, signed: SignedManifest, artifact: bytes, *, announce: bool = True
    ) -> ModelAnnouncement:
        """Serve ``artifact`` for ``signed`` and announce it. The bytes are served as given
        (a publisher does not check them: the bus does, and the tests rely on that)."""
        a = announcement_for(signed)
        m = signed.manifest
        with self._lock:
            self.artifacts[(m.model, m.version)] = (m.chunk_bytes, artifact)
            self.latest = a
        if announce:
            self.announce(a)
        return a

    def announce(self, announcement: ModelAnnouncement) -> None:
        payload = encode(self._stamped(announcement))
        self.link.put(announce_key(self.vehicle_class), payload, block=True)

    def _stamped(self, a: ModelAnnouncement) -> ModelAnnouncement:
        update: dict[str, object] = {}
        if self.key_list is not None:
            update["release_keys"] = self.key_list
        if self.timestamper is not None:
            update["timestamp"] = self.timestamper(a.release.manifest)
        return a.model_copy(update=update) if update else a

    def _artifact(self, key: str) -> tuple[bytes, str] | None:
        try:
            _, model, version, index = parse_artifact_key(key)
        except KeyExprError:
            return None  # a wildcard or junk query: no piece answers it
        with self._lock:
            size, data = self.artifacts.get((model, version), (1, b""))
            piece = data[index * size : (index + 1) * size]
            self.served += index == 0 and bool(piece)  # artifacts begun, for tests and the page
        return (piece, ARTIFACT_ENCODING) if piece else None

    def _latest(self, _key: str) -> tuple[bytes, str] | None:
        with self._lock:
            latest = self.latest
        return None if latest is None else (encode(self._stamped(latest)), JSON_ENCODING)

    def close(self) -> None:
        for h in self._handles:
            h.close()


__all__ = ["ModelPublisher", "announcement_for"]
