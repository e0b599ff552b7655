"""What the gate's dashboard shows, built from the registry and the fleet monitor: no HTTP
here (``services.gate.app`` is the thin FastAPI adapter), so tests and the CLI can call it.

- ``version_rows``: every model version with its aliases, lineage and the gate's figures
  (the checks of its gate decision in the promotion log: candidate vs incumbent, the bound)
- ``promotion_rows``: the append-only promotion log, newest first
- ``fleet_buses`` / ``fleet_versions``: buses (registry) with online (Zenoh liveliness) and
  their last status; kilometres, takeovers and disengagements per version (``FleetMonitor``)
- ``disengagement_plot``: a PNG of disengagements per 100 km over time, one line per
  version (matplotlib, rendered on the server: the page needs no JavaScript library)
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from dtccl.protocol.messages import BusStatus
from services.fleet.monitor import FleetMonitor, TallyPoint, VersionTally, running_version
from services.registry.records import PromotionEntry
from services.registry.repository import Registry

GATE_ACTOR = "gate"  # services.pipeline.stages.gate.ACTOR: who writes gate decisions
PAGE = 500  # versions / promotions read per model for the page


@dataclass(frozen=True)
class GateCheckRow:
    name: str
    passed: bool
    candidate: float | None
    incumbent: float | None
    bound: str


@dataclass(frozen=True)
class VersionRow:
    model_name: str
    version: int
    aliases: tuple[str, ...]
    parent_version: int | None
    created_at: datetime
    clips: int
    description: str
    artifact_sha256: str
    decision: str  # "promoted" / "rejected" / "" (not judged by the gate)
    reason: str
    checks: tuple[GateCheckRow, ...] = ()
    metrics: dict[str, Any] = field(default_factory=dict)


def _checks(decision: dict[str, Any]) -> tuple[GateCheckRow, ...]:
    rows = []
    for c in decision.get("checks") or ():
        if isinstance(c, dict) and "name" in c:
            rows.append(
                GateCheckRow(
                    str(c["name"]),
                    bool(c.get("passed")),
                    _num(c.get("candidate")),
                    _num(c.get("incumbent")),
                    str(c.get("bound", "")),
                )
            )
    return tuple(rows)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def gate_decisions(registry: Registry, model_name: str) -> dict[int, PromotionEntry]:
    """Version -> the latest promotion-log row that carries a gate decision about it."""
    out: dict[int, PromotionEntry] = {}
    for p in registry.promotions(model_name=model_name, limit=PAGE).items:  # newest first
        if p.to_version is not None and p.decision and "promote" in p.decision:
            out.setdefault(p.to_version, p)
    return out


def version_rows(registry: Registry) -> list[VersionRow]:
    """Every version of every model, newest first, with its gate decision's figures."""
    rows = []
    for name in registry.model_names():
        decisions = gate_decisions(registry, name)
        for v in registry.list_model_versions(model_name=name, limit=PAGE).items:
            d = decisions.get(v.version)
            decision = d.decision if d is not None else {}
            verdict = "" if d is None else ("promoted" if decision.get("promote") else "rejected")
            rows.append(
                VersionRow(
                    model_name=name,
                    version=v.version,
                    aliases=v.aliases,
                    parent_version=v.parent_version,
                    created_at=v.created_at,
                    clips=len(v.clip_ids),
                    description=v.description,
                    artifact_sha256=v.artifact_sha256,
                    decision=verdict,
                    reason=str(decision.get("reason", d.reason if d else "")),
                    checks=_checks(decision),
                    metrics=dict(v.metrics),
                )
            )
    return rows


def promotion_rows(registry: Registry, *, limit: int = 100) -> list[PromotionEntry]:
    return list(registry.promotions(limit=limit).items)


@dataclass(frozen=True)
class BusView:
    """A registered bus, whether its token is alive now (``None``: no Zenoh link here) and
    what it last said (``None`` before its first status)."""

    id: str
    description: str
    disabled: bool
    running_version: str | None
    last_seen_at: datetime | None
    online: bool | None
    km: float | None = None
    takeovers: int | None = None
    events: int | None = None  # clips the bus recorded (sent or still in its spool)
    clips_acked: int | None = None  # ... of which ingest acknowledged (stored)
    clips_dropped: int | None = None  # ... that its full spool had to drop
    spool_depth: int | None = None
    route: str | None = None
    updates: str | None = None  # fresh / stale / unknown: its last status's update channel


# What a bus's row shows of its last BusStatus (None each, before its first).
_STATUS_FIELDS = (
    "km",
    "takeovers",
    "events",
    "clips_acked",
    "clips_dropped",
    "spool_depth",
    "route",
    "updates",
)


def _status_fields(s: BusStatus | None) -> dict[str, Any]:
    return {k: None if s is None else getattr(s, k) for k in _STATUS_FIELDS}


def fleet_buses(
    registry: Registry, monitor: FleetMonitor | None, *, timeout_s: float = 0.5
) -> list[BusView]:
    """Registered buses, plus any bus online or reporting that is not registered (so an
    operator sees a bus that still needs ``register-bus``)."""
    online = monitor.online(timeout_s=timeout_s) if monitor is not None else None
    latest = monitor.snapshot()[0] if monitor is not None else {}
    rows = []
    known = set()
    for b in registry.list_buses():
        known.add(b.id)
        s = latest.get(b.id)
        rows.append(
            BusView(
                id=b.id,
                description=b.description,
                disabled=b.disabled,
                # the registry's (recorded by the ingest bridge), else the status's own
                running_version=b.running_version or (None if s is None else running_version(s)),
                last_seen_at=b.last_seen_at,
                online=None if online is None else b.id in online,
                **_status_fields(s),
            )
        )
    for bus_id in sorted(((online or set()) | set(latest)) - known):
        s = latest.get(bus_id)
        rows.append(
            BusView(
                id=bus_id,
                description="(not registered)",
                disabled=False,
                running_version=None if s is None else running_version(s),
                last_seen_at=None if s is None else datetime.fromtimestamp(s.time_ns / 1e9, UTC),
                online=bus_id in (online or set()),
                **_status_fields(s),
            )
        )
    return rows


def fleet_versions(monitor: FleetMonitor | None) -> list[VersionTally]:
    return [] if monitor is None else monitor.snapshot()[1]


def disengagement_plot(history: list[TallyPoint], *, width_in: float = 8, height_in: float = 3.2):
    """PNG bytes: cumulative disengagements per 100 km of each version over time."""
    import matplotlib

    matplotlib.use("Agg")  # no display on a server
    from matplotlib.figure import Figure  # no pyplot: no global state across requests

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    ax = fig.subplots()
    series: dict[str, list[tuple[datetime, float]]] = {}
    for p in history:
        if p.km > 0:
            when = datetime.fromtimestamp(p.time_s, UTC)
            series.setdefault(p.version, []).append((when, 100.0 * p.events / p.km))
    for version, points in sorted(series.items()):
        xs, ys = zip(*points, strict=True)
        ax.plot(xs, ys, marker="o", markersize=3, label=version)
    if series:
        ax.legend(loc="upper right", fontsize=8)
        fig.autofmt_xdate()
    else:
        ax.text(0.5, 0.5, "no bus status received yet", ha="center", va="center",
                transform=ax.transAxes, color="#666")  # fmt: skip
    ax.set_ylabel("disengagements / 100 km")
    ax.set_title(
        "Disengagements per 100 km by model version (cumulative; few km: not yet meaningful)",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


__all__ = [
    "BusView",
    "GateCheckRow",
    "VersionRow",
    "disengagement_plot",
    "fleet_buses",
    "fleet_versions",
    "gate_decisions",
    "promotion_rows",
    "version_rows",
]
