"""The Zenoh bridge over real Zenoh on loopback: a bus-side link sends real clips and gets
acks; resends are duplicates stored once; bad clips are nacked with a reason and leave
nothing; a bridge restart under a sending edge agent loses and doubles nothing."""

from __future__ import annotations

import threading

import pytest
from link_testing import sha, wait_for

from dtccl.protocol.keys import acks_of, alive_key, clip_key, status_key
from dtccl.protocol.link import ZenohLink
from dtccl.protocol.messages import CLIP_ENCODING, BusStatus, ClipAck, ClipHeader, decode, encode
from services.fleet.monitor import FleetMonitor
from services.ingest.bridge import ClipBridge

pytestmark = pytest.mark.timeout(60)


def _link(router) -> ZenohLink:
    link = ZenohLink.connect([router.endpoint])
    assert link.wait_connected(20)
    return link


def _bridge(link, cloud, *, max_bytes: int = 4 << 20, workers: int = 2) -> ClipBridge:
    return ClipBridge(
        link,
        registry=cloud.registry,
        store=cloud.store,
        max_bytes=max_bytes,
        enqueue=cloud.recorder,
        workers=workers,
    )


class Bus:
    """A bus-side link: puts clips, collects its acks."""

    def __init__(self, router, bus_id: str = "bus-07") -> None:
        self.bus_id, self.link = bus_id, _link(router)
        self.acks: list[ClipAck] = []
        self._lock = threading.Lock()
        self.link.subscribe(acks_of(bus_id), self._on_ack)

    def _on_ack(self, sample) -> None:
        with self._lock:
            self.acks.append(decode(ClipAck, sample.payload))

    def send(self, clip_id: str, data: bytes, **header) -> None:
        h = ClipHeader(bus_id=self.bus_id, clip_id=clip_id, sha256=sha(data), length=len(data))
        h = h.model_copy(update=header)
        self.link.put(
            clip_key(self.bus_id, clip_id),
            data,
            attachment=encode(h),
            encoding=CLIP_ENCODING,
            block=True,
        )

    def wait_acks(self, n: int) -> list[ClipAck]:
        assert wait_for(lambda: len(self.acks) >= n), f"{len(self.acks)} of {n} acks"
        return list(self.acks)


@pytest.fixture
def wired(router, cloud):
    """A bridge on its own client session and one bus (bus-07), closed after the test."""
    cloud_link = _link(router)
    bridge = _bridge(cloud_link, cloud)
    bus = Bus(router)
    yield bridge, bus
    bus.link.close()
    bridge.close()
    cloud_link.close()


def test_a_clip_is_stored_acked_and_a_resend_is_a_duplicate(wired, cloud, clip_files) -> None:
    bridge, bus = wired
    (path,) = clip_files("bus-07", 1)
    data = path.read_bytes()
    bus.send("bus-07-c00000", data)
    assert [(a.status, a.sha256) for a in bus.wait_acks(1)] == [("stored", sha(data))]
    bus.send("bus-07-c00000", data, attempt=2)
    acks = bus.wait_acks(2)
    assert [a.status for a in acks] == ["stored", "duplicate"] and acks[1].sha256 == sha(data)
    assert cloud.rows() == ["bus-07-c00000"]
    assert cloud.objects() == [sha(data)]
    assert cloud.recorder.clip_ids == ["bus-07-c00000"]  # enqueued once
    assert cloud.registry.get_clip("bus-07-c00000").enqueued_at is not None
    assert bridge.counters["stored"] == 1 and bridge.counters["duplicate"] == 1


def test_bad_clips_are_nacked_with_a_reason_and_leave_nothing(wired, cloud, clip_files) -> None:
    _, bus = wired
    (path,) = clip_files("bus-07", 1)
    data = path.read_bytes()
    corrupt = bytearray(data)
    corrupt[len(data) // 2 : len(data) // 2 + 64] = b"\xff" * 64  # hashed as sent: intact
    bus.send("bus-07-c00000", bytes(corrupt))
    bus.send("bus-07-c00000", data[: len(data) // 2], length=len(data), sha256=sha(data))
    bus.send("bus-07-c00001", data)  # the file says bus-07-c00000
    bus.send("bus-07-c00002", b"not an mcap file")
    acks = {(a.clip_id, a.reason[:20]): a for a in bus.wait_acks(4)}
    got = sorted((a.clip_id, a.status, a.retry, a.reason) for a in acks.values())
    assert [g[:3] for g in got] == [
        ("bus-07-c00000", "rejected", False),  # corrupt MCAP
        ("bus-07-c00000", "rejected", True),  # truncated on the way: resend
        ("bus-07-c00001", "rejected", False),
        ("bus-07-c00002", "rejected", False),
    ]
    reasons = " | ".join(g[3] for g in got)
    assert "invalid_clip: invalid clip (" in reasons
    assert f"payload has {len(data) // 2} bytes, header says {len(data)}" in reasons
    assert "the file is clip 'bus-07-c00000', sent as 'bus-07-c00001'" in reasons
    assert cloud.rows() == [] and cloud.objects() == [] and cloud.recorder.clip_ids == []
    assert not list(cloud.store.root.rglob("tmp/*"))  # no staging file left behind


def test_oversized_and_malformed_headers_are_nacked(router, cloud, clip_files) -> None:
    (path,) = clip_files("bus-07", 1)
    data = path.read_bytes()
    with _link(router) as cloud_link:
        bridge = _bridge(cloud_link, cloud, max_bytes=len(data) - 1)
        bus = Bus(router)
        try:
            bus.send("bus-07-c00000", data)
            bus.link.put(
                clip_key("bus-07", "bus-07-c00001"),
                data,
                attachment=b'{"protocol": 7}',
                encoding=CLIP_ENCODING,
                block=True,
            )
            acks = sorted(bus.wait_acks(2), key=lambda a: a.clip_id)
        finally:
            bus.link.close()
            bridge.close()
    assert [(a.status, a.retry) for a in acks] == [("rejected", False)] * 2
    assert acks[0].reason.startswith(f"too_large: clip of {len(data)} bytes over the limit")
    assert acks[1].reason.startswith("malformed clip header: ClipHeader: ")
    # the refusal echoes the header's sha256 (the bus drops the clip); the unreadable header
    # gets none (the bus logs it and keeps the clip: docs/PROTOCOL.md, "Acks")
    assert (acks[0].sha256, acks[1].sha256) == (sha(data), None)
    assert bridge.counters["malformed"] == 1 and bridge.counters["rejected"] == 1
    assert cloud.rows() == [] and cloud.objects() == []


def test_unknown_buses_get_no_ack_and_disabled_ones_a_refusal(router, cloud, clip_files) -> None:
    data = {b: clip_files(b, 1)[0].read_bytes() for b in ("bus-09", "bus-99")}
    with _link(router) as cloud_link:
        bridge = _bridge(cloud_link, cloud)
        disabled, unknown = Bus(router, "bus-09"), Bus(router, "bus-99")
        try:
            unknown.send("bus-99-c00000", data["bus-99"])
            disabled.send("bus-09-c00000", data["bus-09"])
            (ack,) = disabled.wait_acks(1)
            assert wait_for(lambda: bridge.counters["unknown_bus"] == 1)
        finally:
            disabled.link.close()
            unknown.link.close()
            bridge.close()
    assert (ack.status, ack.retry, ack.reason) == ("rejected", False, "bus 'bus-09' is disabled")
    assert unknown.acks == []
    assert cloud.rows() == [] and cloud.objects() == []


def test_a_bridge_restart_under_a_sending_bus_loses_and_doubles_nothing(
    router, cloud, clip_files, tmp_path
) -> None:
    """The edge agent's own spool and forwarder send 10 clips; the bridge goes away after
    the first acks and a new one comes up (on a new session): every clip ends up stored
    once, the spool empties, nothing is enqueued twice."""
    from edge_agent.sender import Backoff, Forwarder
    from edge_agent.spool import Spool

    paths = clip_files("bus-07", 10)
    spool = Spool(tmp_path / "spool", 64 << 20)
    for p in paths:
        data = p.read_bytes()
        spool.put(p.stem, data, sha(data))
    bus_link = _link(router)
    forwarder = Forwarder(bus_link, spool, "bus-07", backoff=Backoff(0.3, 1.0), max_in_flight=4)
    stop = threading.Event()

    def pump() -> None:
        while not stop.is_set():
            forwarder.pump()
            forwarder.wake.wait(0.05)
            forwarder.wake.clear()

    first_link = _link(router)
    first = _bridge(first_link, cloud, workers=1)
    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    try:
        assert wait_for(lambda: first.counters["stored"] >= 2)
        first.close()  # mid-stream: clips in flight get no ack
        first_link.close()
        stored_by_first = len(cloud.rows())
        with _link(router) as second_link:
            second = _bridge(second_link, cloud)
            try:
                assert wait_for(lambda: spool.depth == 0, timeout_s=40), spool.depth
            finally:
                second.close()
    finally:
        stop.set()
        pumper.join(5)
        forwarder.close()
        bus_link.close()
        spool.close()
    ids = [p.stem for p in paths]
    assert stored_by_first < len(ids)  # the restart really happened mid-stream
    assert cloud.rows() == sorted(ids)
    assert len(cloud.objects()) == len(ids)
    assert sorted(cloud.recorder.clip_ids) == sorted(ids)  # each enqueued exactly once
    assert forwarder.counters["acked"] == len(ids) and forwarder.counters["rejected"] == 0


def test_the_fleet_monitor_sees_tokens_and_records_statuses(router, cloud) -> None:
    def status(km: float, takeovers: int, version: str) -> BusStatus:
        return BusStatus(
            bus_id="bus-07", route="corridor-main", time_ns=int(km * 1e9) + 1, uptime_s=km,
            policy_version="p", model="planner", model_version=version, release_counter=0,
            km=km, takeovers=takeovers, events=takeovers, spool_depth=0, spool_bytes=0,
            clips_acked=0, clips_dropped=0, malformed=0,
        )  # fmt: skip

    for digest in ("a", "b"):  # planner versions 1 and 2: the monitor takes known ones only
        cloud.registry.register_model_version(
            model_name="planner", artifact_sha256=digest * 64, config={}, metrics={}
        )
    with _link(router) as cloud_link, _link(router) as bus_link:
        monitor = FleetMonitor(cloud_link, cloud.registry)
        try:
            bus_link.token(alive_key("bus-07"))
            assert wait_for(lambda: monitor.online() == {"bus-07"})
            # until the monitor's subscription has reached the router (a put before that is
            # dropped): an unregistered bus's status, which changes nothing
            probe = status(1.0, 0, "1").model_copy(update={"bus_id": "bus-66"})
            assert wait_for(
                lambda: (
                    bus_link.put(status_key("bus-66"), encode(probe), block=True)
                    or monitor.counters["unregistered"] > 0
                )
            )
            for s in (status(2.0, 1, "1"), status(5.0, 2, "2"), status(9.0, 2, "2")):
                bus_link.put(status_key("bus-07"), encode(s), block=True)
            assert wait_for(lambda: monitor.counters["status"] == 3)
            bus_link.put(status_key("bus-07"), b"{garbage", block=True)
            assert wait_for(lambda: monitor.counters["malformed"] == 1)
        finally:
            monitor.close()
        bus_link.close()
        assert wait_for(lambda: monitor.online() == set())
    latest, tallies, history = monitor.snapshot()
    assert {t.version: (t.km, t.takeovers) for t in tallies} == {
        "planner@1": (2.0, 1),
        "planner@2": (7.0, 1),
    }
    assert latest["bus-07"].km == 9.0 and history
    assert cloud.registry.get_bus("bus-07").running_version == "planner@2"


def test_forged_figures_never_reach_the_registry_or_the_tallies(router, cloud) -> None:
    """Over real Zenoh: a status naming a version the registry does not know (planner@999),
    one from an unregistered bus, and ``km: Infinity`` / a negative count are refused, counted
    and logged; the registry keeps what the bus really runs and the tallies stay empty."""
    cloud.registry.register_model_version(
        model_name="planner", artifact_sha256="a" * 64, config={}, metrics={}
    )
    cloud.registry.record_bus_report("bus-07", running_version="planner@1")
    good = BusStatus(
        bus_id="bus-07", route="corridor-main", time_ns=1, uptime_s=1.0, policy_version="p",
        model="planner", model_version="1", release_counter=1, km=3.0, takeovers=1, events=1,
        spool_depth=0, spool_bytes=0, clips_acked=0, clips_dropped=0, malformed=0,
    )  # fmt: skip
    forged_version = good.model_copy(update={"model_version": "999", "km": 100_000.0})
    stranger = good.model_copy(update={"bus_id": "bus-66"})
    raw = encode(good).replace(b'"km":3.0', b'"km":Infinity')
    negative = encode(good).replace(b'"takeovers":1', b'"takeovers":-4')
    assert raw != encode(good) and negative != encode(good)
    with _link(router) as cloud_link, _link(router) as bus_link:
        monitor = FleetMonitor(cloud_link, cloud.registry)
        try:

            def put(key: str, payload: bytes) -> None:
                bus_link.put(key, payload, block=True)

            # until the monitor's subscription has reached the router (a put before that is
            # dropped): the stranger's status again and again, as it changes nothing
            assert wait_for(
                lambda: (
                    put(status_key("bus-66"), encode(stranger))
                    or monitor.counters["unregistered"] > 0
                )
            )
            for payload in (encode(forged_version), raw, negative):
                put(status_key("bus-07"), payload)
            assert wait_for(
                lambda: (
                    (monitor.counters["unknown_version"], monitor.counters["malformed"]) == (1, 2)
                )
            )
        finally:
            monitor.close()
    counters = dict(monitor.counters)
    assert counters.pop("unregistered") >= 1
    assert counters == {"unknown_version": 1, "malformed": 2}
    latest, tallies, _ = monitor.snapshot()
    assert latest == {} and tallies == []
    assert cloud.registry.get_bus("bus-07").running_version == "planner@1"
    assert "bus-66" not in {b.id for b in cloud.registry.list_buses()}


def test_tallies_survive_a_bus_restart_and_ignore_reordered_statuses(cloud) -> None:
    from dtccl.protocol.link import MemoryHub

    monitor = FleetMonitor(MemoryHub().link())
    base = dict(
        bus_id="bus-08", route="r", uptime_s=1.0, policy_version="p", model="planner",
        model_version="1", release_counter=0, spool_depth=0, spool_bytes=0,
        clips_acked=0, clips_dropped=0, malformed=0,
    )  # fmt: skip
    # (time, km, takeovers, events): 3 takeovers of which 2 events before the restart at t=4
    # (counters back down), then 1 takeover and 1 event; t=2 arrives late and is ignored.
    for t, km, k, e in ((1, 4.0, 1, 1), (3, 6.0, 3, 2), (2, 5.0, 2, 1), (4, 1.0, 0, 0),
                        (5, 3.0, 1, 1)):  # fmt: skip
        monitor.observe(BusStatus(**base, time_ns=t, km=km, takeovers=k, events=e))
    (tally,) = monitor.snapshot()[1]
    assert (tally.km, tally.takeovers, tally.events, tally.buses) == (9.0, 4, 3, 1)
    # Disengagements per 100 km are the paper's events, not every takeover.
    assert tally.per_100km == pytest.approx(100 * 3 / 9)


def test_the_bridge_process_serves_and_exits_on_sigterm(router, tmp_path, clip_files) -> None:
    """``python -m services.ingest.bridge`` stores a clip and exits at once on SIGTERM (a
    subscriber left declared on an open session would hang it: shared/ANCHORS.md §5)."""
    import os
    import signal
    import subprocess
    import sys

    from services.registry import Registry, upgrade_database

    url = f"sqlite:///{tmp_path / 'registry.db'}"
    upgrade_database(url)
    registry = Registry(url)
    registry.register_bus("bus-07")
    env = {**os.environ, "DTCCL_DATA_DIR": str(tmp_path), "DTCCL_DATABASE_URL": url,
           "DTCCL_ZENOH_CONNECT": router.endpoint, "OMP_NUM_THREADS": "1"}  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.ingest.bridge"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    bus = Bus(router)
    try:
        data = clip_files("bus-07", 1)[0].read_bytes()

        def acked() -> bool:
            if not bus.acks:
                bus.send("bus-07-c00000", data)  # until the bridge's subscription is up
            return wait_for(lambda: bool(bus.acks), timeout_s=1.0)

        assert wait_for(acked, timeout_s=40), "the bridge process never acked"
        # (under load two sends may both arrive: whichever is acked first, one is stored)
        assert {a.status for a in bus.acks} <= {"stored", "duplicate"}
        assert registry.get_clip("bus-07-c00000").sha256 == sha(data)
    finally:
        bus.link.close()
        proc.send_signal(signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            pytest.fail(f"the bridge did not exit on SIGTERM:\n{out.decode()[-2000:]}")
        registry.dispose()
    assert proc.returncode == 0, out.decode()[-2000:]


def test_rest_and_zenoh_share_one_intake(wired, cloud, clip_files, tmp_path) -> None:
    """A clip POSTed over REST and then sent over Zenoh is a duplicate, and the other way
    round: one row, one object, one enqueue each."""
    from fastapi.testclient import TestClient

    from services.ingest.app import create_app
    from services.ingest.config import IngestSettings

    _, bus = wired
    a, b = (p.read_bytes() for p in clip_files("bus-07", 10)[:2])  # shared with the restart test
    settings = IngestSettings(data_dir=tmp_path, migrate_on_start=False)
    app = create_app(settings, registry=cloud.registry, store=cloud.store, enqueue=cloud.recorder)
    headers = {"X-Bus-Id": "bus-07", "Authorization": f"Bearer {cloud.tokens['bus-07']}",
               "Content-Type": "application/octet-stream"}  # fmt: skip
    with TestClient(app) as client:
        assert client.post("/clips", content=a, headers=headers).status_code == 201
        bus.send("bus-07-c00000", a)
        assert [x.status for x in bus.wait_acks(1)] == ["duplicate"]
        bus.send("bus-07-c00001", b)
        assert [x.status for x in bus.wait_acks(2)][1] == "stored"
        r = client.post("/clips", content=b, headers=headers)
        assert (r.status_code, r.json()["status"]) == (200, "duplicate")
    assert cloud.rows() == ["bus-07-c00000", "bus-07-c00001"]
    assert len(cloud.objects()) == 2 and sorted(cloud.recorder.clip_ids) == cloud.rows()
