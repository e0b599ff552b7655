"""Where the bus's clips come from: a simulated drive, or a recorded log.

``SimSource`` drives the fake bus of ``dtccl.fleet`` one 15 s scene per ``step`` (the
supervised closed loop, the mining rule, the clip window, ``write_clip``: nothing is
reimplemented here). Clip ids carry the agent's boot number (``<bus>-b<boot>-s<scene>-f<frame>``)
because the fake bus counts scenes from 0 on every start and an id must never be reused.

``LogSource`` reads a recorded log instead: clip-format files of recorded driving, one per
step; their frames are mined and cut into clips exactly as a simulated scene's would be.
"""

from __future__ import annotations

import hashlib
import logging
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dtccl.fleet.fleet import DEFAULT_START_NS, FakeBus, PolicyCounters

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Clip:
    clip_id: str
    data: bytes
    sha256: str
    policy_version: str


def _clip(clip_id: str, data: bytes, policy_version: str) -> Clip:
    return Clip(clip_id, data, hashlib.sha256(data).hexdigest(), policy_version)


class SimSource:
    """The fake bus behind the agent: ``step(planner, version)`` drives one scene."""

    def __init__(
        self,
        bus_id: str,
        route: str,
        *,
        seed: int,
        boot: int,
        expert: Any = None,
        safety: Any = None,
        hotspots_only: bool = False,
    ) -> None:
        from dtccl.fleet.mining import MiningRule
        from dtccl.fleet.safety_driver import SafetyDriverConfig
        from dtccl.planners.expert import ExpertPlanner

        self.boot = boot
        self.bus = FakeBus(bus_id, route, seed + 7919 * boot, DEFAULT_START_NS)
        self.expert = expert or ExpertPlanner()
        self.safety = safety or SafetyDriverConfig()
        self.rule = MiningRule()
        self.done = False
        # hotspots_only: drive only the route's hotspot places in turn (each a fresh seeded
        # pass, as ``dtccl.fleet.passes``), skipping the nominal km between them
        self.hotspots: list[Any] = []
        if hotspots_only:
            from dtccl.generation.generator import ScenarioSpec, route_world

            places = sorted(route_world(route)[1].places, key=lambda p: p.s)
            self.hotspots = [ScenarioSpec(route, p.kind, 0, place=p.name) for p in places]

    @property
    def counters(self) -> PolicyCounters:
        total = PolicyCounters()
        for c in self.bus.counters.values():
            for k in ("km", "scenes", "hotspot_scenes", "takeovers", "events"):
                setattr(total, k, getattr(total, k) + getattr(c, k))
        return total

    def step(self, planner: Any, policy_version: str) -> list[Clip]:
        from dtccl.clips.writer import write_clip
        from dtccl.fleet.route_plan import advance_cursor, end_s, next_spec
        from dtccl.fleet.supervised import drive_supervised
        from dtccl.generation.generator import generate_scenarios

        bus = self.bus
        seed = int(bus.rng.integers(2**31))
        if self.hotspots:
            spec = replace(self.hotspots[bus.cursor.scene % len(self.hotspots)], seed=seed)
        else:
            spec = next_spec(bus.cursor, seed)
        scenarios = generate_scenarios([spec], batch_size=1)
        (run,) = drive_supervised(
            planner, self.expert, scenarios, config=self.safety, seed=int(bus.rng.integers(2**31))
        )
        records = bus.record_scene(spec.kind, run, policy_version, self.rule)
        if self.hotspots:  # the next pass: no route position to advance
            bus.cursor = replace(bus.cursor, scene=bus.cursor.scene + 1)
        else:
            bus.cursor = advance_cursor(bus.cursor, spec, end_s(run.scenario, run.ego))
        clips = []
        with tempfile.TemporaryDirectory(prefix="dtccl-clip-") as tmp:
            for r in records:
                # <bus>-s<scene>-f<frame> -> <bus>-b<boot>-s<scene>-f<frame>
                clip_id = r.metadata.clip_id.replace(
                    f"{bus.bus_id}-s", f"{bus.bus_id}-b{self.boot:04d}-s", 1
                )
                r = replace(r, metadata=replace(r.metadata, clip_id=clip_id))
                path = write_clip(r, Path(tmp) / f"{clip_id}.mcap")
                clips.append(_clip(clip_id, path.read_bytes(), policy_version))
        return clips


def run_from_record(record: Any) -> Any:
    """A recorded stretch of driving (a ``ClipRecord``: the scene as it happened, status,
    triggers and both plans per frame) as the ``SupervisedRun`` the fleet mines and cuts."""
    from dtccl.fleet.supervised import SupervisedRun

    sc = record.scenario
    return SupervisedRun(
        scenario=sc,
        ego=sc.ego_log,
        agent_xy=sc.agents.xy,
        agent_yaw=sc.agents.yaw,
        agent_speed=sc.agents.speed,
        agent_valid=sc.agents.valid,
        status=record.status,
        trigger=record.trigger,
        planner_plans=record.planner_plans,
        human_plans=record.human_plans,
    )


class LogSource:
    """A recorded log: the ``dtccl.clip/1`` files of ``bus_id`` in ``folder`` (name order),
    each a stretch of recorded driving (a whole scene, or an event's clip). Each ``step``
    reads one file's frames and treats them as if just driven: the paper's rule mines the
    recorded status and ``cut_clip`` cuts one clip per event, id
    ``<recorded clip id>-k<takeover frame>``. ``done`` once the last file's clips are handed
    back."""

    def __init__(self, folder: str | Path, bus_id: str) -> None:
        from dtccl.clips.errors import ClipError
        from dtccl.clips.reader import inspect_clip
        from dtccl.fleet.mining import MiningRule

        self.bus_id, self.rule = bus_id, MiningRule()
        self.counters = PolicyCounters()
        self._files: list[Path] = []
        for p in sorted(Path(folder).glob("*.mcap")):
            try:
                m = inspect_clip(p).metadata
            except ClipError as exc:
                log.warning("log: skipping %s: %s", p, exc)
                continue
            if m.bus_id == bus_id:
                self._files.append(p)
        self._next = 0

    @property
    def done(self) -> bool:
        return self._next >= len(self._files)

    def step(self, planner: Any, policy_version: str) -> list[Clip]:
        """``planner`` and ``policy_version`` are unused: the log was driven by the policy it
        names, and its clips say so."""
        if self.done:
            return []
        try:
            return self._replay(self._files[self._next])
        finally:
            # Done only once the last file's clips are handed back: whoever asks meanwhile
            # (another thread, a status) must not see a finished log with clips still to come.
            self._next += 1

    def _replay(self, path: Path) -> list[Clip]:
        """The clips of one recorded file (none when it cannot be read: it is skipped)."""
        import numpy as np

        from dtccl.clips.errors import ClipError
        from dtccl.clips.reader import read_clip
        from dtccl.clips.writer import write_clip
        from dtccl.fleet.clip_window import FRAME_NS, cut_clip
        from dtccl.fleet.mining import count_takeovers, find_disengagements

        try:
            record = read_clip(path)
        except ClipError as exc:
            log.warning("log: skipping %s: %s", path, exc)
            return []
        m, h = record.metadata, record.scenario.history_steps
        run = run_from_record(record)
        events = find_disengagements(record.status, self.rule)
        steps = np.diff(run.ego[h:, :2], axis=0)
        self.counters.km += float(np.sum(np.linalg.norm(steps, axis=-1))) / 1000.0
        self.counters.scenes += 1
        self.counters.takeovers += count_takeovers(record.status[h:])
        self.counters.events += len(events)
        clips = []
        with tempfile.TemporaryDirectory(prefix="dtccl-clip-") as tmp:
            for e in events:
                clip_id = f"{m.clip_id}-k{e.takeover:03d}"
                cut = cut_clip(
                    run,
                    e,
                    clip_id=clip_id,
                    bus_id=self.bus_id,
                    policy_version=m.policy_version,
                    scene_start_ns=m.start_time_ns + h * FRAME_NS,
                    rule=self.rule,
                )
                out = write_clip(cut, Path(tmp) / f"{clip_id}.mcap")
                clips.append(_clip(clip_id, out.read_bytes(), m.policy_version))
        return clips


__all__ = ["Clip", "LogSource", "SimSource"]
