"""Fake buses: drive routes scene after scene under the safety driver, mine events, write clips.

``FakeBus`` keeps a bus's place on its route and its counters per policy version (km driven,
takeovers, disengagement events, km per disengagement); ``drive_fleet`` drives ``N`` buses in
lockstep (one batched closed loop per round of scenes; a bus that has its ``km`` stops) and
writes one MCAP clip per event. The bus clock starts at ``FleetConfig.start_time_ns`` and
advances 15 s per scene. Every random choice comes from ``FleetConfig.seed``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF, ClipRecord
from dtccl.fleet.clip_window import FRAME_NS, cut_clip
from dtccl.fleet.mining import MiningRule, count_takeovers, find_disengagements
from dtccl.fleet.route_plan import RouteCursor, advance_cursor, end_s, next_spec, start_cursor
from dtccl.fleet.safety_driver import SafetyDriverConfig
from dtccl.fleet.supervised import SupervisedRun, drive_supervised
from dtccl.planners.interface import Planner
from dtccl.world.generator import generate_scenarios
from dtccl.world.route_types import NOMINAL

# 2026-01-01T00:00:00Z: a fixed epoch, so the same seed writes the same clips.
DEFAULT_START_NS = 1_767_225_600 * 1_000_000_000


@dataclass
class PolicyCounters:
    """What one policy version did on one bus (mutable: the bus adds to it)."""

    km: float = 0.0
    scenes: int = 0
    hotspot_scenes: int = 0
    takeovers: int = 0
    events: int = 0
    off_frames: int = 0
    cruise_frames: int = 0

    @property
    def km_per_disengagement(self) -> float | None:
        """km driven per event; ``None`` before the first event (not infinity: unknown)."""
        return self.km / self.events if self.events else None

    def as_dict(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "km": round(self.km, 4),
            "km_per_disengagement": (
                None if self.km_per_disengagement is None else round(self.km_per_disengagement, 4)
            ),
        }


@dataclass(frozen=True)
class FleetConfig:
    buses: int = 2
    km: float = 1.0  # per bus
    seed: int = 0
    routes: tuple[str, ...] = ()  # default: every route, buses assigned round robin
    safety: SafetyDriverConfig = field(default_factory=SafetyDriverConfig)
    mining: MiningRule = field(default_factory=MiningRule)
    start_time_ns: int = DEFAULT_START_NS
    max_scenes: int = 10_000  # rounds of scenes: a stop for a fleet that makes no progress

    def __post_init__(self) -> None:
        if self.buses < 1:
            raise ValueError(f"FleetConfig.buses must be >= 1, got {self.buses}")
        if not self.km > 0:
            raise ValueError(f"FleetConfig.km must be > 0, got {self.km}")


class FakeBus:
    """One bus: its route cursor, clock, and counters per policy version."""

    def __init__(self, bus_id: str, route: str, seed: int, start_time_ns: int) -> None:
        self.bus_id, self.route = bus_id, route
        self.rng = np.random.default_rng(seed)
        self.cursor: RouteCursor = start_cursor(route, self.rng)
        self.clock_ns = start_time_ns
        self.counters: dict[str, PolicyCounters] = {}

    def counters_for(self, policy_version: str) -> PolicyCounters:
        return self.counters.setdefault(policy_version, PolicyCounters())

    @property
    def km(self) -> float:
        return sum(c.km for c in self.counters.values())

    def record_scene(
        self,
        spec_kind: str,
        run: SupervisedRun,
        policy_version: str,
        rule: MiningRule,
    ) -> list[ClipRecord]:
        """Count the scene, cut a clip per event; advances the bus clock by the scene."""
        h = run.scenario.history_steps
        driven = run.status[h:-1]  # the frames with a decision (the last has no plan)
        events = find_disengagements(run.status, rule)
        c = self.counters_for(policy_version)
        c.km += run.driven_km
        c.scenes += 1
        c.hotspot_scenes += spec_kind != NOMINAL
        # The scene's log (before h) is not a takeover: count from a cruising start.
        c.takeovers += count_takeovers(np.concatenate([[STATUS_CRUISE], driven]))
        c.events += len(events)
        c.off_frames += int(np.sum(driven == STATUS_OFF))
        c.cruise_frames += int(np.sum(driven == STATUS_CRUISE))
        clips = [
            cut_clip(
                run,
                e,
                clip_id=f"{self.bus_id}-s{self.cursor.scene:05d}-f{e.takeover:03d}",
                bus_id=self.bus_id,
                policy_version=policy_version,
                scene_start_ns=self.clock_ns,
                rule=rule,
            )
            for e in events
        ]
        self.clock_ns += (run.scenario.num_frames - 1 - h) * FRAME_NS
        return clips


@dataclass(frozen=True)
class FleetReport:
    """Per bus: route and counters per policy version; the clips written; ``rounds`` of
    batched scenes driven."""

    buses: dict[str, dict[str, Any]]
    clips: tuple[str, ...]
    rounds: int

    def totals(self) -> dict[str, Any]:
        km = sum(c["km"] for b in self.buses.values() for c in b["policies"].values())
        events = sum(c["events"] for b in self.buses.values() for c in b["policies"].values())
        takeovers = sum(c["takeovers"] for b in self.buses.values() for c in b["policies"].values())
        return {
            "km": round(km, 4),
            "takeovers": takeovers,
            "events": events,
            "km_per_disengagement": round(km / events, 4) if events else None,
            "clips": len(self.clips),
        }


ClipSink = Callable[[ClipRecord], str]


def drive_fleet(
    planner: Planner,
    expert: Planner,
    policy_version: str,
    config: FleetConfig,
    sink: ClipSink,
    *,
    progress: bool = False,
) -> FleetReport:
    """Drive ``config.buses`` buses until each has ``config.km`` km; ``sink`` stores each clip
    (e.g. writes the MCAP file) and returns where it went."""
    from dtccl.world.routes import list_routes

    routes: Sequence[str] = config.routes or tuple(r.name for r in list_routes())
    seeds = np.random.SeedSequence(config.seed).spawn(config.buses)
    buses = [
        FakeBus(
            f"bus-{i:03d}",
            routes[i % len(routes)],
            int(seeds[i].generate_state(1)[0]),
            config.start_time_ns,
        )
        for i in range(config.buses)
    ]
    written: list[str] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(config.km * config.buses * 1000), desc="fleet", unit="m")
    scenes = 0  # rounds of scenes
    while any(b.km < config.km for b in buses):
        if scenes >= config.max_scenes:
            raise RuntimeError(
                f"fleet made no progress: {scenes} scenes, km {[b.km for b in buses]}"
            )
        # Buses that have their km stop; the others drive on in one batch.
        active = [b for b in buses if b.km < config.km]
        specs = [next_spec(b.cursor, int(b.rng.integers(2**31))) for b in active]
        scenarios = generate_scenarios(specs, batch_size=len(specs))
        runs = drive_supervised(
            planner,
            expert,
            scenarios,
            config=config.safety,
            seed=int(active[0].rng.integers(2**31)),
        )
        before = round(sum(min(b.km, config.km) for b in buses) * 1000)
        for bus, spec, run in zip(active, specs, runs, strict=True):
            for clip in bus.record_scene(spec.kind, run, policy_version, config.mining):
                written.append(sink(clip))
            bus.cursor = advance_cursor(bus.cursor, spec, end_s(run.scenario, run.ego))
        scenes += 1
        if bar is not None:
            bar.update(round(sum(min(b.km, config.km) for b in buses) * 1000) - before)
            bar.set_postfix(events=sum(c.events for b in buses for c in b.counters.values()))
    if bar is not None:
        bar.close()
    report = {
        b.bus_id: {
            "route": b.route,
            "laps": b.cursor.lap,
            "policies": {v: c.as_dict() for v, c in b.counters.items()},
        }
        for b in buses
    }
    return FleetReport(buses=report, clips=tuple(written), rounds=scenes)


def policy_version(policy_dir: str | Path) -> str:
    """A policy's version as the fleet reports it: ``<dir name>@<weights sha256[:12]>``."""
    from dtccl.planners.learned.checkpoint import checkpoint_sha256

    return f"{Path(policy_dir).name}@{checkpoint_sha256(policy_dir)[:12]}"


def clip_path(out_dir: str | Path, record: ClipRecord) -> Path:
    """Where ``drive fleet`` puts a clip: ``OUT/<bus id>/<clip id>.mcap``."""
    return Path(out_dir) / record.metadata.bus_id / f"{record.metadata.clip_id}.mcap"


def clip_sink(out_dir: str | Path) -> ClipSink:
    """A sink that writes each clip as an MCAP file at ``clip_path(out_dir, record)``."""
    from dtccl.clips.writer import write_clip

    return lambda record: str(write_clip(record, clip_path(out_dir, record)))


__all__ = [
    "DEFAULT_START_NS",
    "FakeBus",
    "FleetConfig",
    "FleetReport",
    "PolicyCounters",
    "clip_path",
    "clip_sink",
    "drive_fleet",
    "policy_version",
]
