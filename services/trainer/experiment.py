"""The offline experiment: the paper's table (methods and ablations) and the continual loop.

Both run the platform's own functions: hotspot passes and fleet drives (``dtccl.fleet``),
the replay filter and the augmentation (``services.augment``), fine-tuning
(``services.trainer.finetune``) and the gate's harness (``services.gate``).

Data: ``services.trainer.data`` (``prepare_experiment_data``: train clips, validation and
test splits; the table reports the test split).

``paper_table`` fine-tunes every variant (``variants``) from the same π_0 for ``seeds``
seeds: the seed drives the augmentation and the fine-tuning (the clip sets stay fixed, so
the interval measures the training's spread, not the fleet's).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.augment.negatives import NEGATIVE_OPERATORS
from services.gate.harness import (
    DISENGAGEMENT,
    NOMINAL,
    SPLITS,
    PolicyEvaluation,
    evaluate_policy,
)
from services.trainer.data import (
    DataConfig,
    ExperimentData,
    prepare_experiment_data,
    with_train_clips,
)
from services.trainer.finetune import FinetuneConfig, FinetuneError
from services.trainer.naming import Log, quiet
from services.trainer.stats import COLUMNS, mean_ci, relative_gain
from services.trainer.variant_jobs import groups_of, run_groups

# ---------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class Variant:
    """A row of the table: a fine-tuning method with overrides, or the pre-trained policy."""

    name: str
    method: str | None  # None: π_0 itself
    overrides: tuple[tuple[str, Any], ...] = ()
    negative_operators: tuple[str, ...] | None = None
    ablation: bool = False

    def finetune_config(self, base: FinetuneConfig, seed: int) -> FinetuneConfig:
        assert self.method is not None
        return dataclasses.replace(base, method=self.method, seed=seed, **dict(self.overrides))


PRETRAINED = Variant("pretrained-il", None)
METHOD_VARIANTS = (
    PRETRAINED,
    Variant("direct-il", "direct-il"),
    Variant("augmented-il", "augmented-il"),
    Variant("dtccl", "dtccl"),
)
ABLATION_VARIANTS = (
    Variant("dtccl w/o L_stab", "dtccl", (("w3", 0.0), ("stab_l2", 0.0)), ablation=True),
    Variant("dtccl w/o negatives", "dtccl", (("w2", 0.0),), ablation=True),
    *(Variant(f"dtccl, {op} only", "dtccl", (), (op,), ablation=True) for op in NEGATIVE_OPERATORS),
)


def variants(ablations: bool = True) -> tuple[Variant, ...]:
    return METHOD_VARIANTS + (ABLATION_VARIANTS if ablations else ())


@dataclass(frozen=True)
class PaperTableConfig:
    data: DataConfig = field(default_factory=DataConfig)
    seeds: int = 3
    finetune: FinetuneConfig = field(default_factory=lambda: FinetuneConfig(steps=200))
    ablations: bool = True
    case_studies: bool = True
    reactive: bool = True

    only: tuple[str, ...] = ()  # variant names to run (besides pretrained-il); () = all
    # Worker processes for the fine-tuning runs (services/trainer/variant_jobs.py); the
    # figures are the same for any number.
    jobs: int = 1
    # Train on a seeded sample of this many of the kept train clips (None: all of them): a
    # small round, like one a few buses bring in (docs/RESULTS.md, "A small round").
    train_clips: int | None = None

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"PaperTableConfig.seeds must be >= 1, got {self.seeds}")
        if self.jobs < 1:
            raise ValueError(f"PaperTableConfig.jobs must be >= 1, got {self.jobs}")
        if self.train_clips is not None and self.train_clips < 1:
            raise ValueError(f"PaperTableConfig.train_clips must be >= 1, got {self.train_clips}")
        known = [v.name for v in variants(True)]
        unknown = [n for n in self.only if n not in known]
        if unknown:
            raise ValueError(f"PaperTableConfig.only: unknown variant(s) {unknown}; known {known}")

    def selected(self) -> tuple[Variant, ...]:
        """The variants to run: pretrained-il first, then ``only`` (default: every one)."""
        if not self.only:
            return variants(self.ablations)
        return (PRETRAINED, *(v for v in variants(True) if v.name in self.only))


def quick_finetune() -> FinetuneConfig:
    return FinetuneConfig(steps=3, batch_size=8, min_triplets=1)


# ---------------------------------------------------------------------------------------------
# The paper's table


@dataclass(frozen=True)
class RunRecord:
    """One (variant, seed): its evaluation, or why it has none."""

    variant: str
    seed: int
    evaluation: PolicyEvaluation | None
    error: str | None = None
    triplets: int = 0
    finetune: dict[str, Any] | None = None
    candidate: str | None = None


def paper_table(
    policy_dir: str | Path,
    config: PaperTableConfig,
    out_dir: str | Path,
    *,
    progress: bool = False,
    log: Log = quiet,
    command: str = "",
    work_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Run the experiment (``work_dir``, default ``OUT/work``: the data, reused when its
    configuration matches); writes ``OUT/paper-table.json``, ``paper-table.md``,
    ``paper-table.png``, the loss curves and the case studies; returns the JSON document."""
    from dtccl.planners.learned.planner import LearnedPlanner

    out = Path(out_dir)
    work = Path(work_dir) if work_dir is not None else out / "work"
    work.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "runs"
    t0 = time.perf_counter()
    data = prepare_experiment_data(
        policy_dir, config.data, work, progress=progress, log=log, jobs=config.jobs
    )
    data = with_train_clips(data, config.train_clips, config.data.seed)
    if not data.test.disengagement:
        raise FinetuneError(
            "paper-table: the test split has no disengagement scene (no kept clip and no "
            "generated hotspot scene: more test passes or test_generated_per_kind?)"
        )
    t = time.perf_counter()
    base_eval = evaluate_policy(
        LearnedPlanner.from_checkpoint(policy_dir), data.sets, reactive=config.reactive
    )
    log(f"pre-trained evaluated ({time.perf_counter() - t:.0f} s)")
    # π_0 is evaluated once: it has no training seed (its row has no interval).
    runs: list[RunRecord] = [RunRecord(PRETRAINED.name, 0, base_eval)]
    loss_curves: dict[str, list[dict[str, Any]]] = {}
    rows = [v for v in config.selected() if v.method is not None]
    groups = groups_of(rows, config.seeds)
    if config.jobs > 1:
        log(f"fine-tuning runs: {len(groups)} groups in {config.jobs} worker processes")
    outcomes = run_groups(
        groups, jobs=config.jobs, policy_dir=policy_dir, data=data, data_config=config.data,
        train_clips=config.train_clips,
        work=work, finetune_base=config.finetune, runs_dir=runs_dir, reactive=config.reactive,
        command=command, log=log,
    )  # fmt: skip
    row_index = {v.name: i for i, v in enumerate(rows)}  # the table's order: seed, then row
    done = (r for o in outcomes for r in o.runs)
    runs.extend(sorted(done, key=lambda r: (r.seed, row_index[r.variant])))
    for g, o in zip(groups, outcomes, strict=True):
        if g.seed == 0:
            loss_curves.update(o.losses)
    doc = _table_doc(config, data, runs, base_eval, policy_dir, command)
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    from services.trainer import report

    doc["figures"] = report.write_all(doc, runs, loss_curves, data, out, config, policy_dir)
    (out / "paper-table.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "paper-table.md").write_text(report.markdown(doc) + "\n")
    return doc


def _table_doc(
    config: PaperTableConfig,
    data: ExperimentData,
    runs: Sequence[RunRecord],
    base_eval: PolicyEvaluation,
    policy_dir: str | Path,
    command: str,
) -> dict[str, Any]:
    import platform

    names = [v.name for v in config.selected()]
    table: dict[str, Any] = {}
    for name in names:
        mine = [r for r in runs if r.variant == name]
        done = [r for r in mine if r.evaluation is not None]
        row: dict[str, Any] = {
            "ablation": any(v.ablation for v in variants(True) if v.name == name),
            "seeds": len(mine),
            "failed": [{"seed": r.seed, "error": r.error} for r in mine if r.evaluation is None],
            "triplets": [r.triplets for r in mine],
        }
        for split in SPLITS:
            row[split] = {
                metric: mean_ci(
                    [r.evaluation.means()[split].get(metric) for r in done]  # type: ignore[union-attr]
                )
                for _, metric in COLUMNS
            }
            row[split]["collision_scenes"] = mean_ci(
                [r.evaluation.collisions[split] for r in done]  # type: ignore[union-attr]
            )
            kinds = sorted({k for r in done for k in r.evaluation.tables[split]["groups"]})  # type: ignore[union-attr]
            row[split]["kinds"] = {
                k: mean_ci(
                    [
                        r.evaluation.tables[split]["groups"].get(k, {}).get("mean", {}).get("score")  # type: ignore[union-attr]
                        for r in done
                    ]
                )["mean"]
                for k in kinds
            }
        table[name] = row

    def score(name: str, split: str) -> float | None:
        return table.get(name, {}).get(split, {}).get("score", {}).get("mean")

    headline = {
        "dtccl_vs_pretrained_pct": relative_gain(
            score("dtccl", DISENGAGEMENT), score("pretrained-il", DISENGAGEMENT)
        ),
        "dtccl_vs_direct_il_pct": relative_gain(
            score("dtccl", DISENGAGEMENT), score("direct-il", DISENGAGEMENT)
        ),
        "dtccl_nominal_drop_points": (
            None
            if score("dtccl", NOMINAL) is None
            else 100 * (score("pretrained-il", NOMINAL) - score("dtccl", NOMINAL))  # type: ignore[operator]
        ),
        "paper": {"dtccl_vs_pretrained_pct": 56.0, "dtccl_vs_direct_il_pct": 35.0},
    }
    return {
        "experiment": "paper-table",
        "command": command,
        "machine": f"{platform.machine()} {platform.system()}, {_cpus()} CPU(s)",
        "config": {
            "data": dataclasses.asdict(config.data),
            "seeds": config.seeds,
            "finetune": config.finetune.to_dict(),
            "ablations": config.ablations,
            "only": list(config.only),
            "train_clips": config.train_clips,
            "reactive": config.reactive,
        },
        "data": data.summary,
        "columns": [{"column": c, "metric": m} for c, m in COLUMNS],
        "table": table,
        "headline": headline,
        "per_scene": {
            "disengagement_ids": list(data.sets.disengagement_ids),
            "pretrained-il": {s: list(base_eval.scores[s]) for s in SPLITS},
        },
    }


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


__all__ = [
    "ABLATION_VARIANTS",
    "METHOD_VARIANTS",
    "PRETRAINED",
    "PaperTableConfig",
    "RunRecord",
    "Variant",
    "paper_table",
    "quick_finetune",
    "variants",
]
