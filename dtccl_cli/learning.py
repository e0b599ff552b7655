"""``dtccl dataset``, ``dtccl pretrain``, ``dtccl augment``, ``dtccl finetune``: the imitation
dataset and pretraining (docs/LEARNING.md), triplets from a clip (docs/AUGMENT.md) and
continual fine-tuning on them."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from dtccl.tables import format_table
from dtccl_cli.common import UserError, emit


def _dataset_config(args: argparse.Namespace):
    from dtccl.imitation.dataset import DatasetConfig
    from dtccl.world.catalogue.routes import get_route

    for name in args.route or ():
        get_route(name)  # unknown route -> a clear error before any work
    return DatasetConfig(
        samples=args.samples,
        hotspot_fraction=args.hotspot_fraction,
        seed=args.seed,
        frame_stride=args.frame_stride,
        scenarios_per_shard=args.shard_scenarios,
        routes=tuple(args.route or ()),
    )


def _emit_dataset(args: argparse.Namespace, manifest: dict, t0: float, **extra: Any) -> int:
    from dtccl.imitation.dataset import dataset_summary

    doc = {
        "out": args.out,
        **extra,
        **dataset_summary(manifest),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    emit(args, doc, "\n".join(f"{k}: {v}" for k, v in doc.items()))
    return 0


def cmd_dataset_build(args: argparse.Namespace) -> int:
    from dtccl.imitation.dataset import build_dataset

    config = _dataset_config(args)
    t0 = time.perf_counter()
    manifest = build_dataset(args.out, config, workers=args.workers, progress=True)
    return _emit_dataset(args, manifest, t0)


def cmd_dataset_dagger(args: argparse.Namespace) -> int:
    from dtccl.imitation.dagger import build_dagger_dataset
    from dtccl.planners.learned.planner import default_policy_path

    config = _dataset_config(args)
    policy = args.policy or str(default_policy_path())
    t0 = time.perf_counter()
    manifest = build_dagger_dataset(args.out, policy, config, workers=args.workers, progress=True)
    return _emit_dataset(args, manifest, t0, policy=policy)


def cmd_dataset_info(args: argparse.Namespace) -> int:
    from dtccl.imitation.dataset import dataset_summary, read_manifest

    doc = {"dir": args.dir, **dataset_summary(read_manifest(Path(args.dir)))}
    emit(args, doc, "\n".join(f"{k}: {v}" for k, v in doc.items()))
    return 0


def cmd_pretrain(args: argparse.Namespace) -> int:
    from services.trainer.pretrain import PretrainConfig, pretrain

    config = PretrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        max_train_samples=args.max_train_samples,
        threads=args.threads,
    )
    from dtccl.planners.learned.config import ModelConfig

    model_config = ModelConfig(trajectory_frame=args.trajectory_frame)
    command = "dtccl " + " ".join(sys.argv[1:]) if sys.argv[1:] else "dtccl pretrain"
    doc = pretrain(
        args.data,
        args.out,
        config,
        model_config,
        resume=args.resume,
        progress=True,
        command=command,
    )
    last = doc["epochs"][-1] if doc["epochs"] else {}
    text = "\n".join(
        f"epoch {r['epoch']}: train {r['train']['loss']:.4f}  val {r['val']['loss']:.4f}  "
        f"val ade {r['val'].get('ade', float('nan')):.2f} m  "
        f"{r['samples_per_second']:.0f} samples/s"
        for r in doc["epochs"]
    )
    doc["last"] = last
    emit(args, doc, text)
    return 0


def cmd_augment(args: argparse.Namespace) -> int:
    from services.augment.pipeline import AugmentConfig, augment_clip_file, config_for_policy

    if args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}")
    if args.stride < 1:
        raise UserError(f"--stride must be >= 1, got {args.stride}")
    if args.policy:
        config = config_for_policy(args.policy, stride=args.stride)
    else:
        config = AugmentConfig(stride=args.stride)
    t0 = time.perf_counter()
    result = augment_clip_file(args.clip, config, seed=args.seed)
    seconds = time.perf_counter() - t0
    clip = result.clips[0]
    doc: dict[str, Any] = {
        "clip": str(args.clip),
        **clip.summary(),
        "seed": args.seed,
        "stride": args.stride,
        "seconds": round(seconds, 3),
        "shard": None,
        "variants": None,
        "render": None,
    }
    if args.out and clip.triplets:
        from dtccl.paths import UnsafeNameError, child_path
        from services.augment.triplets import save_variants, write_shard

        out = Path(args.out)
        try:  # the clip id names the outputs: they must stay in --out
            shard, variants = (
                child_path(out, clip.clip_id, ".triplets.safetensors"),
                child_path(out, clip.clip_id),
            )
        except UnsafeNameError as e:
            raise UserError(f"clip id {clip.clip_id!r} cannot name outputs in --out: {e}") from None
        doc["shard"] = str(write_shard(result.batch, shard))
        save_variants(clip.triplets, variants)
        doc["variants"] = str(variants)
    if args.render:
        if not clip.triplets:
            print(f"nothing to render: {clip.verdict}", file=sys.stderr)
        else:
            from services.augment.render import render_triplet

            chosen = clip.triplets[0]
            if args.frame is not None:
                hits = [t for t in clip.triplets if t.frame == args.frame]
                if not hits:
                    frames = ", ".join(str(t.frame) for t in clip.triplets)
                    raise UserError(f"--frame {args.frame} has no triplet; frames: {frames}")
                chosen = hits[0]
            doc["render"] = str(render_triplet(chosen, args.render))
            print(f"wrote {doc['render']}", file=sys.stderr)
    rows = [["frame", "positive", "tries", "negative", "tries", "negative check"]]
    for t in clip.triplets:
        rows.append(
            [
                str(t.frame),
                t.positive.operator,
                str(t.positive.tries),
                t.negative.operator,
                str(t.negative.tries),
                "+".join(t.negative.check.get("failed", [])) or "pass (cue removed)",
            ]
        )
    head = f"clip {clip.clip_id}: {clip.verdict}, {len(clip.triplets)} triplets in {seconds:.2f} s"
    lines = [head]
    if clip.triplets:
        lines.append(format_table(rows))
    lines += [f"skipped frame {s.frame}: {s.reason}" for s in clip.skipped]
    emit(args, doc, "\n".join(lines))
    return 0 if clip.verdict.usable else 1


def _add_augment_parser(sub) -> None:
    p = sub.add_parser(
        "augment", help="triplets (anchor, positive, negative) from a clip (docs/AUGMENT.md)"
    )
    p.add_argument("clip", help="CLIP.mcap")
    p.add_argument("--render", default=None, help="OUT.png: anchor | positive | negative")
    p.add_argument("--frame", type=int, default=None, help="clip frame to render (default: first)")
    p.add_argument("--out", default=None, help="DIR: the triplet shard and the variant scenes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stride", type=int, default=5, help="use every N-th pre-takeover frame")
    p.add_argument("--policy", default=None, help="checkpoint dir whose features to build")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_augment)


def cmd_finetune(args: argparse.Namespace) -> int:
    from services.augment.triplets import ShardError
    from services.trainer.finetune import FinetuneConfig, FinetuneError, finetune

    kw: dict[str, Any] = {"method": args.method, "steps": args.steps, "seed": args.seed}
    for name in ("w1", "w2", "w3", "tau", "replay_ratio", "stab_l2", "batch_size", "lr"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    if args.threads:
        kw["threads"] = args.threads
    config = FinetuneConfig(**kw)
    try:
        result = finetune(
            args.policy, args.triplets, args.replay or [], args.out, config,
            command=" ".join(sys.argv),
        )  # fmt: skip
    except (FinetuneError, ShardError) as exc:
        raise UserError(str(exc)) from exc
    m = result.metrics
    doc = {
        "candidate": str(result.candidate),
        "metrics": str(result.metrics_path),
        **{k: v for k, v in m.items() if k != "steps"},
    }
    final = ", ".join(f"{k} {v:.4g}" for k, v in m["final"].items() if k not in ("lr",))
    text = (
        f"{m['method']}: {config.steps} steps of {m['triplets_per_step']} triplets "
        f"+ {m['replay_per_step']} replay samples in {m['seconds']:.1f} s\n"
        f"final (mean of the last steps): {final}\n"
        f"candidate: {result.candidate}"
    )
    emit(args, doc, text)
    return 0


def _add_finetune_parser(sub) -> None:
    p = sub.add_parser(
        "finetune", help="fine-tune a policy on disengagement triplets (docs/LEARNING.md)"
    )
    p.add_argument("--policy", required=True, help="checkpoint dir of pi_t")
    p.add_argument("--triplets", action="append", required=True, help="triplet shard, repeatable")
    p.add_argument("--replay", action="append", default=None, help="pretraining DATA_DIR")
    p.add_argument(
        "--method", choices=("direct-il", "augmented-il", "dtccl", "dtccl-plus"), default="dtccl"
    )
    p.add_argument("--steps", type=int, default=200, help="the budget, same for every method")
    p.add_argument("--out", required=True, help="DIR: candidate/ checkpoint + metrics.json")
    p.add_argument("--batch-size", dest="batch_size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--w1", type=float, default=None, help="imitation weight (dtccl)")
    p.add_argument("--w2", type=float, default=None, help="contrastive weight (dtccl)")
    p.add_argument(
        "--w3", type=float, default=None, help="stability weight (default: 1 for dtccl[-plus])"
    )
    p.add_argument("--tau", type=float, default=None, help="InfoNCE temperature")
    p.add_argument("--replay-ratio", dest="replay_ratio", type=float, default=None)
    p.add_argument("--stab-l2", dest="stab_l2", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_finetune)


def _add_dataset_args(
    d: argparse.ArgumentParser, *, samples: int, seed: int, frame_stride: int
) -> None:
    """The options ``_dataset_config`` reads (and ``--workers``, ``--json``), with the
    defaults of the command that takes them."""
    d.add_argument("--samples", type=int, default=samples)
    d.add_argument("--hotspot-fraction", type=float, default=0.04)
    d.add_argument("--seed", type=int, default=seed)
    d.add_argument("--frame-stride", type=int, default=frame_stride)
    d.add_argument("--shard-scenarios", type=int, default=64, help="scenarios per shard")
    d.add_argument("--route", action="append", help="only these routes (repeatable)")
    d.add_argument("--workers", type=int, default=1, help="processes building shards")
    d.add_argument("--json", action="store_true")


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``dataset build | dagger | info``, ``pretrain``, ``augment`` and ``finetune``."""
    p = sub.add_parser("dataset", help="the imitation dataset")
    dsub = p.add_subparsers(dest="dataset_command", required=True)
    d = dsub.add_parser("build", help="drive the expert over the routes, write sharded samples")
    d.add_argument("--out", required=True)
    _add_dataset_args(d, samples=100_000, seed=0, frame_stride=2)
    d.set_defaults(func=cmd_dataset_build)
    d = dsub.add_parser("dagger", help="expert labels on the states a policy visits (DAgger)")
    d.add_argument("--out", required=True)
    d.add_argument("--policy", default=None, help="checkpoint dir (default: the base policy)")
    _add_dataset_args(d, samples=30_000, seed=1, frame_stride=3)
    d.set_defaults(func=cmd_dataset_dagger)
    d = dsub.add_parser("info", help="summarise a built dataset")
    d.add_argument("dir")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_dataset_info)

    p = sub.add_parser("pretrain", help="imitation pretraining of the learned planner")
    p.add_argument("--data", required=True, action="append", help="dataset dir (repeatable: union)")
    p.add_argument("--out", required=True, help="run dir: last/, best/, metrics.json")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-train-samples", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--trajectory-frame",
        choices=["reference", "ego"],
        default="reference",
        help="decode modes along their reference line (default) or in the ego frame",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_pretrain)

    _add_augment_parser(sub)
    _add_finetune_parser(sub)
