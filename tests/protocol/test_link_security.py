"""The attacks of issue 18 on the fleet link, on real Zenoh sessions over mutual TLS with the
generated access control (an in-process router on 127.0.0.1, ``secure_router``).

Each attack runs beside the legitimate traffic it would hide in; a legitimate put from the
attacker's own session after its forged ones is the barrier: Zenoh delivers one session's
puts in order, so once that one has arrived a forged one that passed would have too."""

from __future__ import annotations

import json

import pytest
from link_testing import VEHICLE_CLASS, make_release, sha, wait_for

from dtccl.protocol.keys import (
    ALL_CLIPS,
    ack_key,
    acks_of,
    alive_key,
    announce_key,
    artifact_key,
    clip_key,
    latest_key,
    status_key,
)
from dtccl.protocol.link import ZenohLink, client_config, open_session
from dtccl.protocol.messages import (
    ARTIFACT_ENCODING,
    CLIP_ENCODING,
    BusStatus,
    ClipAck,
    ClipHeader,
    ModelAnnouncement,
    decode,
    encode,
)
from dtccl.protocol.publisher import ModelPublisher, announcement_for
from dtccl.protocol.receiver import ClipReceiver, MemoryClipStore
from edge_agent.sender import Backoff, Forwarder
from edge_agent.spool import Spool

pytestmark = pytest.mark.timeout(90)


def _put_clip(link, bus_id: str, clip_id: str, data: bytes) -> None:
    header = ClipHeader(bus_id=bus_id, clip_id=clip_id, sha256=sha(data), length=len(data))
    link.put(
        clip_key(bus_id, clip_id), data, attachment=encode(header), encoding=CLIP_ENCODING,
        block=True,
    )  # fmt: skip


def _status(bus_id: str, km: float) -> BusStatus:
    return BusStatus(
        bus_id=bus_id, route="corridor-main", time_ns=1, uptime_s=1.0, policy_version="p",
        model="planner", model_version="0", release_counter=0, km=km, takeovers=0, events=0,
        spool_depth=0, spool_bytes=0, clips_acked=0, clips_dropped=0, malformed=0,
    )  # fmt: skip


def test_only_fleet_identities_get_a_link(pki, secure_router) -> None:
    """No plain TCP listener; a certificate of another CA, or none, gets no TLS link."""
    plain = ZenohLink.connect([f"tcp/127.0.0.1:{secure_router.port}"])
    other_ca = ZenohLink.connect([secure_router.endpoint], tls=pki.identity("stranger"))
    try:
        assert not plain.wait_connected(3)
        assert not other_ca.wait_connected(0.5)
    finally:
        plain.close()
        other_ca.close()
    no_cert = client_config([secure_router.endpoint], timeout_ms=1500)
    no_cert["transport"] = {
        "link": {"tls": {"root_ca_certificate": str(pki.identity("bus-07").ca)}}
    }  # trusts the router, shows no certificate
    with pytest.raises(Exception, match="Unable to connect"):
        open_session(no_cert).close()
    with pki.link(secure_router, "bus-07"):
        pass  # an enrolled bus does


def test_a_bus_acts_only_as_itself_and_only_ingest_receives_clips(
    pki, secure_router, tmp_path, caplog
) -> None:
    from services.fleet.monitor import FleetMonitor

    r = secure_router
    ingest, gate = pki.link(r, "ingest"), pki.link(r, "gate")
    bus7, bus8 = pki.link(r, "bus-07"), pki.link(r, "bus-08")
    store = MemoryClipStore()
    receiver = ClipReceiver(ingest, store)
    monitor = FleetMonitor(ingest)
    dashboard = FleetMonitor(gate)  # the gate's dashboard watches the fleet too
    spied: dict[str, list[str]] = {"bus-08": [], "gate": []}
    for name, spy in (("bus-08", bus8), ("gate", gate)):  # both try to read bus-07's traffic
        for key in (ALL_CLIPS, acks_of("bus-07")):
            spy.subscribe(key, lambda s, name=name: spied[name].append(s.key))
    spool = Spool(tmp_path / "spool", 1 << 20)
    clips = {f"bus-07-c{i}": f"clip {i} ".encode() * 50 for i in range(3)}
    for clip_id, data in clips.items():
        spool.put(clip_id, data, sha(data))
    forwarder = Forwarder(bus7, spool, "bus-07", backoff=Backoff(0.3, 1.0))
    try:
        assert wait_for(lambda: forwarder.pump() >= 0 and spool.depth == 0, 30)
        # the attacker (bus-08, enrolled) forges as bus-07: a clip, an ack for a clip bus-07
        # holds (even knowing its sha256), a status, a liveliness token
        held = b"held back " * 20
        spool.put("bus-07-held", held, sha(held))
        _put_clip(bus8, "bus-07", "bus-07-forged", b"poison " * 30)
        forged_ack = ClipAck(
            bus_id="bus-07", clip_id="bus-07-held", status="stored", sha256=sha(held)
        )
        bus8.put(ack_key("bus-07", "bus-07-held"), encode(forged_ack), block=True)
        bus8.put(status_key("bus-07"), encode(_status("bus-07", 100_000.0)), block=True)
        bus8.token(alive_key("bus-07"))
        bus8.token(alive_key("bus-08"))
        # the barrier: bus-08's own clip and status arrive
        _put_clip(bus8, "bus-08", "bus-08-own", b"own " * 30)
        bus8.put(status_key("bus-08"), encode(_status("bus-08", 2.0)), block=True)
        assert wait_for(lambda: ("bus-08", "bus-08-own") in store.clips)
        assert wait_for(lambda: "bus-08" in monitor.latest)
        assert wait_for(lambda: monitor.online() == {"bus-08"})  # no ghost bus-07
        assert wait_for(lambda: "bus-08" in dashboard.latest)
        assert dashboard.online() == {"bus-08"}
    finally:
        dashboard.close()
        monitor.close()
        receiver.close()
        forwarder.close()
    assert sorted(store.clips) == sorted(
        [("bus-07", c) for c in clips] + [("bus-08", "bus-08-own")]
    )
    assert store.clips[("bus-07", "bus-07-c0")][1] == clips["bus-07-c0"]
    assert forwarder.counters["acked"] == 3 and spool.get("bus-07-held") is not None
    assert forwarder.counters["unverified_ack"] == 0  # the forged ack never reached it
    assert set(monitor.latest) == set(dashboard.latest) == {"bus-08"}  # none forged for bus-07
    # the spies saw nothing of bus-07's: the gate nothing at all, bus-08 only its own puts
    # (a session delivers its puts to its own subscribers locally, before any router)
    assert spied["gate"] == []
    own = {clip_key("bus-07", "bus-07-forged"), ack_key("bus-07", "bus-07-held")}
    assert set(spied["bus-08"]) == own | {clip_key("bus-08", "bus-08-own")}
    for link in (bus8, bus7, gate, ingest):
        link.close()
    spool.close()


def test_a_forged_ack_past_the_router_loses_no_clip(pki, secure_router, tmp_path) -> None:
    """Defence in depth: an ack put from inside the cloud (the router's own session, which
    its access control does not filter) without the clip's sha256, or with another, makes
    the bus delete nothing; the genuine acks later do. 0 clips lost."""
    r = secure_router
    insider = r.link()
    bus7 = pki.link(r, "bus-07")
    spool = Spool(tmp_path / "spool", 1 << 20)
    clips = {f"bus-07-c{i}": f"clip {i} ".encode() * 50 for i in range(3)}
    for clip_id, data in clips.items():
        spool.put(clip_id, data, sha(data))
    forwarder = Forwarder(bus7, spool, "bus-07", backoff=Backoff(0.5, 1.0))
    assert forwarder.pump() == 3  # no ingest yet: sent into the void
    forged = [
        ClipAck(bus_id="bus-07", clip_id=c, status=status, sha256=digest, reason="forged")
        for c in clips
        for status in ("stored", "duplicate", "rejected")
        for digest in (None, "0" * 64)
    ]

    def put(ack: ClipAck) -> None:
        insider.put(ack_key("bus-07", ack.clip_id), encode(ack), block=True)

    # until the bus's ack subscription has reached the router: the first forged ack again
    assert wait_for(lambda: put(forged[0]) or forwarder.counters["unverified_ack"] > 0)
    before = forwarder.counters["unverified_ack"]
    for ack in forged:
        put(ack)
    # (>=: a probe still on its way when ``before`` was read counts too)
    assert wait_for(lambda: forwarder.counters["unverified_ack"] >= before + len(forged))
    assert spool.depth == 3 and forwarder.counters["acked"] == 0
    store = MemoryClipStore()
    ingest = pki.link(r, "ingest")
    receiver = ClipReceiver(ingest, store)
    try:
        assert wait_for(lambda: forwarder.pump() >= 0 and spool.depth == 0, 30)
    finally:
        receiver.close()
        forwarder.close()
    assert {c: d for (_, c), (_, d) in store.clips.items()} == clips  # every clip arrived
    assert forwarder.counters["acked"] == 3
    for link in (ingest, bus7):
        link.close()
    spool.close()


def test_models_come_only_from_the_cloud_and_only_to_their_class(pki, secure_router) -> None:
    """A bus cannot announce or serve a model (a rogue artifact queryable never answers);
    a bus of another class, or any other identity, cannot fetch this class's models."""
    r = secure_router
    gate = pki.link(r, "gate")
    bus7, bus8, bus9 = (pki.link(r, b) for b in ("bus-07", "bus-08", "bus-09"))
    publisher = ModelPublisher(gate, VEHICLE_CLASS)
    signed, data = make_release("1.1", 5)
    key = artifact_key(VEHICLE_CLASS, signed.manifest.model, "1.1", 0)
    assert len(signed.manifest.chunks) >= 2  # the artifact travels in pieces
    heard: list[ModelAnnouncement] = []
    bus7.subscribe(
        announce_key(VEHICLE_CLASS), lambda s: heard.append(decode(ModelAnnouncement, s.payload))
    )
    rogue_served: list[str] = []

    def rogue(k: str):
        rogue_served.append(k)
        return b"junk" * 100, ARTIFACT_ENCODING

    bus8.serve(key, rogue)
    bus8.serve(latest_key(VEHICLE_CLASS), rogue)
    fake = announcement_for(make_release("9.9", 99)[0])
    try:
        bus8.put(announce_key(VEHICLE_CLASS), encode(fake), block=True)
        publisher.publish(signed, data)  # the genuine one, after the forged one
        assert wait_for(lambda: len(heard) >= 1)
        assert [a.release.manifest.version for a in heard] == ["1.1"]

        def fetched() -> list[bytes]:
            return [s.payload for s in bus7.query(key, timeout_s=2.0)]

        assert wait_for(lambda: fetched() != [], 20)
        for _ in range(3):  # the rogue queryable never wins a race: it is never asked
            assert fetched() == [data[: signed.manifest.chunk_bytes]]
        latest = [
            decode(ModelAnnouncement, s.payload) for s in bus7.query(latest_key(VEHICLE_CLASS))
        ]
        assert [a.release.manifest.version for a in latest] == ["1.1"]
        assert bus9.query(key, timeout_s=1.0) == []  # another class
        assert bus9.query(latest_key(VEHICLE_CLASS), timeout_s=1.0) == []
        assert pki.link(r, "ingest").query(key, timeout_s=1.0) == []
        assert rogue_served == []
    finally:
        publisher.close()
        for link in (bus9, bus8, bus7, gate):
            link.close()
    # Where the artifact is follows from the signed manifest: the announcement names no key.
    assert set(json.loads(encode(heard[0]))) == {"protocol", "release", "timestamp"}
