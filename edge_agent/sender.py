"""The forwarder: sends spooled clips, resends with backoff, deletes them when acked.

``pump()`` (called often, from the agent's link thread) sends every spooled clip that is due,
oldest first, with at most ``max_in_flight`` clips awaiting an ack. A clip is due when it was
never sent, or when its last send got no ack within its backoff: ``initial_s`` doubling per
attempt up to ``max_s``, with ±20 % seeded jitter so that buses that lost the same router do
not resend in step. Nothing is kept in memory that the spool does not have: after a restart
every spooled clip is simply due again, and the receiver dedupes by clip id.

An ack is acted on only if it echoes the sha256 of the spooled clip (``ClipAck.sha256``):
whoever can put on the bus's ack keys without the clip's hash cannot make it delete a clip
the cloud never got (``counters["unverified_ack"]``; docs/SECURITY.md).
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from dtccl.protocol.keys import KeyExprError, acks_of, clip_key, parse_fleet_key
from dtccl.protocol.link import Link, Sample
from dtccl.protocol.messages import CLIP_ENCODING, ClipAck, ClipHeader, MessageError, decode, encode
from edge_agent.spool import Spool

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Backoff:
    initial_s: float = 1.0
    max_s: float = 60.0
    jitter: float = 0.2

    def delay(self, attempt: int, u: float) -> float:
        """Seconds to wait for an ack after send number ``attempt`` (1, 2, ...); ``u`` in [0, 1)."""
        base = min(self.max_s, self.initial_s * 2 ** (attempt - 1))
        return base * (1 + self.jitter * (2 * u - 1))


class Forwarder:
    def __init__(
        self,
        link: Link,
        spool: Spool,
        bus_id: str,
        *,
        backoff: Backoff = Backoff(),
        max_in_flight: int = 16,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link, self.spool, self.bus_id = link, spool, bus_id
        self.backoff, self.max_in_flight, self.clock = backoff, max_in_flight, clock
        self.counters: Counter[str] = Counter()
        self._rng = random.Random(seed)
        self._sent: dict[str, tuple[int, float]] = {}  # clip id -> (attempts, due again at)
        self._lock = threading.Lock()
        # Set by every ack: a window slot is free, so the pumping thread need not poll.
        self.wake = threading.Event()
        self._handle = link.subscribe(acks_of(bus_id), self.on_ack)

    def close(self) -> None:
        self._handle.close()

    def _count(self, name: str) -> None:
        with self._lock:  # callbacks run on several Zenoh threads at once
            self.counters[name] += 1

    def on_ack(self, sample: Sample) -> None:
        try:
            bus_id, clip_id = parse_fleet_key(sample.key, "acks")
            ack = decode(ClipAck, sample.payload)
            if (ack.bus_id, ack.clip_id) != (bus_id, clip_id) or bus_id != self.bus_id:
                raise MessageError(f"ack for {ack.bus_id}/{ack.clip_id} on key {sample.key}")
        except (KeyExprError, MessageError) as exc:
            self._count("malformed")
            log.warning("dropped a malformed ack on %s: %s", sample.key, exc)
            return
        entry = self.spool.get(clip_id)
        self.wake.set()
        if entry is None:  # acked before (a resend's second ack) or dropped by the cap
            self._count("ack_not_spooled")
            return
        if ack.sha256 != entry.sha256:
            # Only an ack that echoes the sha256 this bus sent may change the spool: one
            # without it (a forgery, or the cloud could not read the header) or naming other
            # bytes is counted and logged, and the clip stays until a verified ack comes.
            self._count("unverified_ack")
            log.warning(
                "ignored a %s ack for %s that %s (reason: %s); keeping the clip",
                ack.status,
                clip_id,
                "echoes no sha256" if ack.sha256 is None else "names another sha256",
                ack.reason or "-",
            )
            return
        if ack.status in ("stored", "duplicate"):
            with self._lock:
                self._sent.pop(clip_id, None)
                if self.spool.remove(clip_id):
                    self.counters["acked"] += 1
        elif ack.retry:  # damaged on the way: due again now
            with self._lock:
                self.counters["retry_requested"] += 1
                if clip_id in self._sent:
                    self._sent[clip_id] = (self._sent[clip_id][0], 0.0)
        else:  # the cloud will never take it: drop it, loudly
            log.error("cloud rejected clip %s: %s; dropping it", clip_id, ack.reason)
            with self._lock:
                self._sent.pop(clip_id, None)
                if self.spool.remove(clip_id):
                    self.counters["rejected"] += 1

    def pump(self) -> int:
        """Send what is due; returns the number of clips sent."""
        now = self.clock()
        entries = self.spool.entries()
        with self._lock:
            # Only what was sent is looked at, never the whole spool: a pump follows every ack,
            # and a bus back from a long outage may hold thousands of clips (a scan per ack
            # made draining them quadratic: ~0.9 ms per pump at 4,000 clips).
            for gone in [c for c in self._sent if self.spool.get(c) is None]:
                del self._sent[gone]  # dropped by the spool cap meanwhile
            waiting = sum(1 for a, due in self._sent.values() if due > now)
        sent = 0
        for e in entries:  # oldest first; stops as soon as the window is full
            if waiting + sent >= self.max_in_flight:
                break
            with self._lock:
                attempts, due_at = self._sent.get(e.clip_id, (0, 0.0))
            if due_at > now:  # awaiting its ack
                continue
            attempts += 1
            try:
                data = self.spool.read(e.clip_id)
            except FileNotFoundError:  # acked or dropped between the listing and now
                continue
            header = ClipHeader(
                bus_id=self.bus_id,
                clip_id=e.clip_id,
                sha256=e.sha256,
                length=e.length,
                policy_version=e.policy_version,
                attempt=attempts,
            )
            with self._lock:  # before the put: the ack may come back before put returns
                self._sent[e.clip_id] = (
                    attempts,
                    now + self.backoff.delay(attempts, self._rng.random()),
                )
            self.link.put(
                clip_key(self.bus_id, e.clip_id),
                data,
                attachment=encode(header),
                encoding=CLIP_ENCODING,
                block=True,
            )
            with self._lock:
                self.counters["sent"] += 1
                self.counters["resent"] += attempts > 1
            sent += 1
        return sent


__all__ = ["Backoff", "Forwarder"]
