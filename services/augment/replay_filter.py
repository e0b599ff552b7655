"""Replay filtering: was a disengagement the planner's fault?

Not every takeover is a planner failure: drivers also take over for no reason the planner
gave them (``discretionary`` takeovers, docs/FLEET.md). The cloud finds out by replaying the
clip's scene closed loop with the policy that was deployed, from the replay start (the first
cruise frame of the event's segment, ``scenario.history_steps``) to the clip's end, several
times under small seeded perturbations of the bus's initial state and of the traffic's
desired speeds, **without a safety driver**: the planner drives on whatever happens. Traffic
is reactive (IDM along the agents' recorded paths), so it answers what the replayed bus does.

A run fails when, over the replay, the bus collides at fault or leaves the drivable area
(the nuPlan metrics), or when the safety driver's triggers fire on the planner's plans
(``ttc``, ``red_light``, ``clearance``, ``stall``: the same rules that take over on the bus).
A clip is **kept** when at least ``keep_fraction`` of its runs fail (the planner fails
consistently), **casual** otherwise, **unusable** when it cannot be replayed (no valid
pre-takeover window, an unknown network, non-finite states) or its replay raised (every clip
replayed in that batch): then the reason says why.
The verdict keeps the failure reasons with their counts: what an operator wants to see.

Pure apart from the planner's own computation; never raises for a bad clip.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF, TRIGGER_NAMES, ClipRecord
from dtccl.fleet.mining import MiningRule
from dtccl.fleet.safety_driver import SafetyDriverConfig
from dtccl.fleet.supervised import SafetyDriven
from dtccl.sim.planner_interface import Planner
from dtccl.sim.simulator import Simulator
from dtccl.world.scenes.types import EGO_V, EGO_X, EGO_Y, EGO_YAW, Scenario

KEPT, CASUAL, UNUSABLE = "kept", "casual", "unusable"
# Failure reasons, in the order an operator reads them.
COLLISION, DRIVABLE_AREA = "collision", "drivable_area"
REASONS = (COLLISION, DRIVABLE_AREA, "ttc", "red_light", "clearance", "stall")


@dataclass(frozen=True)
class ReplayConfig:
    """How to replay. ``runs`` replays per clip, the first unperturbed; the others draw
    ``(δx, δy, δψ, δv)`` of the bus's initial state uniformly in ``±ego_noise`` and scale
    each reactive agent's desired speed by ``1 ± agent_speed_noise``."""

    runs: int = 5
    keep_fraction: float = 0.6
    ego_noise: tuple[float, float, float, float] = (0.2, 0.2, 0.02, 0.3)  # m, m, rad, m/s
    agent_speed_noise: float = 0.05
    reactive: bool = True
    safety: SafetyDriverConfig = field(
        default_factory=lambda: replace(SafetyDriverConfig(), discretionary_per_km=0.0)
    )
    mining: MiningRule = field(default_factory=MiningRule)

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"ReplayConfig.runs must be >= 1, got {self.runs}")
        if not 0 < self.keep_fraction <= 1:
            raise ValueError(
                f"ReplayConfig.keep_fraction must be in (0, 1], got {self.keep_fraction}"
            )
        if len(self.ego_noise) != 4 or min(self.ego_noise) < 0:
            raise ValueError(f"ReplayConfig.ego_noise must be 4 values >= 0, got {self.ego_noise}")
        if self.agent_speed_noise < 0:
            raise ValueError("ReplayConfig.agent_speed_noise must be >= 0")

    @property
    def failures_to_keep(self) -> int:
        return math.ceil(self.keep_fraction * self.runs)


@dataclass(frozen=True)
class RunOutcome:
    """One replay: its failure reasons and the first clip frame a reason appeared (None:
    the run did not fail)."""

    run: int
    reasons: tuple[str, ...]
    first_failure_frame: int | None

    @property
    def failed(self) -> bool:
        return bool(self.reasons)


@dataclass(frozen=True)
class ReplayVerdict:
    """``verdict`` in ``kept`` / ``casual`` / ``unusable``; ``reasons``: failure reasons with the
    number of runs that showed each (most frequent first); ``detail``: one line for people."""

    clip_id: str
    verdict: str
    reasons: tuple[tuple[str, int], ...]
    failures: int
    runs: int
    detail: str
    outcomes: tuple[RunOutcome, ...] = ()
    trigger_reason: str = ""  # what the safety driver on the bus said

    def as_dict(self) -> dict[str, Any]:
        return {
            "clip_id": self.clip_id,
            "verdict": self.verdict,
            "reasons": dict(self.reasons),
            "failures": self.failures,
            "runs": self.runs,
            "detail": self.detail,
            "trigger_reason": self.trigger_reason,
            "outcomes": [
                {
                    "run": o.run,
                    "reasons": list(o.reasons),
                    "first_failure_frame": o.first_failure_frame,
                }
                for o in self.outcomes
            ],
        }


def unusable(record_or_id: ClipRecord | str, why: str) -> ReplayVerdict:
    clip_id = record_or_id if isinstance(record_or_id, str) else record_or_id.metadata.clip_id
    return ReplayVerdict(clip_id, UNUSABLE, (), 0, 0, f"unusable: {why}")


def check_replayable(record: ClipRecord, rule: MiningRule | None = None) -> str | None:
    """Why ``record`` cannot be replayed (None when it can)."""
    rule = rule or MiningRule()
    sc = record.scenario
    h, k, t = sc.history_steps, record.metadata.takeover_frame, record.num_frames
    if h < 1:
        return "no history before the replay start"
    if not h < k < t:
        return f"the takeover (frame {k}) is not after the replay start (frame {h})"
    if k - h < rule.min_cruise:
        return f"only {k - h} cruise frames before the takeover, the rule needs {rule.min_cruise}"
    if np.any(record.status[h:k] != STATUS_CRUISE):
        return "the pre-takeover window holds off frames"
    if np.any(record.status[k : k + rule.min_off] != STATUS_OFF) or t - k < rule.min_off:
        return f"fewer than {rule.min_off} off frames after the takeover"
    if not np.all(np.isfinite(sc.ego_log[: h + 1])):
        return "non-finite bus states before the replay start"
    return None


def perturbed_scenarios(record: ClipRecord, config: ReplayConfig, seed: int) -> list[Scenario]:
    """``config.runs`` copies of the clip's scenario: the first as recorded, the others with
    the bus's initial state and the traffic's desired speeds perturbed (seeded)."""
    sc = record.scenario
    rng = np.random.default_rng(seed)
    out = [sc]
    h = sc.history_steps
    noise = np.asarray(config.ego_noise)
    for _ in range(config.runs - 1):
        d = rng.uniform(-1.0, 1.0, 4) * noise
        scale = 1.0 + rng.uniform(-1.0, 1.0, sc.agents.num_agents) * config.agent_speed_noise
        ego = sc.ego_log.copy()
        ego[h, [EGO_X, EGO_Y, EGO_YAW]] += d[:3]
        ego[h, EGO_V] = max(ego[h, EGO_V] + d[3], 0.0)
        behavior = replace(sc.behavior, desired_speed=sc.behavior.desired_speed * scale)
        out.append(replace(sc, ego_log=ego, behavior=behavior))
    return out


def replay_verdicts(
    records: Sequence[ClipRecord],
    planner: Planner,
    expert: Planner,
    *,
    config: ReplayConfig | None = None,
    seed: int = 0,
    simulator: Simulator | None = None,
) -> list[ReplayVerdict]:
    """The verdict of every clip (same order); clips of the same length replay in one batch.

    ``planner`` is the policy that was deployed; ``expert`` plans alongside for the stall
    rule (it never drives).
    """
    config = config or ReplayConfig()
    sim = simulator or Simulator()
    verdicts: list[ReplayVerdict | None] = [None] * len(records)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, record in enumerate(records):
        why = check_replayable(record, config.mining) or _network_problem(record)
        if why is not None:
            verdicts[i] = unusable(record, why)
            continue
        key = (record.num_frames, record.scenario.history_steps)
        groups.setdefault(key, []).append(i)
    for members in groups.values():
        try:
            outcomes = _replay_group(
                [records[i] for i in members], planner, expert, config, seed, sim
            )
        except Exception as exc:  # a worker must survive any clip: say why instead
            for i in members:
                verdicts[i] = unusable(records[i], f"replay failed: {type(exc).__name__}: {exc}")
            continue
        for i, runs in zip(members, outcomes, strict=True):
            verdicts[i] = verdict_of(records[i], runs, config)
    return [v for v in verdicts if v is not None]


def _network_problem(record: ClipRecord) -> str | None:
    """Why the clip's network cannot be loaded (None when it can). Checked per clip before
    the batching, so that one clip of an unknown network does not fail its whole group."""
    from dtccl.world.catalogue.networks import UnknownNetworkError, load_network

    try:
        load_network(record.scenario.network)
    except UnknownNetworkError as exc:
        return str(exc)  # "unknown network 'x'; valid names: ..."
    return None


def _replay_group(
    records: list[ClipRecord],
    planner: Planner,
    expert: Planner,
    config: ReplayConfig,
    seed: int,
    sim: Simulator,
) -> list[list[RunOutcome]]:
    from dtccl.evaluation import metric_inputs
    from dtccl.metrics import evaluate_run
    from dtccl.world.catalogue.networks import load_network

    scenarios: list[Scenario] = []
    for j, record in enumerate(records):
        scenarios += perturbed_scenarios(record, config, seed + 7919 * j)
    maps = {name: load_network(name) for name in sorted({s.network for s in scenarios})}
    b, t, dt = len(scenarios), scenarios[0].num_frames, scenarios[0].dt
    watcher = SafetyDriven(planner, expert, config.safety, b, t, dt, seed, take_over=False)
    result = sim.rollout(watcher, scenarios, reactive=config.reactive)
    h = result.start_frame
    first = np.full((b, len(REASONS)), -1, dtype=np.int64)  # first frame of each reason
    for bit, name in TRIGGER_NAMES.items():
        fired = (watcher.trigger & bit) != 0  # (B, T)
        first[:, REASONS.index(name)] = np.where(fired.any(1), fired.argmax(1), -1)
    for i, inp in enumerate(metric_inputs(result, maps)):
        score = evaluate_run(inp)
        for r, name in ((0, "no_ego_at_fault_collisions"), (1, "drivable_area_compliance")):
            result_m = score.results[name]
            if result_m.valid and result_m.value == 0.0:
                first[i, r] = h  # the metric does not say when: the replay start
    out: list[list[RunOutcome]] = []
    for j in range(len(records)):
        runs = []
        for r in range(config.runs):
            row = first[j * config.runs + r]
            reasons = tuple(REASONS[k] for k in range(len(REASONS)) if row[k] >= 0)
            when = int(row[row >= 0].min()) if reasons else None
            runs.append(RunOutcome(r, reasons, when))
        out.append(runs)
    return out


def verdict_of(record: ClipRecord, runs: list[RunOutcome], config: ReplayConfig) -> ReplayVerdict:
    """The clip's verdict from its runs: kept when at least ``config.failures_to_keep``
    failed, with the reasons most frequent first (ties in ``REASONS`` order)."""
    failures = sum(o.failed for o in runs)
    counts = Counter(reason for o in runs for reason in o.reasons)
    reasons = tuple(sorted(counts.items(), key=lambda kv: (-kv[1], REASONS.index(kv[0]))))
    kept = failures >= config.failures_to_keep
    verdict = KEPT if kept else CASUAL
    if kept:
        detail = f"planner failed in {failures} of {len(runs)} replays: " + ", ".join(
            f"{name} ({n})" for name, n in reasons
        )
    elif failures:
        detail = f"casual: the planner failed in only {failures} of {len(runs)} replays"
    else:
        detail = f"casual: the planner drove all {len(runs)} replays without a failure"
    return ReplayVerdict(
        clip_id=record.metadata.clip_id,
        verdict=verdict,
        reasons=reasons,
        failures=failures,
        runs=len(runs),
        detail=detail,
        outcomes=tuple(runs),
        trigger_reason=record.metadata.trigger_reason,
    )


__all__ = [
    "CASUAL",
    "KEPT",
    "REASONS",
    "UNUSABLE",
    "ReplayConfig",
    "ReplayVerdict",
    "RunOutcome",
    "check_replayable",
    "perturbed_scenarios",
    "replay_verdicts",
    "verdict_of",
]
