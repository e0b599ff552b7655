"""Gate-service test helpers that test modules import by name (not from conftest)."""

from __future__ import annotations

from typing import Any


def status(bus_id: str, km: float, takeovers: int, version: str, t: int):
    from dtccl.protocol.messages import BusStatus

    return BusStatus(
        bus_id=bus_id, route="corridor-main", time_ns=t, uptime_s=float(t), policy_version="p",
        model="planner", model_version=version, release_counter=int(version), km=km,
        takeovers=takeovers, events=takeovers, spool_depth=1, spool_bytes=10, clips_acked=0,
        clips_dropped=0, malformed=0,
    )  # fmt: skip


def decision(dis_score: float, nom_score: float) -> dict[str, Any]:
    """The gate's own decision (``rules.decide``, default bounds) on a candidate with these
    scores against an incumbent at 0.62 (disengagement) / 0.91 (nominal), collisions
    unchanged: the check names, bounds and reason the dashboard really gets."""
    from services.gate.rules import decide

    def tables(dis: float, nom: float) -> dict[str, dict[str, float]]:
        return {
            "disengagement": {"score": dis, "no_ego_at_fault_collisions": 0.95},
            "nominal": {"score": nom, "no_ego_at_fault_collisions": 0.98},
        }

    return decide(tables(dis_score, nom_score), tables(0.62, 0.91)).as_dict()
