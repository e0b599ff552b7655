"""The whole fleet path over real Zenoh on loopback: a real edge agent (log source) sends
its clips to the ingest bridge and its status to the fleet monitor; the gate app's /fleet
shows it online with its version and kilometres, then offline once it stops."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from link_testing import wait_for, write_clips

from dtccl.clips.reader import read_clip
from dtccl.fleet.mining import find_disengagements
from dtccl.protocol.link import ZenohLink
from services.fleet.monitor import FleetMonitor
from services.gate.app import create_app
from services.gate.config import GateAppSettings
from services.ingest.bridge import ClipBridge

pytestmark = pytest.mark.timeout(90)


def test_an_edge_agent_shows_up_on_the_fleet_page(router, world, tmp_path) -> None:
    from edge_agent.agent import EdgeAgent
    from edge_agent.settings import EdgeSettings
    from edge_agent.source import LogSource
    from services.ingest.intake import EnqueueRecorder
    from services.store import FilesystemObjectStore

    log_dir = tmp_path / "log"
    files = write_clips(log_dir, "bus-08", 3)
    settings = EdgeSettings(
        bus_id="bus-08", zenoh_connect=[router.endpoint], spool_dir=tmp_path / "spool",
        models_dir=tmp_path / "models", source="log", log_dir=log_dir, model_name="planner",
        resend_initial_s=0.3, resend_max_s=1.0, status_period_s=0.2,
    )  # fmt: skip
    cloud = ZenohLink.connect([router.endpoint])
    assert cloud.wait_connected(20)
    recorder = EnqueueRecorder()
    bridge = ClipBridge(cloud, registry=world.registry, store=FilesystemObjectStore(
        tmp_path / "store"), max_bytes=4 << 20, enqueue=recorder)  # fmt: skip
    monitor = FleetMonitor(cloud, world.registry)
    app = create_app(GateAppSettings(data_dir=tmp_path), registry=world.registry, monitor=monitor)
    agent = EdgeAgent(settings, ZenohLink.connect([router.endpoint]), LogSource(log_dir, "bus-08"),
                      lambda p: f"policy:{Path(p).name}")  # fmt: skip
    runner = threading.Thread(target=agent.run, daemon=True)
    runner.start()
    try:
        with TestClient(app) as client:

            def bus08() -> dict:
                return {b["id"]: b for b in client.get("/fleet").json()}["bus-08"]

            # The clips the log must give, by the paper's rule on each file's recorded status
            # (one takeover at frame 50 each). Waited for by count: the source reads "done"
            # as soon as its last file is taken, before that file's clip is cut and spooled.
            want = {
                f"{p.stem}-k{e.takeover:03d}": p
                for p in files
                for e in find_disengagements(read_clip(p).status)
            }
            assert sorted(want) == [f"bus-08-c{i:05d}-k050" for i in range(3)]
            assert wait_for(lambda: agent.forwarder.counters["acked"] == len(want), 40)
            assert wait_for(lambda: agent.finished() and agent.spool.depth == 0, 20)
            km = agent.source.counters.km  # all three files driven: the bus's kilometres
            assert km > 0
            assert wait_for(lambda: bus08()["online"] and abs(bus08()["km"] - km) < 1e-3, 20)
            row = bus08()
            assert row["running_version"] == "planner@0"  # the shipped base, via the registry
            assert world.registry.get_bus("bus-08").running_version == "planner@0"
            # Every clip the log gives arrived once and was enqueued once.
            stored = world.registry.list_clips(bus_id="bus-08").items
            assert sorted(c.id for c in stored) == sorted(want)
            assert all(world.registry.get_clip(c.id).size_bytes > 0 for c in stored)
            assert agent.forwarder.counters["acked"] == 3
            assert agent.forwarder.counters["rejected"] == agent.spool.dropped == 0
            assert sorted(recorder.clip_ids) == sorted(want)
            tallies = {t["version"]: t for t in client.get("/fleet/versions").json()}
            assert tallies["planner@0"]["km"] == pytest.approx(km, abs=1e-3)
            agent.stop.set()
            runner.join(20)
            assert not runner.is_alive()
            assert wait_for(lambda: bus08()["online"] is False, 20)  # its token is gone
    finally:
        agent.stop.set()
        runner.join(20)
        monitor.close()
        bridge.close()
        cloud.close()
