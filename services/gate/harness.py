"""The gate's evaluation harness: a policy closed loop on the held-out sets, and the verdict.

Two held-out sets (``EvalSets``):

- **disengagement**: the scenes of clips the fleet recorded on *other passes* than the ones
  training used, each replayed from its clip's replay start (2 s of history, then the
  planner drives where the failed planner drove before the human took over; the clip's
  scenario is exactly that, see docs/CLIPS.md);
- **nominal**: generated nominal scenes of the routes (forgetting).

``evaluate_policy`` runs a planner on both (reactive traffic by default, as on the road),
scores every run with the nuPlan-style metrics and keeps per-scenario scores as well as the
``aggregate`` tables, so that callers can compare policies scene by scene. Per scene it also
keeps whether the bus caused a collision and the **would-be takeovers**: the fleet's safety
driver (``dtccl.fleet.safety_driver``, its trigger rules and state machine) rides along in
shadow and counts how often it would have taken the wheel; the planner drives on regardless,
so the scores are those of the plain closed loop. Given an
``EvaluationCache`` (eval_cache.py) it reuses a policy's figures on a split it drove before.
``gate`` checks a candidate checkpoint (finite weights first: a NaN-weight candidate never
drives), evaluates it and applies ``rules.decide`` against the incumbent's evaluation.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import ClipRecord
from dtccl.evaluation import evaluate_planner
from dtccl.metrics.score import ScenarioScore, aggregate
from dtccl.sim.planner_interface import Planner
from dtccl.world.scenes.types import Scenario
from services.gate.eval_cache import EvaluationCache, SplitKey
from services.gate.rules import GateCheck, GateConfig, GateDecision, decide

DISENGAGEMENT = "disengagement"
NOMINAL = "nominal"
SPLITS = (DISENGAGEMENT, NOMINAL)


@dataclass(frozen=True)
class EvalSets:
    """The held-out scenes; ``disengagement_ids`` names the clip of each disengagement scene."""

    disengagement: tuple[Scenario, ...]
    nominal: tuple[Scenario, ...]
    disengagement_ids: tuple[str, ...] = ()
    # Optional per-scene labels, in set order (empty: none): where a scene comes from
    # (``clip`` / ``generated``) and its id (a clip id, or the generated scene's id).
    sources: dict[str, tuple[str, ...]] = field(default_factory=dict)
    ids: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.disengagement_ids and len(self.disengagement_ids) != len(self.disengagement):
            raise ValueError("EvalSets: one disengagement id per disengagement scene")
        for label, per_split in (("sources", self.sources), ("ids", self.ids)):
            for split, values in per_split.items():
                if split not in SPLITS:
                    raise ValueError(f"EvalSets.{label}: unknown split {split!r}")
                if len(values) != len(getattr(self, split)):
                    raise ValueError(
                        f"EvalSets.{label}[{split!r}]: {len(values)} labels for "
                        f"{len(getattr(self, split))} scenes"
                    )

    def split(self, name: str) -> tuple[Scenario, ...]:
        if name not in SPLITS:
            raise KeyError(f"unknown split {name!r}; splits {SPLITS}")
        return getattr(self, name)

    def summary(self) -> dict[str, Any]:
        return {
            s: {
                "scenarios": len(self.split(s)),
                "kinds": dict(sorted(_count(sc.kind for sc in self.split(s)).items())),
            }
            for s in SPLITS
        }


def _count(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


def disengagement_scenarios(records: Sequence[ClipRecord]) -> list[Scenario]:
    """The scene of every clip, from its replay start (the clip's own scenario)."""
    return [r.scenario for r in records]


@dataclass(frozen=True)
class PolicyEvaluation:
    """A policy's closed-loop figures per split.

    ``tables[split]``: ``aggregate`` output (``mean`` over all scenes, ``groups`` per
    scenario kind; values in [0, 1]); ``scores[split]``: the composite score of each scene,
    in the set's order; ``collisions[split]``: scenes with an at-fault collision;
    ``at_fault[split]`` / ``takeovers[split]``: per scene in the set's order, whether it had
    an at-fault collision and how often the safety driver would have taken over.
    """

    tables: dict[str, dict[str, Any]]
    scores: dict[str, tuple[float, ...]]
    collisions: dict[str, int] = field(default_factory=dict)
    cached: tuple[str, ...] = ()  # splits whose figures came from an ``EvaluationCache``
    at_fault: dict[str, tuple[bool, ...]] = field(default_factory=dict)
    takeovers: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def takeovers_per_scene(self, split: str) -> float | None:
        """Mean would-be takeovers per scene on ``split`` (None: not counted)."""
        counts = self.takeovers.get(split, ())
        return sum(counts) / len(counts) if counts else None

    def means(self) -> dict[str, dict[str, Any]]:
        """``{split: mean table}``: what ``rules.decide`` reads."""
        return {s: dict(t["mean"]) for s, t in self.tables.items()}

    def as_dict(self) -> dict[str, Any]:
        return {
            s: {
                "num_scenarios": t["num_scenarios"],
                "mean": t["mean"],
                "kinds": {k: g["mean"].get("score") for k, g in t["groups"].items()},
                "collisions": self.collisions.get(s, 0),
                "takeovers_per_scene": self.takeovers_per_scene(s),
            }
            for s, t in self.tables.items()
        }


def run_split(
    planner: Planner,
    scenarios: Sequence[Scenario],
    *,
    reactive: bool = True,
    batch_size: int = 64,
) -> list[ScenarioScore]:
    """Scores of ``planner`` on ``scenarios`` in their order; scenes of different lengths or
    history (clips end with their scene) run in separate batches."""
    return run_split_watched(planner, scenarios, reactive=reactive, batch_size=batch_size)[0]


def run_split_watched(
    planner: Planner,
    scenarios: Sequence[Scenario],
    *,
    reactive: bool = True,
    batch_size: int = 64,
    watch: bool = False,
) -> tuple[list[ScenarioScore], list[int]]:
    """``run_split``, and with ``watch`` the would-be takeovers of each scene (``TakeoverWatch``;
    the same batches, so the same scores)."""
    from services.gate.takeovers import TakeoverWatch

    groups: dict[tuple[int, int], list[int]] = {}
    for i, sc in enumerate(scenarios):
        groups.setdefault((sc.num_frames, sc.history_steps), []).append(i)
    out: list[ScenarioScore | None] = [None] * len(scenarios)
    takeovers = [0] * len(scenarios)
    for members in groups.values():
        # The batches evaluate_planner would cut, one at a time, so a watch sees one rollout.
        for start in range(0, len(members), batch_size):
            chunk = members[start : start + batch_size]
            seat: Planner = TakeoverWatch(planner, len(chunk)) if watch else planner
            report = evaluate_planner(
                seat, [scenarios[i] for i in chunk], reactive=reactive, batch_size=len(chunk)
            )
            for j, (i, score) in enumerate(zip(chunk, report.scores, strict=True)):
                out[i] = score
                if isinstance(seat, TakeoverWatch):
                    takeovers[i] = int(seat.takeovers[j])
    return [s for s in out if s is not None], takeovers


@dataclass(frozen=True)
class SplitEvaluation:
    """A policy's figures on one split: ``aggregate`` table, composite score per scene (in
    the set's order, NaN where invalid), scenes with an at-fault collision; per scene in the
    set's order, ``at_fault`` (an at-fault collision) and ``takeovers`` (would-be takeovers
    of the safety driver)."""

    table: dict[str, Any]
    scores: tuple[float, ...]
    collisions: int
    at_fault: tuple[bool, ...] = ()
    takeovers: tuple[int, ...] = ()


def evaluate_split(
    planner: Planner, scenes: Sequence[Scenario], *, reactive: bool = True, batch_size: int = 64
) -> SplitEvaluation:
    """``planner`` closed loop on ``scenes``, scored, with the safety driver watching."""
    sc, takeovers = run_split_watched(
        planner, scenes, reactive=reactive, batch_size=batch_size, watch=True
    )
    at_fault = tuple(
        bool(
            s.results["no_ego_at_fault_collisions"].valid
            and s.results["no_ego_at_fault_collisions"].value < 1.0
        )
        for s in sc
    )
    return SplitEvaluation(
        aggregate(sc, groups=[s.kind for s in scenes]),
        tuple(float(s.score) if s.valid else math.nan for s in sc),
        sum(at_fault),
        at_fault,
        tuple(takeovers),
    )


def evaluate_policy(
    planner: Planner,
    sets: EvalSets,
    *,
    reactive: bool = True,
    batch_size: int = 64,
    cache: EvaluationCache | None = None,
    policy_key: str | None = None,
) -> PolicyEvaluation:
    """``planner`` closed loop on both held-out sets. With a ``cache`` and the policy's
    artifact sha256 as ``policy_key``, a split this policy was evaluated on before (the same
    scenes, bit for bit) is taken from the cache; ``cached`` names those splits."""
    if cache is not None and not policy_key:
        raise ValueError("evaluate_policy: a cache needs the policy's key (its artifact sha256)")
    tables, scores, collisions, cached = {}, {}, {}, []
    at_fault: dict[str, tuple[bool, ...]] = {}
    takeovers: dict[str, tuple[int, ...]] = {}
    for split in SPLITS:
        scenes = sets.split(split)
        if not scenes:
            raise ValueError(f"evaluate_policy: the {split} set is empty")
        key = found = None
        if cache is not None and policy_key:
            key = _split_key(policy_key, scenes, reactive, batch_size)
            found = cache.get(key)
        if found is None:
            found = evaluate_split(planner, scenes, reactive=reactive, batch_size=batch_size)
            if cache is not None and key is not None:
                cache.put(key, found)
        else:
            cached.append(split)
        # a copy: what a caller does to its tables must not reach the cached ones
        tables[split], scores[split] = copy.deepcopy(found.table), found.scores
        collisions[split] = found.collisions
        at_fault[split], takeovers[split] = found.at_fault, found.takeovers
    return PolicyEvaluation(tables, scores, collisions, tuple(cached), at_fault, takeovers)


def _split_key(policy: str, scenes: Sequence[Scenario], reactive: bool, batch: int) -> SplitKey:
    import torch

    from dtccl.world.digest import set_digest

    return SplitKey(policy, set_digest(scenes), reactive, batch, torch.get_num_threads())


def nonfinite_weights(policy_dir: str | Path) -> list[str]:
    """Names of the checkpoint's tensors that hold NaN or inf (empty: all finite)."""
    from safetensors.numpy import load_file

    from dtccl.planners.learned.checkpoint import WEIGHTS_FILE

    path = Path(policy_dir) / WEIGHTS_FILE
    tensors = load_file(str(path))
    return sorted(k for k, v in tensors.items() if not np.all(np.isfinite(v)))


@dataclass(frozen=True)
class GateOutcome:
    """The decision, the candidate's figures (None when it was not evaluated) and why."""

    decision: GateDecision
    candidate: PolicyEvaluation | None

    def as_dict(self) -> dict[str, Any]:
        return {
            **self.decision.as_dict(),
            "candidate": self.candidate.as_dict() if self.candidate else None,
        }


def rejected(reason: str) -> GateDecision:
    """A decision for a candidate that could not be judged at all."""
    return GateDecision(False, (GateCheck("valid", False, None, None, reason),), reason)


def gate(
    candidate_dir: str | Path,
    incumbent: PolicyEvaluation,
    sets: EvalSets,
    config: GateConfig | None = None,
    *,
    reactive: bool = True,
    cache: EvaluationCache | None = None,
    policy_key: str | None = None,
) -> GateOutcome:
    """Judge the checkpoint at ``candidate_dir`` against ``incumbent`` (already evaluated on
    the same ``sets``); never raises for a bad candidate: the decision says why. ``cache`` /
    ``policy_key`` (the candidate's artifact sha256): as in ``evaluate_policy``."""
    from dtccl.planners.learned.checkpoint import CheckpointError
    from dtccl.planners.learned.planner import LearnedPlanner

    try:
        bad = nonfinite_weights(candidate_dir)
    except (OSError, ValueError) as exc:
        return GateOutcome(rejected(f"rejected: candidate unreadable: {exc}"), None)
    if bad:
        shown = ", ".join(bad[:3]) + (" ..." if len(bad) > 3 else "")
        return GateOutcome(
            rejected(f"rejected: non-finite weights in {len(bad)} tensor(s) ({shown})"), None
        )
    try:
        planner = LearnedPlanner.from_checkpoint(candidate_dir)
    except (CheckpointError, OSError, ValueError) as exc:
        return GateOutcome(rejected(f"rejected: candidate does not load: {exc}"), None)
    evaluation = evaluate_policy(
        planner, sets, reactive=reactive, cache=cache, policy_key=policy_key
    )
    return GateOutcome(decide(evaluation.means(), incumbent.means(), config), evaluation)


__all__ = [
    "DISENGAGEMENT",
    "NOMINAL",
    "SPLITS",
    "EvalSets",
    "GateOutcome",
    "PolicyEvaluation",
    "SplitEvaluation",
    "disengagement_scenarios",
    "evaluate_policy",
    "evaluate_split",
    "gate",
    "nonfinite_weights",
    "rejected",
    "run_split",
    "run_split_watched",
]
