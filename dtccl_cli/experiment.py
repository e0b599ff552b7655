"""``dtccl experiment paper-table | continual``: the offline experiment (docs/RESULTS.md)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from dtccl_cli.common import UserError, emit


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _policy(args: argparse.Namespace) -> Path:
    from dtccl.planners.learned.planner import default_policy_path

    return Path(args.policy) if args.policy else default_policy_path()


def _data_config(args: argparse.Namespace):
    from services.trainer.data import DataConfig, quick_data

    base = quick_data(args.seed) if args.quick else DataConfig(seed=args.seed)
    kw: dict[str, Any] = {}
    fields = {  # flag (dest) -> DataConfig field
        "min_train_clips": "min_train_clips_per_kind",
        "max_passes_per_kind": "max_passes_per_kind",
        "test_passes": "max_test_passes_per_kind",
        "nominal_scenarios": "test_nominal",
        "replay_samples": "replay_samples",
        "test_generated": "test_generated_per_kind",
        "validation_clips": "min_validation_clips_per_kind",
        "validation_passes": "max_validation_passes_per_kind",
        "validation_generated": "validation_generated_per_kind",
        "validation_nominal": "validation_nominal",
    }
    for name, field in fields.items():
        if getattr(args, name, None) is not None:
            kw[field] = getattr(args, name)
    if args.route:
        kw["routes"] = tuple(args.route)
    return dataclasses.replace(base, **kw)


def _finetune_config(args: argparse.Namespace):
    from services.trainer.experiment import quick_finetune
    from services.trainer.finetune import FinetuneConfig

    base = quick_finetune() if args.quick else FinetuneConfig(steps=200)
    kw: dict[str, Any] = {"threads": args.threads}
    if args.steps is not None:
        kw["steps"] = args.steps
    if args.batch_size is not None:
        kw["batch_size"] = args.batch_size
    for name in ("w1", "w2", "w3", "tau", "lr", "max_epochs", "replay_ratio",
                 "encoder_lr_factor"):  # fmt: skip
        if getattr(args, name, None) is not None:
            kw[name] = getattr(args, name)
    return dataclasses.replace(base, **kw)


def _threads(args: argparse.Namespace) -> None:
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)


def cmd_paper_table(args: argparse.Namespace) -> int:
    from services.trainer.experiment import PaperTableConfig, paper_table
    from services.trainer.finetune import FinetuneError
    from services.trainer.report import markdown

    _threads(args)
    try:
        # --quick: the smoke test's sizes (every stage runs, no figures worth reading).
        sizes: dict[str, Any] = (
            {"ablation_seeds": 1, "augment_draws": 1, "select_points": 1,
             "distill_samples": 48, "resamples": 200}
            if args.quick else {}
        )  # fmt: skip
        for name in ("ablation_seeds", "augment_draws", "select_points", "distill_samples",
                     "resamples", "select_on"):  # fmt: skip
            if getattr(args, name) is not None:
                sizes[name] = getattr(args, name)
        config = PaperTableConfig(
            data=_data_config(args),
            seeds=args.seeds,
            finetune=_finetune_config(args),
            ablations=not args.no_ablations,
            case_studies=not args.no_case_studies,
            only=tuple(args.only or ()),
            jobs=args.jobs,
            train_clips=args.train_clips,
            **sizes,
        )
        doc = paper_table(
            _policy(args), config, args.out, progress=True, log=_log,
            command=" ".join(sys.argv), work_dir=args.work,
        )  # fmt: skip
    except (ValueError, FinetuneError) as exc:
        raise UserError(str(exc)) from exc
    text = markdown(doc) + f"\n\nwritten to {args.out} in {doc['seconds']:.0f} s"
    emit(args, doc, text)
    return 0


def cmd_continual(args: argparse.Namespace) -> int:
    from services.trainer.rounds import ContinualConfig, continual, continual_text, quick_continual

    _threads(args)
    try:
        base = quick_continual(args.seed) if args.quick else ContinualConfig(seed=args.seed)
        kw: dict[str, Any] = {"rounds": args.rounds, "finetune": _finetune_config(args)}
        for name in ("buses", "km", "passes", "test_passes", "nominal_scenarios"):
            if getattr(args, name, None) is not None:
                kw[name] = getattr(args, name)
        if args.replay_samples is not None:
            kw["replay_samples"] = args.replay_samples
        config = dataclasses.replace(base, **kw)
        doc = continual(_policy(args), config, args.out, progress=True, log=_log,
                        command=" ".join(sys.argv))  # fmt: skip
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    emit(args, doc, continual_text(doc))
    return 0


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    p.add_argument("--quick", action="store_true", help="smoke-test sizes (minutes, no figures)")
    p.add_argument("--policy", default=None, help="checkpoint dir of pi_0 (default: shipped)")
    p.add_argument("--out", default=default_out)
    p.add_argument("--seed", type=int, default=0, help="seed of the data (passes, sets)")
    p.add_argument("--test-passes", dest="test_passes", type=int, default=None)
    p.add_argument("--nominal", dest="nominal_scenarios", type=int, default=None)
    p.add_argument("--replay-samples", dest="replay_samples", type=int, default=None)
    p.add_argument("--steps", type=int, default=None, help="fine-tuning budget (steps)")
    p.add_argument("--batch-size", dest="batch_size", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    for name, what in (("w1", "imitation"), ("w2", "contrastive"), ("w3", "stability")):
        p.add_argument(f"--{name}", type=float, default=None, help=f"{what} weight (dtccl)")
    p.add_argument("--tau", type=float, default=None, help="InfoNCE temperature")
    p.add_argument("--lr", type=float, default=None, help="fine-tuning learning rate")
    p.add_argument(
        "--replay-ratio", dest="replay_ratio", type=float, default=None,
        help="replayed pretraining samples per step, as a fraction of the batch",
    )  # fmt: skip
    p.add_argument(
        "--max-epochs", dest="max_epochs", type=float, default=None,
        help="cap the budget at this many passes over the triplets",
    )  # fmt: skip
    p.add_argument(
        "--encoder-lr-factor", dest="encoder_lr_factor", type=float, default=None,
        help="the encoder's learning rate relative to --lr (forgetting control)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true")


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``experiment paper-table | continual``."""
    p = sub.add_parser("experiment", help="the offline experiment (docs/RESULTS.md)")
    esub = p.add_subparsers(dest="experiment_command", required=True)
    e = esub.add_parser("paper-table", help="the paper's table: methods, ablations, forgetting")
    _common(e, "out/experiment/paper-table")
    e.add_argument("--seeds", type=int, default=5, help="training seeds per method")
    e.add_argument(
        "--select-on", dest="select_on", default=None,
        help="the split checkpoints are chosen on (only 'validation' is accepted)",
    )  # fmt: skip
    for flag, what in (
        ("ablation-seeds", "training seeds of the secondary ablations (default 3)"),
        ("augment-draws", "augmentations of the train clips per seed (default 2)"),
        ("select-points", "checkpoints per run judged on validation (default 2; 0: the last)"),
        ("distill-samples", "pi_0's closed-loop nominal states for L_stab (default 1500)"),
        ("resamples", "paired bootstrap resamples (default 10000)"),
        ("test-generated", "generated hotspot test scenes per kind (default 32)"),
        ("validation-clips", "kept validation clips wanted per kind (default 8)"),
        ("validation-passes", "cap of validation passes per kind (default 32)"),
        ("validation-generated", "generated hotspot validation scenes per kind (default 16)"),
        ("validation-nominal", "nominal validation scenes (default 64)"),
    ):
        e.add_argument(f"--{flag}", dest=flag.replace("-", "_"), type=int, default=None, help=what)
    e.add_argument("--min-train-clips", dest="min_train_clips", type=int, default=None,
                   help="kept train clips wanted per hotspot kind (default 30)")  # fmt: skip
    e.add_argument("--max-passes-per-kind", dest="max_passes_per_kind", type=int, default=None,
                   help="cap of targeted train passes per hotspot kind")  # fmt: skip
    e.add_argument(
        "--train-clips", dest="train_clips", type=int, default=None,
        help="train on a seeded sample of this many kept train clips (a small round)",
    )  # fmt: skip
    e.add_argument("--route", action="append", help="only these routes (repeatable)")
    e.add_argument("--no-ablations", action="store_true")
    e.add_argument("--no-case-studies", action="store_true")
    e.add_argument("--only", action="append", help="run only this variant (repeatable)")
    e.add_argument("--work", default=None, help="data dir (default OUT/work; reused if it fits)")
    e.add_argument(
        "--jobs", type=int, default=1,
        help="worker processes for the fine-tuning runs (same figures for any number)",
    )  # fmt: skip
    e.set_defaults(func=cmd_paper_table)
    c = esub.add_parser("continual", help="rounds of drive, filter, augment, update, gate")
    _common(c, "out/experiment/continual")
    c.add_argument("--rounds", type=int, default=2)
    c.add_argument("--buses", type=int, default=None)
    c.add_argument("--km", type=float, default=None, help="km per bus per round")
    c.add_argument("--passes", type=int, default=None, help="hotspot passes per round")
    c.set_defaults(func=cmd_continual)
