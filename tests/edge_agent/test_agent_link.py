"""The edge agent over real Zenoh on loopback: clips acked, nothing lost across a router
restart, a cloud outage, a bus restart or a late router; status and liveliness; a model
announced and swapped at a safe point."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from link_testing import BASE_POLICY, MODEL, VEHICLE_CLASS, make_release, public_pem, wait_for

from dtccl.protocol.keys import ALL_ALIVE, ALL_STATUS
from dtccl.protocol.link import ZenohLink
from dtccl.protocol.manifest import generate_keypair
from dtccl.protocol.messages import BusStatus, decode
from dtccl.protocol.publisher import ModelPublisher
from dtccl.protocol.receiver import ClipReceiver, FileClipStore
from dtccl.protocol.router import InProcessRouter, free_port
from edge_agent.agent import EdgeAgent
from edge_agent.settings import EdgeSettings
from edge_agent.source import LogSource

pytestmark = pytest.mark.timeout(90)


def _settings(tmp_path: Path, endpoint: str, **kw) -> EdgeSettings:
    base = {
        "bus_id": "bus-001",
        "model_name": MODEL,  # the test releases' model
        "zenoh_connect": [endpoint],
        "spool_dir": tmp_path / "spool",
        "models_dir": tmp_path / "models",
        "source": "log",
        "log_dir": tmp_path,  # replaced by the test's source
        "resend_initial_s": 0.3,
        "resend_max_s": 1.0,
        "status_period_s": 0.2,
        "fetch_timeout_s": 5.0,
    }
    return EdgeSettings(**(base | kw))


def _fake_loader(path: Path) -> str:
    return f"policy:{Path(path).name}"


def _agent(tmp_path, endpoint, recorded, **kw) -> EdgeAgent:
    settings = _settings(tmp_path, endpoint, **kw)
    link = ZenohLink.connect([endpoint])
    return EdgeAgent(settings, link, LogSource(recorded, "bus-001"), _fake_loader)


def _cloud(endpoint: str, store_dir: Path):
    link = ZenohLink.connect([endpoint])
    assert link.wait_connected(20)
    return link, ClipReceiver(link, FileClipStore(store_dir))


def _stored(store_dir: Path) -> list[str]:
    return sorted(p.stem for p in (store_dir / "bus-001").glob("*.mcap"))


def test_clips_survive_a_router_restart_mid_stream(tmp_path, recorded) -> None:
    router = InProcessRouter().start()
    store_dir = tmp_path / "cloud"
    cloud, receiver = _cloud(router.endpoint, store_dir)
    agent = _agent(tmp_path, router.endpoint, recorded)
    try:
        agent.start_link_thread()
        for _ in range(4):
            agent.drive_step()
        assert wait_for(lambda: agent.forwarder.counters["acked"] == 4, 30)
        router.stop()  # the router dies mid-stream
        for _ in range(4):
            agent.drive_step()  # spooled while nobody listens
        time.sleep(0.8)  # resends go nowhere
        assert agent.spool.depth >= 4
        router.start()  # back on the same port
        while not agent.source.done:
            agent.drive_step()
        assert wait_for(lambda: agent.spool.depth == 0, 45), agent.spool.entries()
        # every recorded event, once (the log's clips re-cut: <recorded id>-k<takeover>)
        expected = sorted(f"{p.stem}-k050" for p in recorded.glob("*.mcap"))
        assert _stored(store_dir) == expected
        assert receiver.counters["stored"] == 12
        assert agent.forwarder.counters["acked"] == 12
        assert agent.forwarder.counters["resent"] >= 1
    finally:
        agent.close()
        cloud.close()
        router.stop()


def test_a_cloud_outage_and_a_bus_restart_lose_nothing(tmp_path, recorded) -> None:
    store_dir = tmp_path / "cloud"
    with InProcessRouter() as router:
        agent = _agent(tmp_path, router.endpoint, recorded)
        agent.start_link_thread()
        for _ in range(5):
            agent.drive_step()
        time.sleep(0.5)  # no cloud: sent, never acked
        assert agent.spool.depth == 5
        agent.close()  # the bus goes down with 5 clips unacked

        again = _agent(tmp_path, router.endpoint, recorded)  # same spool dir
        assert again.spool.depth == 5
        cloud, receiver = _cloud(router.endpoint, store_dir)  # the cloud comes back
        try:
            again.start_link_thread()
            assert wait_for(lambda: again.spool.depth == 0, 45)
            assert len(_stored(store_dir)) == 5 and receiver.counters["stored"] == 5
        finally:
            again.close()
            cloud.close()


def test_a_bus_started_before_its_router_forwards_once_it_is_up(tmp_path, recorded) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    agent = _agent(tmp_path, endpoint, recorded)  # no router: it opens and spools anyway
    try:
        agent.start_link_thread()
        for _ in range(3):
            agent.drive_step()
        assert agent.spool.depth == 3 and not agent.link.connected
        with InProcessRouter(port=port) as router:
            cloud, receiver = _cloud(router.endpoint, tmp_path / "cloud")
            try:
                assert wait_for(lambda: agent.spool.depth == 0, 45)
                assert receiver.counters["stored"] == 3
            finally:
                cloud.close()
    finally:
        agent.close()


def test_status_liveliness_and_a_model_swap(tmp_path, recorded) -> None:
    keys = tmp_path / "keys"
    generate_keypair(keys, "other")  # a second pinned key, unused
    (keys / "release.pub").write_bytes(public_pem(0))  # the key the test releases are signed with
    with InProcessRouter() as router:
        cloud, _ = _cloud(router.endpoint, tmp_path / "cloud")
        statuses: list[BusStatus] = []
        cloud.subscribe(ALL_STATUS, lambda s: statuses.append(decode(BusStatus, s.payload)))
        agent = _agent(tmp_path, router.endpoint, recorded, trusted_keys=[str(keys)])
        assert len(agent.updater.trusted_keys) == 2
        try:
            agent.start_link_thread()
            assert agent.policy == f"policy:{BASE_POLICY.name}"
            assert wait_for(lambda: cloud.alive(ALL_ALIVE, timeout_s=1.0), 20)
            assert cloud.alive(ALL_ALIVE) == ["dtccl/fleet/bus-001/alive"]
            agent.drive_step()
            assert wait_for(lambda: any(s.clips_acked == 1 for s in statuses), 20)
            s = statuses[-1]
            assert (s.bus_id, s.model_version, s.spool_depth, s.events) == ("bus-001", "0", 0, 1)

            publisher = ModelPublisher(cloud, VEHICLE_CLASS)
            publisher.publish(*make_release("1.1", 11))
            assert wait_for(lambda: agent.updater.staged is not None, 20)
            assert agent.policy == f"policy:{BASE_POLICY.name}"  # not before the safe point
            agent.drive_step()  # the safe point comes first
            assert agent.policy == "policy:base-policy-1.1"
            assert agent.version.startswith("base-policy-1.1@")
            assert wait_for(lambda: statuses[-1].model_version == "1.1", 20)
            assert statuses[-1].release_counter == 11
        finally:
            agent.close()
        assert wait_for(lambda: cloud.alive(ALL_ALIVE, timeout_s=1.0) == [], 20)
        publisher.close()
        cloud.close()


def test_an_installed_model_that_no_longer_loads_is_rolled_back_at_start(tmp_path) -> None:
    from dtccl.protocol.link import MemoryHub
    from edge_agent.models import ModelStore

    broken = tmp_path / "models" / "releases" / "base-policy-1.1"
    broken.mkdir(parents=True)
    store = ModelStore(tmp_path / "models", "base-policy", BASE_POLICY)
    store.commit(make_release("1.1", 11)[0].manifest, broken)

    def loader(path: Path) -> str:
        if path == broken:
            raise ValueError("weights file missing")
        return _fake_loader(path)

    settings = _settings(tmp_path, "tcp/127.0.0.1:9")
    agent = EdgeAgent(settings, MemoryHub().link(), LogSource(tmp_path, "bus-001"), loader)
    try:
        assert agent.policy == f"policy:{BASE_POLICY.name}"
        assert agent.store.state.current.path == str(BASE_POLICY)
        assert agent.store.state.failed_counters == (11,)
    finally:
        agent.close()
