"""Hotspot passes: the fleet's scenes at its routes' hotspot places, without the km between.

``drive_fleet`` drives whole routes, so most of its time goes into nominal scenes where a
planner rarely fails (about 1 km per event for the base policy). The offline experiment needs
many disengagement clips from independent passes, so it drives only the scenes a bus meets at
the hotspot places (``split_specs("hotspot", ...)``, each a fresh seeded pass), batched, under
the same safety driver, mined with the same rule and cut into the same clips as on the road.
What it cannot measure is km per disengagement: that stays ``drive_fleet``'s job.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from dtccl.clips.record import ClipRecord
from dtccl.fleet.clip_window import cut_clip
from dtccl.fleet.fleet import DEFAULT_START_NS
from dtccl.fleet.mining import MiningRule, find_disengagements
from dtccl.fleet.safety_driver import SafetyDriverConfig
from dtccl.fleet.supervised import drive_supervised
from dtccl.generation.generator import ScenarioSpec, generate_scenarios, split_specs
from dtccl.sim.planner_interface import Planner

SCENE_NS = 20 * 1_000_000_000  # clock gap between passes: clip times never overlap


@dataclass(frozen=True)
class PassReport:
    """What a set of passes produced: clips in pass order, events and scenes per kind."""

    clips: tuple[ClipRecord, ...]
    scenes: int
    scenes_per_kind: dict[str, int] = field(default_factory=dict)
    events_per_kind: dict[str, int] = field(default_factory=dict)
    km: float = 0.0

    def as_dict(self) -> dict[str, object]:
        return {
            "scenes": self.scenes,
            "events": len(self.clips),
            "km": round(self.km, 3),
            "scenes_per_kind": dict(self.scenes_per_kind),
            "events_per_kind": dict(self.events_per_kind),
        }


def pass_specs(count: int, seed: int, routes: Sequence[str] | None = None) -> list[ScenarioSpec]:
    """``count`` hotspot passes (every hotspot kind in turn), deterministic in ``seed``."""
    return split_specs("hotspot", count, seed, routes)


def drive_passes(
    planner: Planner,
    expert: Planner,
    specs: Sequence[ScenarioSpec],
    policy_version: str,
    *,
    seed: int = 0,
    batch_size: int = 64,
    safety: SafetyDriverConfig | None = None,
    rule: MiningRule | None = None,
    label: str = "pass",
    progress: bool = False,
) -> PassReport:
    """Drive each spec's scene once with ``planner`` under the safety driver; one clip per
    event. ``label`` prefixes the clip ids (``<label>-<index>-f<takeover>``) and is the
    bus id, so clips of different pass sets never share an id."""
    rule = rule or MiningRule()
    clips: list[ClipRecord] = []
    scenes: Counter[str] = Counter()
    events: Counter[str] = Counter()
    km = 0.0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), desc=f"passes ({label})", unit="scene")
    for start in range(0, len(specs), batch_size):
        chunk = list(specs[start : start + batch_size])
        scenarios = generate_scenarios(chunk, batch_size=len(chunk))
        runs = drive_supervised(
            planner, expert, scenarios, config=safety, seed=seed * 1_000_003 + start
        )
        for j, (spec, run) in enumerate(zip(chunk, runs, strict=True)):
            index = start + j
            scenes[spec.kind] += 1
            km += run.driven_km
            for event in find_disengagements(run.status, rule):
                events[spec.kind] += 1
                clips.append(
                    cut_clip(
                        run,
                        event,
                        clip_id=f"{label}-{index:05d}-f{event.takeover:03d}",
                        bus_id=label,
                        policy_version=policy_version,
                        scene_start_ns=DEFAULT_START_NS + index * SCENE_NS,
                        rule=rule,
                    )
                )
        if bar is not None:
            bar.update(len(chunk))
            bar.set_postfix(events=len(clips))
    if bar is not None:
        bar.close()
    return PassReport(tuple(clips), len(specs), dict(scenes), dict(events), km)


__all__ = ["PassReport", "drive_passes", "pass_specs"]
