"""The edge agent: one bus's daemon, wired from its parts.

Two threads:

- the driving thread (``run``'s caller) drives one scene at a time with the current policy
  and spools each clip before anything is sent; between scenes (the safe point) it swaps in a
  staged model release
- the link thread pumps the forwarder (send / resend / ack), handles model announcements
  (verify, fetch, stage) and publishes the bus status every ``status_period_s``

The liveliness token ``dtccl/fleet/{bus}/alive`` exists while the agent runs. ``stop`` (set by
SIGTERM / SIGINT in ``__main__``) ends both loops after the scene being driven; ``close``
undeclares everything and closes the session, so the process exits without hanging.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dtccl.atomic import atomic_file
from dtccl.protocol.keys import alive_key, status_key
from dtccl.protocol.link import Link
from dtccl.protocol.manifest import load_trusted_keys
from dtccl.protocol.messages import BusStatus, encode
from edge_agent.models import ModelStore
from edge_agent.sender import Backoff, Forwarder
from edge_agent.settings import EdgeSettings
from edge_agent.spool import Spool, SpoolFull
from edge_agent.updater import Updater

log = logging.getLogger(__name__)

LINK_TICK_S = 0.05
PARKED_SWAP_S = 0.5  # a parked bus looks for a staged release this often


def next_boot(spool_dir: Path) -> int:
    """This start's boot number (persisted beside the spool; clip ids carry it)."""
    path = spool_dir / ".boot"
    boot = int(path.read_text()) + 1 if path.is_file() else 0
    spool_dir.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, "w", encoding="utf-8") as f:
        f.write(str(boot))
    return boot


def policy_version(path: str | Path) -> str:
    from dtccl.fleet.fleet import policy_version as fleet_policy_version

    return fleet_policy_version(path)


class EdgeAgent:
    """``source``: ``SimSource`` / ``LogSource`` (anything with ``step(planner, version)``,
    ``done`` and ``counters``); ``loader(path) -> planner`` loads and smoke-checks a policy."""

    def __init__(
        self,
        settings: EdgeSettings,
        link: Link,
        source: Any,
        loader: Callable[[Path], Any],
    ) -> None:
        from dtccl.planners.learned.planner import default_policy_path

        self.settings, self.link, self.source, self.loader = settings, link, source, loader
        self.started = time.monotonic()
        self.spool = Spool(settings.spool_dir, settings.spool_max_bytes, settings.spool_policy)
        base = settings.base_policy or default_policy_path()
        self.store = ModelStore(settings.models_dir, settings.model_name, Path(base))
        self.forwarder = Forwarder(
            link,
            self.spool,
            settings.bus_id,
            backoff=Backoff(settings.resend_initial_s, settings.resend_max_s),
            max_in_flight=settings.max_in_flight,
            seed=settings.seed,
        )
        self.updater = Updater(
            link,
            self.store,
            bus_id=settings.bus_id,
            vehicle_class=settings.vehicle_class,
            trusted_keys=load_trusted_keys(settings.trusted_keys),
            root_keys=load_trusted_keys(settings.root_keys),
            max_bytes=settings.max_artifact_bytes,
            fetch_timeout_s=settings.fetch_timeout_s,
        )
        self._token = link.token(alive_key(settings.bus_id))
        self.policy = self._load_current()
        self.version = policy_version(self.store.state.current.path)
        self.stop = threading.Event()
        self.errors = 0
        self._last_status = 0.0
        self._thread: threading.Thread | None = None

    def _load_current(self) -> Any:
        """The installed policy; if it no longer loads (a damaged disk), the previous one."""
        current = self.store.state.current
        try:
            return self.loader(Path(current.path))
        except Exception:
            if self.store.state.previous is None:
                raise
            log.exception("installed model %s does not load; rolling back", current.path)
            return self.loader(Path(self.store.rollback().path))

    # --- the driving side --------------------------------------------------------------------

    def safe_point(self) -> None:
        """Between scenes: swap in a staged release, if any."""
        new = self.updater.swap(self.loader)
        if new is not None:
            self.policy = new
            self.version = policy_version(self.store.state.current.path)
            log.info("now driving %s", self.version)

    def drive_step(self) -> int:
        """One scene (or one recorded clip); returns the clips spooled."""
        self.safe_point()
        n = 0
        for clip in self.source.step(self.policy, self.version):
            try:
                self.spool.put(clip.clip_id, clip.data, clip.sha256, clip.policy_version)
                n += 1
            except SpoolFull as exc:
                log.error("%s", exc)
        return n

    def finished(self) -> bool:
        km = self.settings.km
        return bool(self.source.done) or (km is not None and self.source.counters.km >= km)

    # --- the link side -----------------------------------------------------------------------

    def link_step(self) -> None:
        self.forwarder.pump()
        self.updater.process()
        now = time.monotonic()
        if now - self._last_status >= self.settings.status_period_s:
            self._last_status = now
            self.publish_status()

    def status(self) -> BusStatus:
        c, cur = self.source.counters, self.store.state.current.release
        return BusStatus(
            bus_id=self.settings.bus_id,
            route=self.settings.route,
            time_ns=time.time_ns(),
            uptime_s=round(time.monotonic() - self.started, 3),
            policy_version=self.version,
            model=cur.model,
            model_version=cur.version,
            release_counter=cur.release_counter,
            km=round(c.km, 4),
            takeovers=c.takeovers,
            events=c.events,
            spool_depth=self.spool.depth,
            spool_bytes=self.spool.bytes,
            clips_acked=self.forwarder.counters["acked"],
            clips_dropped=self.spool.dropped + self.forwarder.counters["rejected"],
            # Refused inputs all count here: malformed acks and updates, and acks that did not
            # echo the clip's sha256 (forged or unreadable: edge_agent/sender.py).
            malformed=self.forwarder.counters["malformed"]
            + self.forwarder.counters["unverified_ack"]
            + self.updater.counters["malformed"],
            updates=self.updater.update_channel(),
        )

    def publish_status(self) -> None:
        self.link.put(status_key(self.settings.bus_id), encode(self.status()))

    def _link_loop(self) -> None:
        while not self.stop.is_set():
            self.forwarder.wake.clear()
            try:
                self.link_step()
            except Exception:  # the link thread must survive anything a message does
                self.errors += 1
                log.exception("link step failed")
            # An ack wakes the loop early (a window slot is free); stop is seen within a tick.
            self.forwarder.wake.wait(LINK_TICK_S)

    def start_link_thread(self) -> None:
        self._thread = threading.Thread(target=self._link_loop, name="edge-link", daemon=True)
        self._thread.start()

    def run(self) -> None:
        """Drive until ``stop`` or the source is done; then keep forwarding until ``stop``
        (a finished bus still owes the cloud its spooled clips)."""
        self.start_link_thread()
        try:
            while not self.stop.is_set() and not self.finished():
                self.drive_step()
            # Parked (km reached, log done): still a safe point, so a staged release is
            # installed here too, not only before a next scene that never comes.
            while not self.stop.wait(PARKED_SWAP_S):
                self.safe_point()
        finally:
            self.close()

    def close(self) -> None:
        self.stop.set()
        self.forwarder.wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10)
        try:
            self.publish_status()
        except Exception:  # the session may already be gone; the token says we are down
            log.debug("final status not sent", exc_info=True)
        self.link.close()
        self.spool.close()


__all__ = ["EdgeAgent", "next_boot"]
