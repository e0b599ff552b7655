"""Gate-service fixtures: a SQLite registry with three versions of ``planner`` (v1 the
bootstrapped champion, v2 promoted by the gate with its figures, v3 rejected), three buses
and a fleet monitor on the in-memory link with two buses' statuses and tokens."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from gate_service_setup import decision, status

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "protocol"))


# v2: +0.08 on disengagements, -0.005 nominal -> promoted; v3: +0.002 -> rejected (gain).
PROMOTED = decision(0.70, 0.905)
REJECTED = decision(0.622, 0.91)


@dataclass
class World:
    registry: Any
    hub: Any
    monitor: Any


@pytest.fixture
def world(tmp_path):
    from dtccl.protocol.keys import alive_key
    from dtccl.protocol.link import MemoryHub
    from services.fleet.monitor import FleetMonitor
    from services.registry import Registry, upgrade_database

    url = f"sqlite:///{tmp_path / 'registry.db'}"
    upgrade_database(url)
    reg = Registry(url)
    for b in ("bus-07", "bus-08", "bus-09"):
        reg.register_bus(b, description=f"{b} on corridor-main")
    v1 = reg.register_model_version(
        model_name="planner", artifact_sha256="a" * 64, config={}, metrics={},
        description="the shipped base policy",
    )  # fmt: skip
    reg.promote("planner", 1, actor="bootstrap", reason="base policy")
    reg.register_model_version(
        model_name="planner", artifact_sha256="b" * 64, config={}, metrics={"loss": 0.4},
        parent_id=v1.id, description="dtccl round 1",
    )  # fmt: skip
    reg.set_alias("planner", "candidate", 2, actor="train", reason="trained")
    reg.promote("planner", 2, actor="gate", reason=PROMOTED["reason"], decision=PROMOTED)
    reg.register_model_version(
        model_name="planner", artifact_sha256="c" * 64, config={}, metrics={}, parent_id=v1.id,
        description="dtccl round 2",
    )  # fmt: skip
    reg.set_alias("planner", "rejected", 3, actor="gate", reason=REJECTED["reason"],
                  decision=REJECTED)  # fmt: skip
    reg.record_bus_report("bus-07", running_version="planner@2")

    hub = MemoryHub()
    monitor = FleetMonitor(hub.link(), reg)
    bus = hub.link()
    for s in (
        status("bus-07", 10.0, 2, "1", 1), status("bus-07", 30.0, 3, "2", 2),
        status("bus-08", 20.0, 1, "2", 3), status("bus-42", 5.0, 0, "2", 4),
    ):  # fmt: skip
        monitor.observe(s)
    bus.token(alive_key("bus-07"))
    bus.token(alive_key("bus-42"))  # online but not registered
    yield World(reg, hub, monitor)
    reg.dispose()
