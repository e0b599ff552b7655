"""Fake buses: drive routes scene after scene under the safety driver, mine events, write clips.

``FakeBus`` keeps a bus's place on its route and its counters per policy version (km driven,
takeovers, disengagement events, km per disengagement); ``drive_fleet`` drives ``N`` buses in
batched groups (one batched closed loop per group of scenes; a bus that has its ``km``
leaves, the rest are regrouped) and writes one MCAP clip per event. The bus clock starts at
``FleetConfig.start_time_ns`` and advances 15 s per scene. Every random choice comes from
``FleetConfig.seed`` (each bus its own generator).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, MutableMapping, Sequence
from concurrent.futures import Future
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF, ClipRecord
from dtccl.fleet.clip_window import FRAME_NS, cut_clip
from dtccl.fleet.mining import MiningRule, count_takeovers, find_disengagements
from dtccl.fleet.route_plan import RouteCursor, advance_cursor, end_s, next_spec, start_cursor
from dtccl.fleet.safety_driver import SafetyDriverConfig
from dtccl.fleet.scene_source import InlineScenes, SceneSource
from dtccl.fleet.supervised import SupervisedRun, drive_supervised
from dtccl.generation.generator import ScenarioSpec
from dtccl.sim.planner_interface import Planner
from dtccl.world.routes.types import NOMINAL
from dtccl.world.scenes.types import Scenario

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
    max_scenes: int = 10_000  # scenes per bus: a stop for a fleet that makes no progress
    batch_size: int = 256  # buses per batched closed loop; more buses drive in groups

    def __post_init__(self) -> None:
        if self.buses < 1:
            raise ValueError(f"FleetConfig.buses must be >= 1, got {self.buses}")
        if self.batch_size < 1:
            raise ValueError(f"FleetConfig.batch_size must be >= 1, got {self.batch_size}")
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


@dataclass
class _Scene:
    """One bus's next scene as asked for: its spec and the safety driver's seed."""

    bus: FakeBus
    spec: ScenarioSpec
    driver_seed: int


def _next_scene(bus: FakeBus) -> _Scene:
    # Both seeds come from the bus's own generator, in a fixed order: a bus's scenes do not
    # depend on the other buses, the batch it lands in, or when its scene is built.
    spec = next_spec(bus.cursor, int(bus.rng.integers(2**31)))
    return _Scene(bus, spec, int(bus.rng.integers(2**31)))


def make_buses(config: FleetConfig) -> list[FakeBus]:
    """The fleet's buses: ids ``bus-000`` ..., routes round robin, one seed each."""
    from dtccl.world.catalogue.routes import list_routes

    routes: Sequence[str] = config.routes or tuple(r.name for r in list_routes())
    seeds = np.random.SeedSequence(config.seed).spawn(config.buses)
    return [
        FakeBus(
            f"bus-{i:03d}",
            routes[i % len(routes)],
            int(seeds[i].generate_state(1)[0]),
            config.start_time_ns,
        )
        for i in range(config.buses)
    ]


def drive_fleet(
    planner: Planner,
    expert: Planner,
    policy_version: str,
    config: FleetConfig,
    sink: ClipSink,
    *,
    progress: bool = False,
    scenes: SceneSource | None = None,
    timer: MutableMapping[str, float] | None = None,
) -> FleetReport:
    """Drive ``config.buses`` buses until each has ``config.km`` km; ``sink`` stores each clip
    (e.g. writes the MCAP file) and returns where it went.

    The buses drive in groups of at most ``config.batch_size``, one batched closed loop per
    group. A group's next scenes are asked of ``scenes`` (default: built here, in turn) as
    soon as it has driven; with a ``WorkerScenes`` source the fleet runs as two groups, so
    one group's scenes are built while the other drives. Buses that have their km leave;
    the others are regrouped, so groups stay full. Every bus's results depend on its own
    seed only: the same whatever ``buses``, ``batch_size`` or source (tested).

    ``timer`` collects seconds: ``generate`` (building scenes, wherever), ``wait`` (here,
    waiting for scenes), and ``drive_supervised``'s ``planner``, ``expert``, ``safety``,
    ``loop``."""
    buses = make_buses(config)
    source: SceneSource = scenes or InlineScenes()
    groups = 1 if isinstance(source, InlineScenes) else 2
    timer = {} if timer is None else timer
    written: list[str] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(config.km * config.buses * 1000), desc="fleet", unit="m")
    queue: deque[tuple[Future[tuple[list[Scenario], float]], list[_Scene]]] = deque()
    waiting: list[FakeBus] = []  # buses that have driven and wait to be asked for again

    def ask(group: Sequence[FakeBus]) -> None:
        asked = [_next_scene(b) for b in group]
        queue.append((source.submit([a.spec for a in asked]), asked))

    def group_size(active: int) -> int:
        return max(1, min(config.batch_size, -(-active // groups)))

    size = group_size(len(buses))
    for i in range(0, len(buses), size):
        ask(buses[i : i + size])
    rounds = 0
    try:
        while queue:
            future, asked = queue.popleft()
            t0 = time.perf_counter()
            scenarios, built_s = future.result()
            timer["wait"] = timer.get("wait", 0.0) + time.perf_counter() - t0
            timer["generate"] = timer.get("generate", 0.0) + built_s
            runs = drive_supervised(
                planner,
                expert,
                scenarios,
                config=config.safety,
                seed=[a.driver_seed for a in asked],
                timer=timer,
            )
            rounds += 1
            before = round(sum(min(b.km, config.km) for b in buses) * 1000)
            for a, run in zip(asked, runs, strict=True):
                bus = a.bus
                for clip in bus.record_scene(a.spec.kind, run, policy_version, config.mining):
                    written.append(sink(clip))
                bus.cursor = advance_cursor(bus.cursor, a.spec, end_s(run.scenario, run.ego))
                if bus.km < config.km:
                    if bus.cursor.scene >= config.max_scenes:
                        raise RuntimeError(
                            f"fleet made no progress: {bus.bus_id} drove "
                            f"{bus.cursor.scene} scenes for {bus.km:.3f} km"
                        )
                    waiting.append(bus)
            # Regroup: the waiting buses are asked for together once they make a full group
            # (or nothing else is under way), so leaving buses do not shrink the batches.
            active = len(waiting) + sum(len(q[1]) for q in queue)
            size = group_size(active)
            while waiting and (len(waiting) >= size or not queue):
                ask(waiting[:size])
                del waiting[:size]
            if bar is not None:
                bar.update(round(sum(min(b.km, config.km) for b in buses) * 1000) - before)
                bar.set_postfix(events=sum(c.events for b in buses for c in b.counters.values()))
    finally:
        if scenes is None:  # a source the caller gave is the caller's to close
            source.close()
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
    # Sorted (OUT/<bus>/<bus>-s<scene>-...): the same list whatever order the groups drove.
    return FleetReport(buses=report, clips=tuple(sorted(written)), rounds=rounds)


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
    "make_buses",
    "policy_version",
]
