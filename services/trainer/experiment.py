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
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.atomic import write_json_atomic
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
    scene_infos,
    with_train_clips,
)
from services.trainer.finetune import FinetuneConfig, FinetuneError
from services.trainer.naming import Log, quiet
from services.trainer.stats import COLUMNS, mean_ci, relative_gain
from services.trainer.variant_jobs import RunRecord, groups_of, run_groups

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
# The paper's baselines imitate without L_stab; "direct-il + L_stab" gets the contrastive
# methods' stability term, so that DTCCL's gain over it is not the stability term's.
METHOD_VARIANTS = (
    PRETRAINED,
    Variant("direct-il", "direct-il", (("w3", 0.0),)),
    Variant("direct-il + L_stab", "direct-il", (("w3", 1.0),)),
    Variant("augmented-il", "augmented-il", (("w3", 0.0),)),
    Variant("dtccl", "dtccl"),
    Variant("dtccl-plus", "dtccl-plus"),
)
# The contrastive term's own contribution (the primary endpoints) needs the full seeds.
PRIMARY_ABLATIONS = (
    Variant("dtccl w2=0", "dtccl", (("w2", 0.0),), ablation=True),
    Variant("dtccl-plus w/o L_CL", "dtccl-plus", (("w2", 0.0),), ablation=True),
)
ABLATION_VARIANTS = (
    *PRIMARY_ABLATIONS,
    Variant("dtccl-plus w/o L_stab", "dtccl-plus", (("w3", 0.0), ("stab_l2", 0.0)), ablation=True),
    Variant(
        "dtccl-plus w/o negatives",
        "dtccl-plus",
        (("w2", 0.0), ("negative_imitation", False)),
        ablation=True,
    ),
    *(
        Variant(f"dtccl-plus, {op} only", "dtccl-plus", (), (op,), ablation=True)
        for op in NEGATIVE_OPERATORS
    ),
)
SELECT_ON = ("validation",)  # the only split a choice may be made on


def variants(ablations: bool = True) -> tuple[Variant, ...]:
    return METHOD_VARIANTS + (ABLATION_VARIANTS if ablations else ())


@dataclass(frozen=True)
class PaperTableConfig:
    """The experiment. ``seeds``: training seeds of the methods and the primary ablations;
    ``ablation_seeds``: of the other ablations (None: ``seeds``); ``augment_draws``: the
    augmentation is drawn this many times per seed (other operators, perturbations and
    dropouts each time: a fresh draw per epoch of a run, on average); ``select_points``:
    checkpoints of each run judged by the gate's rules on the validation split
    (``select_on``: nothing else is accepted), the best eligible one is the candidate (0:
    the last); ``distill_samples``: π_0's own closed-loop nominal states for ``L_stab`` (0:
    the replayed samples); ``resamples``: of the paired bootstrap."""

    data: DataConfig = field(default_factory=DataConfig)
    seeds: int = 5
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
    ablation_seeds: int | None = 3
    augment_draws: int = 2
    select_points: int = 2
    select_on: str = "validation"
    distill_samples: int = 1500
    resamples: int = 10000

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"PaperTableConfig.seeds must be >= 1, got {self.seeds}")
        if self.jobs < 1:
            raise ValueError(f"PaperTableConfig.jobs must be >= 1, got {self.jobs}")
        if self.train_clips is not None and self.train_clips < 1:
            raise ValueError(f"PaperTableConfig.train_clips must be >= 1, got {self.train_clips}")
        if self.select_on not in SELECT_ON:
            raise ValueError(
                f"PaperTableConfig.select_on = {self.select_on!r}: checkpoints and settings are "
                f"chosen on {SELECT_ON} only, never on the test split it reports"
            )
        for name in ("augment_draws", "resamples"):
            if getattr(self, name) < 1:
                raise ValueError(f"PaperTableConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("select_points", "distill_samples"):
            if getattr(self, name) < 0:
                raise ValueError(f"PaperTableConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.ablation_seeds is not None and self.ablation_seeds < 1:
            raise ValueError("PaperTableConfig.ablation_seeds must be >= 1 or None")
        known = [v.name for v in variants(True)]
        unknown = [n for n in self.only if n not in known]
        if unknown:
            raise ValueError(f"PaperTableConfig.only: unknown variant(s) {unknown}; known {known}")

    def selected(self) -> tuple[Variant, ...]:
        """The variants to run: pretrained-il first, then ``only`` (default: every one)."""
        if not self.only:
            return variants(self.ablations)
        return (PRETRAINED, *(v for v in variants(True) if v.name in self.only))

    def seeds_for(self, variant: Variant) -> int:
        """Training seeds of ``variant``: the full count for the methods and the primary
        ablations, ``ablation_seeds`` for the others."""
        if not variant.ablation or variant in PRIMARY_ABLATIONS or self.ablation_seeds is None:
            return self.seeds
        return min(self.seeds, self.ablation_seeds)

    def select_every(self) -> int:
        """``FinetuneConfig.select_every`` for ``select_points`` checkpoints of a full run."""
        if self.select_points == 0:
            return 0
        return max(1, self.finetune.steps // self.select_points)


def quick_finetune() -> FinetuneConfig:
    return FinetuneConfig(steps=3, batch_size=8, min_triplets=1)


# ---------------------------------------------------------------------------------------------
# The paper's table


def build_distill_data(policy_dir: str | Path, work: Path, samples: int, seed: int) -> Path:
    """π_0's own closed-loop states on nominal scenes (the policy drives, DAgger's recorder
    keeps the features): what ``L_stab`` distils on, so that the update keeps π_0's answers
    where π_0 itself goes, not only where the expert went."""
    from dtccl.imitation.dagger import build_dagger_dataset
    from dtccl.imitation.dataset import DatasetConfig
    from dtccl.planners.learned.checkpoint import load_checkpoint

    _, features, model, _ = load_checkpoint(policy_dir)
    out = work / "distill-data"
    config = DatasetConfig(
        samples=samples, seed=seed, hotspot_fraction=0.0, frame_stride=4, scenarios_per_shard=8
    )
    build_dagger_dataset(out, policy_dir, config, features, model)
    return out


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
    ``paper-table.png``, the paired comparisons, the loss curves and the case studies;
    returns the JSON document."""
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.trainer.stats import paired_comparisons, standard_endpoints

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
    distill_dir = None
    if config.distill_samples:
        t = time.perf_counter()
        # Its own seed, apart from every data split's (scenes of the training side).
        seed = int(np.random.SeedSequence([config.data.seed, 17]).generate_state(1)[0] % 2**31)
        distill_dir = build_distill_data(policy_dir, work, config.distill_samples, seed)
        took = time.perf_counter() - t
        log(f"distillation states of pi_0: {config.distill_samples} ({took:.0f} s)")
    t = time.perf_counter()
    planner = LearnedPlanner.from_checkpoint(policy_dir)
    base_eval = evaluate_policy(planner, data.test, reactive=config.reactive)
    base_val = evaluate_policy(planner, data.validation, reactive=config.reactive)
    log(f"pre-trained evaluated ({time.perf_counter() - t:.0f} s)")
    # π_0 is evaluated once: it has no training seed (its row has no interval).
    runs: list[RunRecord] = [RunRecord(PRETRAINED.name, 0, base_eval, validation=base_val)]
    loss_curves: dict[str, list[dict[str, Any]]] = {}
    rows = [v for v in config.selected() if v.method is not None]
    groups = groups_of(rows, config.seeds, config.seeds_for)
    if config.jobs > 1:
        log(f"fine-tuning runs: {len(groups)} groups in {config.jobs} worker processes")
    base = dataclasses.replace(config.finetune, select_every=config.select_every())
    outcomes = run_groups(
        groups, jobs=config.jobs, policy_dir=policy_dir, data=data, data_config=config.data,
        train_clips=config.train_clips,
        work=work, finetune_base=base, runs_dir=runs_dir, reactive=config.reactive,
        command=command, log=log, draws=config.augment_draws, distill_dir=distill_dir,
        base_validation=base_val,
    )  # fmt: skip
    row_index = {v.name: i for i, v in enumerate(rows)}  # the table's order: seed, then row
    done = (r for o in outcomes for r in o.runs)
    runs.extend(sorted(done, key=lambda r: (r.seed, row_index[r.variant])))
    for g, o in zip(groups, outcomes, strict=True):
        if g.seed == 0:
            loss_curves.update(o.losses)
    doc = _table_doc(config, data, runs, base_eval, policy_dir, command)
    t = time.perf_counter()
    doc["paired"] = paired_comparisons(
        doc, endpoints=standard_endpoints(doc["per_scene"]["runs"]),
        resamples=config.resamples, seed=config.data.seed,
    )  # fmt: skip
    log(f"paired comparisons ({time.perf_counter() - t:.0f} s)")
    doc["headline"].update(_paired_headline(doc["paired"]))
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    from services.trainer import report

    doc["figures"] = report.write_all(doc, runs, loss_curves, data, out, config, policy_dir)
    write_json_atomic(out / "paper-table.json", doc)
    (out / "paper-table.md").write_text(report.markdown(doc) + "\n")
    return doc


def _evaluation_cells(ev: PolicyEvaluation) -> dict[str, dict[str, list[Any]]]:
    """Per scene of each split, in set order: score (None where invalid), at-fault, takeovers."""
    import math

    cells: dict[str, dict[str, list[Any]]] = {}
    for split in SPLITS:
        scores = ev.scores[split]
        cells[split] = {
            "score": [None if not math.isfinite(x) else float(x) for x in scores],
            "at_fault": [bool(x) for x in ev.at_fault.get(split, ())],
            "takeovers": [int(x) for x in ev.takeovers.get(split, ())],
        }
    return cells


def _per_scene(data: ExperimentData, runs: Sequence[RunRecord]) -> dict[str, Any]:
    """``per_scene``: the scenes of both evaluation splits and every run's outcomes on them
    (docs/STATISTICS.md's contract)."""
    scenes = {}
    for name, sets in (("test", data.test), ("validation", data.validation)):
        infos = scene_infos(sets)
        scenes[name] = {
            split: [
                {"id": i.id, "kind": i.kind, "source": i.source} for i in infos if i.part == split
            ]
            for split in SPLITS
        }
    out: dict[str, dict[str, Any]] = {}
    for r in runs:
        if r.evaluation is None:
            continue
        entry = {"test": _evaluation_cells(r.evaluation)}
        if r.validation is not None:
            entry["validation"] = _evaluation_cells(r.validation)
        out.setdefault(r.variant, {})[str(r.seed)] = entry
    return {"scenes": scenes, "runs": out}


def _paired_headline(paired: dict[str, Any]) -> dict[str, Any]:
    """The issue's goals read off the paired comparisons (None where not run)."""
    by_name = {e["name"]: e for e in paired.get("endpoints", [])}

    def pick(a: str, b: str, split: str = DISENGAGEMENT) -> dict[str, Any] | None:
        for e in by_name.values():
            if e["a"] == a and e["b"] == b and e["split"] == split:
                return {
                    "difference_x100": _x100(e["difference"]),
                    "relative_pct": _pct(e["relative"]),
                    "p_holm": e.get("p_holm"),
                    "significant": e.get("significant"),
                }
        return None

    forgetting = {
        v: {
            k: f.get(k)
            for k in (
                "pass_to_fail",
                "new_at_fault",
                "seeds_with_new_at_fault",
                "seeds_mcnemar_significant",
            )
        }
        for v, f in paired.get("forgetting", {}).items()
    }
    return {
        "plus_vs_direct_il": pick("dtccl-plus", "direct-il"),
        "dtccl_vs_direct_il": pick("dtccl", "direct-il"),
        "plus_contrastive_term": pick("dtccl-plus", "dtccl-plus w/o L_CL"),
        "dtccl_contrastive_term": pick("dtccl", "dtccl w2=0"),
        "forgetting": forgetting,
    }


def _x100(res: dict[str, Any]) -> dict[str, Any]:
    ci = res.get("ci")
    est = res.get("estimate")
    return {
        "estimate": None if est is None else 100 * est,
        "ci": None if not ci else [100 * ci[0], 100 * ci[1]],
    }


def _pct(res: dict[str, Any]) -> dict[str, Any]:
    return {"estimate": res.get("estimate"), "ci": res.get("ci")}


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
            "selected_step": [
                (r.finetune or {}).get("selected_step") for r in done if r.finetune is not None
            ],
        }
        for split in SPLITS:
            evals = [r.evaluation for r in done if r.evaluation is not None]
            row[split] = {
                metric: mean_ci([e.means()[split].get(metric) for e in evals])
                for _, metric in COLUMNS
            }
            row[split]["collision_scenes"] = mean_ci([e.collisions[split] for e in evals])
            row[split]["takeovers_per_scene"] = mean_ci(
                [e.takeovers_per_scene(split) for e in evals]
            )
            kinds = sorted({k for e in evals for k in e.tables[split]["groups"]})
            row[split]["kinds"] = {
                k: mean_ci(
                    [
                        e.tables[split]["groups"].get(k, {}).get("mean", {}).get("score")
                        for e in evals
                    ]
                )["mean"]
                for k in kinds
            }
        table[name] = row

    def score(name: str, split: str) -> float | None:
        return table.get(name, {}).get(split, {}).get("score", {}).get("mean")

    def drop(name: str) -> float | None:
        new, old = score(name, NOMINAL), score("pretrained-il", NOMINAL)
        return None if new is None or old is None else 100 * (old - new)

    headline = {
        "dtccl_vs_pretrained_pct": relative_gain(
            score("dtccl", DISENGAGEMENT), score("pretrained-il", DISENGAGEMENT)
        ),
        "dtccl_vs_direct_il_pct": relative_gain(
            score("dtccl", DISENGAGEMENT), score("direct-il", DISENGAGEMENT)
        ),
        "plus_vs_direct_il_pct": relative_gain(
            score("dtccl-plus", DISENGAGEMENT), score("direct-il", DISENGAGEMENT)
        ),
        "dtccl_nominal_drop_points": drop("dtccl"),
        "plus_nominal_drop_points": drop("dtccl-plus"),
        "paper": {"dtccl_vs_pretrained_pct": 56.0, "dtccl_vs_direct_il_pct": 35.0},
    }
    return {
        "experiment": "paper-table",
        "layout": 2,
        "command": command,
        "machine": f"{platform.machine()} {platform.system()}, {_cpus()} CPU(s)",
        "config": {
            "data": dataclasses.asdict(config.data),
            "seeds": config.seeds,
            "ablation_seeds": config.ablation_seeds,
            "finetune": config.finetune.to_dict(),
            "ablations": config.ablations,
            "only": list(config.only),
            "train_clips": config.train_clips,
            "reactive": config.reactive,
            "augment_draws": config.augment_draws,
            "select_points": config.select_points,
            "select_on": config.select_on,
            "distill_samples": config.distill_samples,
            "resamples": config.resamples,
        },
        "data": data.summary,
        "columns": [{"column": c, "metric": m} for c, m in COLUMNS],
        "table": table,
        "headline": headline,
        "per_scene": _per_scene(data, runs),
    }


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


__all__ = [
    "ABLATION_VARIANTS",
    "METHOD_VARIANTS",
    "PRETRAINED",
    "PRIMARY_ABLATIONS",
    "PaperTableConfig",
    "Variant",
    "build_distill_data",
    "paper_table",
    "quick_finetune",
    "variants",
]
