"""Gate-service test helpers that test modules import by name (not from conftest)."""

from __future__ import annotations


def status(bus_id: str, km: float, takeovers: int, version: str, t: int):
    from dtccl.protocol.messages import BusStatus

    return BusStatus(
        bus_id=bus_id, route="corridor-main", time_ns=t, uptime_s=float(t), policy_version="p",
        model="planner", model_version=version, release_counter=int(version), km=km,
        takeovers=takeovers, events=takeovers, spool_depth=1, spool_bytes=10, clips_acked=0,
        clips_dropped=0, malformed=0,
    )  # fmt: skip
