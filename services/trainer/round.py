"""One round of the continual loop, offline: clips → replay filter → augment → update → gate.

``run_update`` takes the disengagement clips that π_t produced and ends with the policy the
fleet should run next: the candidate π_{t+1} if the gate promotes it, else π_t, and always a
reason. Every way a round can fail (no clips, none kept by the replay filter, too few
triplets, a diverging loss, a NaN-weight candidate, a gate rejection) ends the round with
π_t deployed and a one-line ``reason``; nothing half-written is left as a candidate.

The stages are also public (``filter_clips``, ``build_triplets``) because the offline
experiment (``services/trainer/experiment.py``) runs them once and fine-tunes several
methods from the same triplets.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dtccl.clips.record import ClipRecord
from services.augment.pipeline import AugmentConfig, config_for_policy
from services.augment.replay_filter import KEPT, ReplayConfig, ReplayVerdict
from services.augment.triplets import TripletBatch
from services.gate.harness import EvalSets, GateOutcome, PolicyEvaluation, gate
from services.gate.rules import GateConfig
from services.trainer.finetune import FinetuneConfig, FinetuneError, finetune


@dataclass(frozen=True)
class RoundConfig:
    """How a round updates and judges: the fine-tuning (method, budget, weights), the replay
    filter, the augmentation (``negative_operators``: None = every operator; ``stride``),
    the gate, and the minimum of kept clips to try at all."""

    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    negative_operators: tuple[str, ...] | None = None
    stride: int = 5
    min_kept_clips: int = 1
    reactive: bool = True

    def __post_init__(self) -> None:
        if self.min_kept_clips < 1:
            raise ValueError(f"RoundConfig.min_kept_clips must be >= 1, got {self.min_kept_clips}")


@dataclass(frozen=True)
class FilterResult:
    kept: tuple[ClipRecord, ...]
    verdicts: tuple[ReplayVerdict, ...]

    def counts(self) -> dict[str, int]:
        out = {"kept": 0, "casual": 0, "unusable": 0}
        for v in self.verdicts:
            out[v.verdict] = out.get(v.verdict, 0) + 1
        return out


def filter_clips(
    records: Sequence[ClipRecord],
    policy_dir: str | Path,
    config: ReplayConfig | None = None,
    *,
    seed: int = 0,
) -> FilterResult:
    """Replay every clip with the policy that drove it; keep the planner's real failures."""
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.augment.replay_filter import replay_verdicts

    if not records:
        return FilterResult((), ())
    planner = LearnedPlanner.from_checkpoint(policy_dir)
    verdicts = replay_verdicts(records, planner, ExpertPlanner(), config=config, seed=seed)
    kept = tuple(r for r, v in zip(records, verdicts, strict=True) if v.verdict == KEPT)
    return FilterResult(kept, tuple(verdicts))


def augment_config(
    policy_dir: str | Path, negative_operators: Sequence[str] | None = None, stride: int = 5
) -> AugmentConfig:
    """The augmentation for ``policy_dir``'s features, optionally with only some negatives."""
    cfg = config_for_policy(policy_dir, stride=stride)
    if negative_operators is not None:
        cfg = dataclasses.replace(
            cfg, negative=dataclasses.replace(cfg.negative, operators=tuple(negative_operators))
        )
    return cfg


def build_triplets(
    kept: Sequence[ClipRecord],
    policy_dir: str | Path,
    *,
    seed: int = 0,
    negative_operators: Sequence[str] | None = None,
    stride: int = 5,
) -> TripletBatch:
    """Triplets of every usable frame of the kept clips (an empty batch when there are none)."""
    from services.augment.pipeline import augment_clips

    cfg = augment_config(policy_dir, negative_operators, stride)
    return augment_clips(list(kept), cfg, seed).batch


@dataclass(frozen=True)
class RoundResult:
    """What a round did and which policy the fleet runs next (``deployed``)."""

    incumbent: str
    deployed: str
    promoted: bool
    reason: str
    clips: int
    filter_counts: dict[str, int]
    triplets: int
    gate: GateOutcome | None = None
    finetune: dict[str, Any] | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "incumbent": self.incumbent,
            "deployed": self.deployed,
            "promoted": self.promoted,
            "reason": self.reason,
            "clips": self.clips,
            "filter": self.filter_counts,
            "triplets": self.triplets,
            "gate": self.gate.as_dict() if self.gate else None,
            "finetune": self.finetune,
            "seconds": {k: round(v, 2) for k, v in self.seconds.items()},
        }


def run_update(
    records: Sequence[ClipRecord],
    policy_dir: str | Path,
    incumbent: PolicyEvaluation,
    sets: EvalSets,
    replay_data: Sequence[str | Path],
    work_dir: str | Path,
    config: RoundConfig | None = None,
    *,
    seed: int = 0,
) -> RoundResult:
    """Filter, augment, fine-tune π_t (``policy_dir``) and gate the candidate.

    ``incumbent``: π_t's evaluation on ``sets``; ``replay_data``: pretraining dataset dirs
    (the replay buffer); ``work_dir``: where the shard and the candidate go (must be empty or
    absent). Never raises for a bad round: the result's ``reason`` says what stopped it.
    """
    config = config or RoundConfig()
    work = Path(work_dir)
    seconds: dict[str, float] = {}
    policy = str(policy_dir)

    def stop(reason: str, counts: dict[str, int], triplets: int = 0, **kw: Any) -> RoundResult:
        return RoundResult(
            policy, policy, False, reason, len(records), counts, triplets, seconds=seconds, **kw
        )

    t = time.perf_counter()
    filtered = filter_clips(records, policy_dir, config.replay, seed=seed)
    seconds["filter"] = time.perf_counter() - t
    counts = filtered.counts()
    if len(filtered.kept) < config.min_kept_clips:
        why = "no disengagement clips" if not records else (
            f"{len(filtered.kept)} of {len(records)} clips kept by the replay filter, "
            f"the round needs {config.min_kept_clips}"
        )  # fmt: skip
        return stop(f"retained: {why}", counts)

    t = time.perf_counter()
    batch = build_triplets(
        filtered.kept, policy_dir, seed=seed,
        negative_operators=config.negative_operators, stride=config.stride,
    )  # fmt: skip
    seconds["augment"] = time.perf_counter() - t
    if len(batch) < config.finetune.min_triplets:
        return stop(
            f"retained: {len(batch)} triplet(s) from {len(filtered.kept)} kept clip(s), "
            f"fine-tuning needs {config.finetune.min_triplets}",
            counts,
            len(batch),
        )
    from services.augment.triplets import write_shard

    shard = write_shard(batch, work / "triplets.safetensors")
    t = time.perf_counter()
    try:
        result = finetune(policy_dir, [shard], replay_data, work / "finetune", config.finetune)
    except (FinetuneError, FloatingPointError) as exc:
        seconds["finetune"] = time.perf_counter() - t
        return stop(f"retained: fine-tuning stopped: {exc}", counts, len(batch))
    seconds["finetune"] = time.perf_counter() - t
    ft = {
        "method": result.metrics["method"],
        "final": result.metrics["final"],
        "seconds": result.metrics["seconds"],
        "candidate": str(result.candidate),
    }
    t = time.perf_counter()
    outcome = gate(result.candidate, incumbent, sets, config.gate, reactive=config.reactive)
    seconds["gate"] = time.perf_counter() - t
    deployed = str(result.candidate) if outcome.decision.promote else policy
    return RoundResult(
        policy, deployed, outcome.decision.promote, outcome.decision.reason, len(records),
        counts, len(batch), outcome, ft, seconds,
    )  # fmt: skip


__all__ = [
    "FilterResult",
    "RoundConfig",
    "RoundResult",
    "augment_config",
    "build_triplets",
    "filter_clips",
    "run_update",
]
