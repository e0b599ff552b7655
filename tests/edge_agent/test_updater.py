"""Model updates: verify, fetch, stage, swap at a safe point, roll back; every attack refused
(over real Zenoh sessions on loopback) and reported with its reason."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from link_testing import (
    BASE_POLICY,
    MODEL,
    VEHICLE_CLASS,
    make_release,
    signing_key,
    trusted,
    wait_for,
)

from dtccl.protocol.keys import ALL_UPDATES, announce_key, artifact_key, artifacts_of, latest_key
from dtccl.protocol.link import BUS_MAX_MESSAGE_BYTES, MemoryHub, ZenohLink
from dtccl.protocol.messages import ARTIFACT_ENCODING, UpdateReport, decode
from dtccl.protocol.publisher import ModelPublisher
from dtccl.protocol.router import InProcessRouter
from dtccl.protocol.timestamp import sign_timestamp
from edge_agent.models import ModelStore
from edge_agent.updater import Updater


def _updater(link, root: Path, **kw) -> Updater:
    store = ModelStore(root, MODEL, BASE_POLICY)
    args = {
        "bus_id": "bus-001",
        "vehicle_class": VEHICLE_CLASS,
        "trusted_keys": trusted(0),
        "max_bytes": 64 << 20,
        "fetch_timeout_s": 5.0,
    }
    return Updater(link, store, **(args | kw))


def _loads(path: Path) -> str:
    """A stand-in policy loader: the artifact must have unpacked to the base policy's files."""
    assert (path / "model.safetensors").read_bytes() == (
        BASE_POLICY / "model.safetensors"
    ).read_bytes()
    return f"policy at {path.name}"


def _fails(_path: Path) -> str:
    raise ValueError("planner 'learned' returned non-finite trajectory values")


def test_install_swap_persist_and_refuse_a_replay_after_restart(tmp_path) -> None:
    hub = MemoryHub()
    reports: list[UpdateReport] = []
    hub.link().subscribe(ALL_UPDATES, lambda s: reports.append(decode(UpdateReport, s.payload)))
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS)
    u = _updater(hub.link(), tmp_path)
    pub.publish(*make_release("1.1", 11))
    u.process()
    assert u.staged is not None and u.store.state.current.release.version == "0"
    assert u.swap(_loads) == "policy at base-policy-1.1"  # the safe point
    s = u.store.state
    assert (s.current.release.version, s.current.release.release_counter) == ("1.1", 11)
    assert s.previous.path == str(BASE_POLICY)  # kept for rollback
    assert [(r.outcome, r.version) for r in reports] == [("installed", "1.1")]
    assert u.swap(_loads) is None  # nothing staged

    # a restart: the installed release is on disk; replays are refused
    u.close()
    u2 = _updater(hub.link(), tmp_path)
    assert u2.store.state.current.release.version == "1.1"
    pub.publish(*make_release("1.1", 11))  # the running release again: nothing to do
    pub.publish(*make_release("1.0", 12))  # older
    u2.process()
    assert [(r.outcome, r.reason) for r in reports[1:]] == [("rejected", "version_not_newer")]


def test_a_model_that_fails_its_smoke_check_is_rolled_back(tmp_path) -> None:
    hub = MemoryHub()
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS)
    u = _updater(hub.link(), tmp_path)
    pub.publish(*make_release("1.1", 11))
    u.process()
    u.swap(_loads)
    pub.publish(*make_release("1.2", 12))
    u.process()
    assert u.swap(_fails) is None  # the old policy drives on
    s = u.store.state
    assert s.current.release.version == "1.1" and s.failed_counters == (12,)
    assert not (tmp_path / "releases" / "base-policy-1.2").exists()
    assert (tmp_path / "releases" / "base-policy-1.1").is_dir()
    r = u.reports[-1]
    assert (r.outcome, r.reason, r.version) == ("rolled_back", "smoke_failed", "1.2")
    assert "non-finite" in r.detail
    pub.publish(*make_release("1.2", 12))  # announced again: not retried
    u2 = _updater(hub.link(), tmp_path)  # not even after a restart
    u2.process()
    assert u2.staged is None and u2.reports[-1].reason == "smoke_failed"


def test_missing_artifact_and_malformed_announcements(tmp_path) -> None:
    hub = MemoryHub()
    cloud = hub.link()
    u = _updater(hub.link(), tmp_path, fetch_timeout_s=0.2)
    cloud.put(announce_key(VEHICLE_CLASS), b"{not json")
    cloud.put(announce_key(VEHICLE_CLASS), b'{"protocol": 1, "release": {}}')
    assert u.counters["malformed"] == 2
    pub = ModelPublisher(cloud, VEHICLE_CLASS)
    signed, data = make_release("1.1", 11)
    pub.publish(signed, data, announce=False)
    pub.artifacts.clear()  # announced, but the artifact is not there (yet)
    pub.announce(pub.latest)
    u.process()
    assert u.reports[-1].reason == "fetch_failed" and u.staged is None
    pub.publish(signed, data)  # there now: the next announcement gets it
    u.process()
    assert u.staged is not None


def test_an_unanswered_latest_query_is_asked_again_soon_then_once_a_minute(tmp_path) -> None:
    """A bus that starts while its gate starts too (nobody answers "latest" yet) asks again
    after 2 s, 4 s, 8 s ... and, once answered, every 60 s. Seen in CI as a flaky test: the
    restarted gate's queryable had not reached the router when the bus first asked."""
    hub = MemoryHub()
    asked: list[float] = []
    t = [0.0]
    hub.link().serve(latest_key(VEHICLE_CLASS), lambda _k: asked.append(t[0]))  # no reply
    u = _updater(hub.link(), tmp_path, clock=lambda: t[0])
    for now in (0.0, 1.0, 2.0, 5.0, 6.0):
        t[0] = now
        u.process()
    assert asked == [0.0, 2.0, 6.0]
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS)
    pub.publish(*make_release("1.1", 11), announce=False)  # served, never announced here
    t[0] = 13.9
    u.process()
    assert u.staged is None
    t[0] = 14.0
    u.process()
    assert u.staged is not None and u.staged.manifest.version == "1.1"
    for now in (14.0 + 59.9, 14.0 + 60.0):
        t[0] = now
        u.process()
    assert asked == [0.0, 2.0, 6.0, 14.0, 74.0]


def _junk(size: int):
    """A queryable on every artifact piece that answers ``size`` bytes of junk."""
    served: list[str] = []

    def handler(key: str):
        served.append(key)
        return b"\x5a" * size, ARTIFACT_ENCODING

    return handler, served


def test_a_junk_replier_racing_the_publisher_does_not_block_the_release(tmp_path) -> None:
    """Two replies per piece, the junk one first: the bus drops it and takes the genuine one
    (before, the first reply decided and the release was refused for good)."""
    hub = MemoryHub()
    junk, served = _junk(1000)
    hub.link().serve(artifacts_of(VEHICLE_CLASS), junk)  # registered first: answers first
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS)
    u = _updater(hub.link(), tmp_path)
    signed, _ = make_release("1.1", 11)
    pub.publish(*make_release("1.1", 11))
    u.process()
    assert u.staged is not None and u.staged.manifest == signed.manifest
    assert len(served) == len(signed.manifest.chunks) == u.counters["bad_replies"] >= 2
    assert u.reports == []
    assert u.swap(_loads) == "policy at base-policy-1.1"


def test_a_release_whose_replies_were_all_bad_is_fetched_once_a_good_replier_answers(
    tmp_path,
) -> None:
    """Only junk answers at first: the bus reports ``wrong_length``, keeps the release open
    and asks again after 2 s, 4 s ...; once the genuine publisher answers, it installs."""
    hub = MemoryHub()
    t = [0.0]
    junk, served = _junk(7)
    rogue = hub.link().serve(artifacts_of(VEHICLE_CLASS), junk)
    cloud = hub.link()
    u = _updater(hub.link(), tmp_path, clock=lambda: t[0])
    signed, data = make_release("1.1", 11)
    pub = ModelPublisher(cloud, VEHICLE_CLASS)
    pub.publish(signed, data, announce=False)
    pub.artifacts.clear()  # the "latest" it serves names the release; only junk serves pieces
    u.process()
    assert [(r.outcome, r.reason) for r in u.reports] == [("rejected", "wrong_length")]
    assert "chunk 0 has 7 bytes" in u.reports[0].detail
    for now, tries in ((1.9, 1), (2.0, 2), (5.9, 2), (6.0, 3)):  # 2 s, then 4 s later
        t[0] = now
        u.process()
        assert len(served) == tries, now
    rogue.close()
    pub.publish(signed, data, announce=False)  # the genuine pieces are served now
    t[0] = 14.0
    u.process()
    assert u.staged is not None and u.staged.manifest == signed.manifest
    assert u.swap(_loads) == "policy at base-policy-1.1"


def test_a_frozen_update_channel_shows_as_stale_in_the_bus_status(tmp_path) -> None:
    """A freeze: the genuine publisher is gone and someone answers "latest" with a recorded,
    still validly signed, announcement. The release itself still verifies (its manifest lives
    for a day) but the statement it carries lapses after its 10 minutes: the bus refuses it
    and reports its channel stale, instead of believing it is up to date."""
    hub = MemoryHub()
    now = [datetime.now(UTC).replace(microsecond=0)]
    key = signing_key(0)
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS, timestamper=lambda m: sign_timestamp(
        m, key, now=now[0], lifetime=timedelta(minutes=10)))  # fmt: skip
    recorded: list[bytes] = []
    hub.link().subscribe(announce_key(VEHICLE_CLASS), lambda s: recorded.append(s.payload))
    t = [0.0]
    u = _updater(hub.link(), tmp_path, now=lambda: now[0], clock=lambda: t[0])
    assert u.update_channel() == "unknown"
    pub.publish(*make_release("1.1", 11))
    u.process()
    assert u.update_channel() == "fresh" and u.counters["timestamps"] >= 1
    assert u.swap(_loads) is not None
    pub.close()  # the genuine publisher is cut off; a freezer replays what it recorded
    replayed = recorded[-1]
    hub.link().serve(latest_key(VEHICLE_CLASS), lambda _k: (replayed, "application/json"))
    for minutes in (5, 9):
        now[0] += timedelta(minutes=minutes - (0 if minutes == 5 else 5))
        t[0] += 60.0 * minutes
        u.process()
        assert u.update_channel() == "fresh", minutes  # the statement is still in its life
    now[0] += timedelta(minutes=1)
    t[0] += 60.0
    u.process()
    assert u.update_channel() == "stale"
    assert u.counters["timestamps_refused"] >= 1
    assert u.reports[-1].outcome == "installed"  # the release it runs is not blamed
    assert u.store.state.current.release.version == "1.1"


# --- the attacks, over real Zenoh --------------------------------------------------------------


@pytest.fixture(scope="module")
def net():
    with InProcessRouter() as r:
        cloud = ZenohLink.connect([r.endpoint])
        bus = ZenohLink.connect([r.endpoint])
        assert cloud.wait_connected(20) and bus.wait_connected(20)
        yield cloud, bus
        bus.close()
        cloud.close()


def _tampered(release):
    signed, data = release
    forged = signed.model_copy(
        update={"manifest": signed.manifest.model_copy(update={"version": "9.9"})}
    )
    return forged, data


def _flip(release):
    signed, data = release
    return signed, data[:100] + bytes([data[100] ^ 0xFF]) + data[101:]


ATTACKS = {
    "bad_signature": lambda: _tampered(make_release("2.1", 21)),
    "unknown_key": lambda: make_release("2.1", 21, key=1),
    "replayed_older_version": lambda: make_release("1.5", 21),
    "equal_version": lambda: make_release("2.0", 21),
    "counter_not_newer": lambda: make_release("2.1", 20),
    "expired": lambda: make_release(
        "2.1", 21, created=datetime.now(UTC) - timedelta(days=2), lifetime=timedelta(days=1)
    ),
    "wrong_hash": lambda: _flip(make_release("2.1", 21)),
    "wrong_length": lambda: (make_release("2.1", 21)[0], make_release("2.1", 21)[1] + b"\0"),
    "wrong_vehicle_class": lambda: make_release("2.1", 21, vehicle_class="tram-30m"),
}
REASONS = {
    "bad_signature": "bad_signature",
    "unknown_key": "unknown_key",
    "replayed_older_version": "version_not_newer",
    "equal_version": "version_not_newer",
    "counter_not_newer": "release_counter_not_newer",
    "expired": "expired",
    "wrong_hash": "wrong_hash",
    "wrong_length": "wrong_length",
    "wrong_vehicle_class": "wrong_vehicle_class",
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("attack", list(ATTACKS))
def test_each_attack_is_refused_over_zenoh(net, tmp_path, attack: str) -> None:
    cloud, bus = net
    reports: list[UpdateReport] = []
    h = cloud.subscribe(ALL_UPDATES, lambda s: reports.append(decode(UpdateReport, s.payload)))
    pub = ModelPublisher(cloud, VEHICLE_CLASS)
    u = _updater(bus, tmp_path)
    try:
        installed, _ = make_release("2.0", 20)  # the bus runs 2.0, release 20
        u.store.commit(installed.manifest, BASE_POLICY)
        pub.publish(*ATTACKS[attack]())

        def judged() -> bool:
            u.process()
            return bool(u.reports) or u.staged is not None

        assert wait_for(judged, 20.0)
        assert u.staged is None, f"{attack} was staged"
        # A bad reply (wrong hash or length) is retried later, so it may be reported again.
        mine = list(u.reports)
        assert {(r.outcome, r.reason) for r in mine} == {("rejected", REASONS[attack])}
        assert attack in ("wrong_hash", "wrong_length") or len(mine) == 1
        assert wait_for(lambda: len(reports) >= len(mine), 10.0)  # the cloud heard why
        assert reports[: len(mine)] == mine
        assert u.store.state.current.release.version == "2.0"
        assert not (tmp_path / "releases").exists() or not any((tmp_path / "releases").iterdir())
    finally:
        u.close()
        pub.close()
        h.close()


@pytest.mark.timeout(60)
def test_a_good_release_is_fetched_over_zenoh(net, tmp_path) -> None:
    cloud, bus = net
    pub = ModelPublisher(cloud, VEHICLE_CLASS)
    u = _updater(bus, tmp_path)
    try:
        pub.publish(*make_release("1.1", 11))

        def staged() -> bool:
            u.process()
            return u.staged is not None

        assert wait_for(staged, 20.0)
        assert u.swap(_loads) == "policy at base-policy-1.1"
        assert pub.served >= 1
    finally:
        u.close()
        pub.close()


@pytest.mark.timeout(60)
def test_a_huge_reply_never_reaches_a_bus_and_the_genuine_piece_installs(tmp_path) -> None:
    """A 24 MiB reply to a ~1 MB release: the bus's session takes no message above
    ``BUS_MAX_MESSAGE_BYTES`` (Zenoh drops it while reassembling), so the bus never holds it;
    the genuine replies install the release. (Before, the bus read the whole reply and only
    then refused it for its length.)"""
    with InProcessRouter() as r:
        cloud, rogue_link = ZenohLink.connect([r.endpoint]), ZenohLink.connect([r.endpoint])
        bus = ZenohLink.connect([r.endpoint], max_message_bytes=BUS_MAX_MESSAGE_BYTES)
        unbounded = ZenohLink.connect([r.endpoint])
        links = (cloud, rogue_link, bus, unbounded)
        assert all(link.wait_connected(20) for link in links)
        huge, served = _junk(24 << 20)
        rogue_link.serve(artifacts_of(VEHICLE_CLASS), huge)
        pub = ModelPublisher(cloud, VEHICLE_CLASS)
        u = _updater(bus, tmp_path)
        try:
            signed, data = make_release("1.1", 11)
            pub.publish(signed, data)
            piece = artifact_key(VEHICLE_CLASS, MODEL, "1.1", 0)
            # The rogue does answer (a session without the bound gets its 24 MiB) ...
            assert wait_for(lambda: any(len(s.payload) == 24 << 20 for s in
                                        unbounded.query(piece, timeout_s=5.0)), 20)  # fmt: skip
            # ... but the bus only ever sees the genuine piece.
            assert [len(s.payload) for s in bus.query(piece, timeout_s=5.0)] == [
                signed.manifest.chunk_bytes
            ]

            def staged() -> bool:
                u.process()
                return u.staged is not None

            assert wait_for(staged, 20.0)
            assert u.counters["bad_replies"] == 0 and served
            assert u.swap(_loads) == "policy at base-policy-1.1"
        finally:
            u.close()
            pub.close()
            for link in reversed(links):
                link.close()


def test_a_state_file_without_a_current_model_drives_the_base_policy(tmp_path) -> None:
    store = ModelStore(tmp_path, MODEL, BASE_POLICY)
    (tmp_path / "state.json").write_text('{"current": null, "previous": null, "failed": [3]}')
    reloaded = ModelStore(tmp_path, MODEL, BASE_POLICY)
    assert reloaded.state.current == store.base and reloaded.state.failed_counters == (3,)
