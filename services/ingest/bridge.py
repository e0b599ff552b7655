"""The Zenoh bridge of ingest: clips put on ``dtccl/fleet/{bus}/clips/{clip}`` go through the
same ``intake_clip`` as ``POST /clips`` and are acked on ``dtccl/fleet/{bus}/acks/{clip}``.

It is the protocol's reference ``ClipReceiver`` (subscription, worker pool with back
pressure, the transport checks: header names the key's bus and clip, length and sha256 as
the header says) with the registry and the object store behind it instead of files:

- ``IntakeStore`` is the receiver's ``ClipStore``: ``stored_sha256`` asks the registry,
  ``store`` calls ``intake_clip`` (validate, dedupe, store, row, enqueue) and turns an
  ``IntakeError`` into ``ClipRejected`` with the intake's kind and detail
- ``ClipBridge`` adds what a cloud must check first: the bus is registered and not
  disabled, and the clip is under the size cap

Acks (docs/INGEST.md, "The Zenoh bridge"):

==============================================  ===============================================
a new clip                                      ``stored`` (sha256)
the same bytes again (a resend)                 ``duplicate``, nothing stored twice
truncated / damaged on the way                  ``rejected`` + ``retry`` (the bus resends now)
invalid clip, over the cap                      ``rejected`` with the reason (the bus drops it)
a disabled bus                                  ``rejected``: ``bus ... is disabled``
a malformed header                              ``rejected`` with the reason and no sha256:
                                                the bus logs it and keeps the clip (an ack
                                                that echoes no sha256 deletes nothing)
an unknown bus, a key that is not a clip key    no ack (counted, logged); the bus keeps it
                                                spooled and resends after its backoff, so
                                                registering it later loses nothing
a server fault (database, disk)                 no ack: the bus resends after its backoff
==============================================  ===============================================

Authentication: the router binds a key prefix to a bus. With the generated config
(dtccl/protocol/acl.py, docs/SECURITY.md) every link is mutual TLS and bus ``B`` may put only
under ``dtccl/fleet/B/**``; zenoh-python exposes no sample's authenticated source, so this
bridge cannot check the sender itself and relies on that ACL. It checks what it can: the
key's bus is registered and enabled and the clip file names that bus (``wrong_bus``). The
REST route checks the bus's bearer token.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import NoDecode

from dtccl.protocol.keys import ALL_CLIPS
from dtccl.protocol.link import Link
from dtccl.protocol.messages import ClipAck, ClipHeader
from dtccl.protocol.receiver import ClipReceiver, ClipRejected
from dtccl.protocol.settings_util import split_csv
from services.ingest.config import IngestSettings
from services.ingest.intake import Enqueue, IntakeError, intake_clip
from services.ingest.limits import IntakeLimiter, shared_limiter
from services.registry.errors import NotFoundError
from services.registry.repository import Registry
from services.store.objects import FilesystemObjectStore

log = logging.getLogger(__name__)

CommaList = Annotated[list[str], NoDecode]


class BridgeSettings(IngestSettings):
    """Plus ``DTCCL_ZENOH_CONNECT`` (routers to connect to, comma-separated; the edge agent's
    name for the same thing) and ``DTCCL_BRIDGE_WORKERS`` (threads taking clips in; 0: in the
    Zenoh callback)."""

    zenoh_connect: CommaList = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    # The folder of this party's TLS identity (dtccl fleet enroll): <name>.pem, <name>.key,
    # ca.pem; required with tls/ endpoints (docs/SECURITY.md)
    zenoh_tls_dir: Path | None = None
    bridge_workers: int = Field(default=2, ge=0, le=64)

    @field_validator("zenoh_connect", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_csv(v)  # comma-separated in the environment


class IntakeStore:
    """The receiver's ``ClipStore`` over the registry and the object store."""

    def __init__(
        self,
        registry: Registry,
        store: FilesystemObjectStore,
        *,
        max_bytes: int,
        enqueue: Enqueue,
        limiter: IntakeLimiter | None = None,
        max_inflate_bytes: int | None = None,
        slot_wait_s: float = 60.0,
    ) -> None:
        # ``objects``, not ``store``: ``store`` is the ClipStore method
        self.registry, self.objects = registry, store
        self.max_bytes, self.enqueue = max_bytes, enqueue
        # shared with a REST app of this process: one cap on clips in validation at once
        self.limiter = limiter or shared_limiter()
        self.max_inflate_bytes, self.slot_wait_s = max_inflate_bytes, slot_wait_s

    def stored_sha256(self, bus_id: str, clip_id: str) -> str | None:
        """The sha256 stored for this bus's clip id. A row of another bus is not this
        bus's business: ``None``, and the intake says ``wrong_bus`` or ``conflict``."""
        try:
            clip = self.registry.get_clip(clip_id)
        except NotFoundError:
            return None
        return clip.sha256 if clip.bus_id == bus_id else None

    def store(self, bus_id: str, clip_id: str, data: bytes, sha256: str) -> None:
        """``IntakeBusy`` (no ack: the bus resends after its backoff) when no intake slot
        came free in ``slot_wait_s``."""
        try:
            with self.limiter.slot(wait=self.slot_wait_s):
                intake_clip(
                    [data],
                    bus_id=bus_id,
                    registry=self.registry,
                    store=self.objects,
                    max_bytes=self.max_bytes,
                    enqueue=self.enqueue,
                    expect_clip_id=clip_id,
                    max_inflate_bytes=self.max_inflate_bytes,
                )
        except IntakeError as e:
            raise ClipRejected(f"{e.kind}: {e.detail}") from None


class ClipBridge(ClipReceiver):
    """Subscribes to every bus's clips on ``link`` (``close()`` undeclares it and waits for
    the clips in hand). ``counters``: the receiver's (``received``, ``stored``,
    ``duplicate``, ``rejected``, ``malformed``) plus ``unknown_bus``."""

    def __init__(
        self,
        link: Link,
        *,
        registry: Registry,
        store: FilesystemObjectStore,
        max_bytes: int,
        enqueue: Enqueue,
        workers: int = 2,
        key: str = ALL_CLIPS,
        limiter: IntakeLimiter | None = None,
        max_inflate_bytes: int | None = None,
    ) -> None:
        self.registry, self.max_bytes = registry, max_bytes
        intake = IntakeStore(
            registry,
            store,
            max_bytes=max_bytes,
            enqueue=enqueue,
            limiter=limiter,
            max_inflate_bytes=max_inflate_bytes,
        )
        super().__init__(link, intake, key=key, workers=workers)

    def _admit(self, bus_id: str, clip_id: str, header: ClipHeader, data: bytes) -> ClipAck | None:
        """The bridge's own checks, then the receiver's (transport, dedupe, intake)."""
        try:
            bus = self.registry.get_bus(bus_id)
        except NotFoundError:
            self._count("unknown_bus")
            log.warning("clip %s from unregistered bus %r: not acked", clip_id, bus_id)
            return None

        def rejected(reason: str) -> ClipAck:
            return ClipAck(
                bus_id=bus_id,
                clip_id=clip_id,
                status="rejected",
                sha256=header.sha256,  # the echo the bus checks before it drops the clip
                reason=reason,
            )

        if bus.disabled:
            return rejected(f"bus {bus_id!r} is disabled")
        size = max(len(data), header.length)
        if size > self.max_bytes:
            return rejected(
                f"too_large: clip of {size} bytes over the limit of {self.max_bytes} bytes"
            )
        return self._handle_clip(bus_id, clip_id, header, data)


def open_bridge(
    settings: BridgeSettings,
    link: Link,
    *,
    registry: Registry,
    store: FilesystemObjectStore | None = None,
    enqueue: Enqueue,
) -> ClipBridge:
    """A bridge with the settings' cap, store and worker count."""
    return ClipBridge(
        link,
        registry=registry,
        store=store or FilesystemObjectStore(settings.resolved_store_dir()),
        max_bytes=settings.max_clip_bytes,
        enqueue=enqueue,
        workers=settings.bridge_workers,
        limiter=shared_limiter(settings.intake_slots),
        max_inflate_bytes=settings.max_inflate_bytes,
    )


def serve(
    settings: BridgeSettings, stop: threading.Event, *, enqueue: Enqueue | None = None
) -> None:
    """Run a bridge and a fleet monitor until ``stop`` is set, then close them and the
    session (in that order: nothing may stay declared on an open session at exit).
    ``enqueue`` defaults to an ``EnqueueRecorder`` (the pipeline passes its Celery hook)."""
    from dtccl.protocol.identity import link_identity
    from dtccl.protocol.link import ZenohLink
    from services.fleet.monitor import FleetMonitor
    from services.ingest.intake import EnqueueRecorder
    from services.registry.migrate import upgrade_database

    url = settings.resolved_database_url()
    if url.startswith("sqlite:///"):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    if settings.migrate_on_start:
        upgrade_database(url)
    registry = Registry(url)
    tls = link_identity(settings.zenoh_connect, settings.zenoh_tls_dir, "ingest")
    link = ZenohLink.connect(settings.zenoh_connect, tls=tls)  # retries until a router answers
    bridge = monitor = None
    try:
        bridge = open_bridge(
            settings, link, registry=registry, enqueue=enqueue or EnqueueRecorder()
        )
        monitor = FleetMonitor(link, registry)
        log.info("ingest bridge: subscribed to %s via %s", ALL_CLIPS, settings.zenoh_connect)
        stop.wait()
    finally:
        for part in (monitor, bridge):
            if part is not None:
                part.close()
        link.close()
        registry.dispose()


def main(argv: list[str] | None = None) -> int:
    """``python -m services.ingest.bridge``: ``BridgeSettings()`` from the environment;
    SIGTERM / SIGINT end it cleanly."""
    import signal

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    serve(BridgeSettings(), stop)
    return 0


if __name__ == "__main__":
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())  # its links are closed: no interpreter finalization (see there)


__all__ = ["BridgeSettings", "ClipBridge", "IntakeStore", "main", "open_bridge", "serve"]
