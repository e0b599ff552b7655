"""The fleet as Zenoh sees it: which buses are up (liveliness), what they last reported
(``BusStatus``) and how far each model version has driven.

``FleetMonitor`` subscribes to every bus's status; with a registry it records what each
registered bus runs (``Registry.record_bus_report``, as ``<model>@<version>``, the
registry's convention); a status from a bus the registry does not know, or naming a version
it does not know, is refused (counted, logged) and reaches neither the registry nor the
tallies. Buses online come from the liveliness tokens ``dtccl/fleet/{bus}/alive`` (asked on
demand: a token disappears by itself when its bus's session dies, so there is no state here
to go stale).

Kilometres, takeovers and disengagement events (the paper's: a takeover after >= 3 s of
cruise, held >= 2 s, one clip each; ``BusStatus.events``) per version are tallied from
successive statuses of a bus: the difference between two statuses goes to the version the
later one names (a bus swaps models
only between scenes, so at most one status period is misattributed). A bus whose counters go
down has restarted: its new counters count from zero. The tally lives in memory since the
monitor started (docs/DASHBOARD.md); clips per version are in the registry for good.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass

from dtccl.protocol.keys import ALL_ALIVE, ALL_STATUS, KeyExprError, parse_bus_key
from dtccl.protocol.link import Handle, Link, Sample
from dtccl.protocol.messages import BusStatus, MessageError, decode
from services.registry.errors import NotFoundError
from services.registry.repository import Registry

log = logging.getLogger(__name__)


def running_version(status: BusStatus) -> str:
    """The registry's name for what a bus runs: ``planner@3`` (``@0``: the shipped base)."""
    return f"{status.model}@{status.model_version}"


@dataclass
class VersionTally:
    version: str  # ``<model>@<version>``
    km: float = 0.0
    takeovers: int = 0  # every cruise -> off
    buses: int = 0  # buses whose latest status names this version
    events: int = 0  # the paper's disengagements (one clip each)

    @property
    def per_100km(self) -> float | None:
        """Disengagements (events) per 100 km."""
        return None if self.km <= 0 else 100.0 * self.events / self.km


@dataclass(frozen=True)
class TallyPoint:
    """The fleet's cumulative figures for one version at one time (the dashboard's plot)."""

    time_s: float  # unix seconds
    version: str
    km: float
    takeovers: int
    events: int = 0


class FleetMonitor:
    """``FleetMonitor(link, registry=None)``; ``close()`` undeclares its subscription.

    ``history_every_s``: at most one ``TallyPoint`` per version per this many seconds (the
    plot needs a curve, not every status); ``max_points`` bounds the memory."""

    def __init__(
        self,
        link: Link,
        registry: Registry | None = None,
        *,
        history_every_s: float = 1.0,
        max_points: int = 5000,
    ) -> None:
        self.link, self.registry = link, registry
        self.history_every_s, self.max_points = history_every_s, max_points
        self.counters: Counter[str] = Counter()
        self.latest: dict[str, BusStatus] = {}
        self.tallies: dict[str, VersionTally] = {}
        self.history: list[TallyPoint] = []
        self._last_point: dict[str, float] = {}
        self._lock = threading.Lock()
        self._handle: Handle = link.subscribe(ALL_STATUS, self.on_status)

    def close(self) -> None:
        self._handle.close()

    def on_status(self, sample: Sample) -> None:
        try:
            bus_id = parse_bus_key(sample.key, "status")
            status = decode(BusStatus, sample.payload)
            if status.bus_id != bus_id:
                raise MessageError(f"status of {status.bus_id} on key {sample.key}")
        except (KeyExprError, MessageError) as exc:
            self.counters["malformed"] += 1
            log.warning("dropped a malformed status on %s: %s", sample.key, exc)
            return
        if self.registry is not None:
            refusal = self._refusal(status)
            if refusal is not None:
                self.counters[refusal] += 1
                log.warning("refused the status of %s: %s", bus_id, refusal)
                return
            self.registry.record_bus_report(bus_id, running_version=running_version(status))
        self.observe(status)

    def _refusal(self, status: BusStatus) -> str | None:
        """Why the registry must not take this status (its counter), or None. The schema
        already refused non-finite and negative figures and malformed versions; here the bus
        must be registered and its version one the registry knows (``0`` is the shipped
        base policy): a status naming ``planner@999`` is refused, not recorded or tallied.
        (Its bus still shows as online: that is its liveliness token.)"""
        assert self.registry is not None
        try:
            self.registry.get_bus(status.bus_id)
        except NotFoundError:
            return "unregistered"
        version = status.model_version
        if version == "0":
            return None
        try:
            self.registry.get_model_version(status.model, int(version))
        except (ValueError, NotFoundError):  # "1.2" is not a registry version number
            return "unknown_version"
        return None

    def observe(self, status: BusStatus) -> None:
        """Fold one status into the tallies (pure bookkeeping; tests call it directly)."""
        version = running_version(status)
        with self._lock:
            self.counters["status"] += 1
            before = self.latest.get(status.bus_id)
            if before is not None and status.time_ns < before.time_ns:
                return  # a late, reordered status: the newer one counted already
            # A bus first seen brings its whole run so far (it may predate the monitor); one
            # whose counters went down restarted and counts from zero.
            if (
                before is None
                or status.km < before.km
                or status.takeovers < before.takeovers
                or status.events < before.events
            ):
                d_km, d_takeovers, d_events = status.km, status.takeovers, status.events
            else:
                d_km = status.km - before.km
                d_takeovers = status.takeovers - before.takeovers
                d_events = status.events - before.events
            self.latest[status.bus_id] = status
            tally = self.tallies.setdefault(version, VersionTally(version))
            tally.km += d_km
            tally.takeovers += d_takeovers
            tally.events += d_events
            for t in self.tallies.values():
                t.buses = sum(1 for s in self.latest.values() if running_version(s) == t.version)
            now = time.time()
            if now - self._last_point.get(version, 0.0) >= self.history_every_s:
                self._last_point[version] = now
                point = TallyPoint(now, version, tally.km, tally.takeovers, tally.events)
                self.history.append(point)
                del self.history[: max(0, len(self.history) - self.max_points)]

    def online(self, *, timeout_s: float = 1.0) -> set[str]:
        """Buses with a live token now (a liveliness query on the link)."""
        buses = set()
        for key in self.link.alive(ALL_ALIVE, timeout_s=timeout_s):
            try:
                buses.add(parse_bus_key(key, "alive"))
            except KeyExprError:
                continue
        return buses

    def snapshot(self) -> tuple[dict[str, BusStatus], list[VersionTally], list[TallyPoint]]:
        """Copies of the latest statuses, the tallies (by version) and the history."""
        with self._lock:
            tallies = [
                VersionTally(t.version, t.km, t.takeovers, t.buses, t.events)
                for t in sorted(self.tallies.values(), key=lambda t: t.version)
            ]
            return dict(self.latest), tallies, list(self.history)


__all__ = ["FleetMonitor", "TallyPoint", "VersionTally", "running_version"]
