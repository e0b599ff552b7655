"""The model publisher: the cloud's end of model releases (the gate reuses it).

``publish(signed, artifact)`` keeps the artifact, serves it on its artifact key (a queryable,
so a bus fetches it when it is ready, not when it is announced), answers ``latest`` queries
(a bus that was off when a release was announced asks on start) and puts the announcement.
"""

from __future__ import annotations

import threading

from dtccl.protocol.keys import announce_key, artifact_key, artifacts_of, latest_key
from dtccl.protocol.link import Handle, Link
from dtccl.protocol.manifest import SignedManifest
from dtccl.protocol.messages import ARTIFACT_ENCODING, JSON_ENCODING, ModelAnnouncement, encode


def announcement_for(signed: SignedManifest) -> ModelAnnouncement:
    m = signed.manifest
    return ModelAnnouncement(
        release=signed, artifact_key=artifact_key(m.vehicle_class, m.model, m.version)
    )


class ModelPublisher:
    """Serves the artifacts and the latest announcement of one vehicle class on ``link``."""

    def __init__(self, link: Link, vehicle_class: str) -> None:
        self.link, self.vehicle_class = link, vehicle_class
        self.artifacts: dict[str, bytes] = {}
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
        with self._lock:
            self.artifacts[a.artifact_key] = artifact
            self.latest = a
        if announce:
            self.announce(a)
        return a

    def announce(self, announcement: ModelAnnouncement) -> None:
        self.link.put(announce_key(self.vehicle_class), encode(announcement), block=True)

    def _artifact(self, key: str) -> tuple[bytes, str] | None:
        with self._lock:
            data = self.artifacts.get(key)
            self.served += data is not None
        return None if data is None else (data, ARTIFACT_ENCODING)

    def _latest(self, _key: str) -> tuple[bytes, str] | None:
        with self._lock:
            latest = self.latest
        return None if latest is None else (encode(latest), JSON_ENCODING)

    def close(self) -> None:
        for h in self._handles:
            h.close()


__all__ = ["ModelPublisher", "announcement_for"]
