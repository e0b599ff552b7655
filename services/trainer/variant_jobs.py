"""The paper table's fine-tuning runs, one process or several (``PaperTableConfig.jobs``).

A **group** is one training seed and one set of negative operators: its triplet shard is
built once, then each variant that trains on it is fine-tuned and evaluated in turn. With
``jobs > 1`` the shards of every group, then every (group, variant) run, are tasks of a
pool of worker processes (``spawn``: a fresh interpreter, no forked torch / OpenMP state).
Each worker loads the experiment's data once from the work dir's cache
(``prepare_experiment_data`` wrote it before the pool starts) and uses the same torch
thread count as the parent, so every run gives the same figures as in one process; results
come back in the groups' order whatever order they finish in.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the workers import the harness when they evaluate, not at start
    from services.gate.harness import PolicyEvaluation

# Set in each worker process by ``_init_worker``: ``policy_dir`` and its ``data``.
_WORKER: dict[str, Any] = {}


@dataclass(frozen=True)
class RunRecord:
    """One (variant, seed): its test evaluation (and the selected checkpoint's validation
    evaluation), or why it has none."""

    variant: str
    seed: int
    evaluation: PolicyEvaluation | None
    error: str | None = None
    triplets: int = 0
    finetune: dict[str, Any] | None = None
    candidate: str | None = None
    validation: PolicyEvaluation | None = None


@dataclass(frozen=True)
class Group:
    """``variants`` (``experiment.Variant``) sharing seed ``seed`` and their triplet shard."""

    seed: int
    negative_operators: tuple[str, ...] | None
    variants: tuple[Any, ...]

    @property
    def shard_name(self) -> str:
        key = self.negative_operators
        return "all" if key is None else "-".join(key)


def groups_of(
    rows: Sequence[Any], seeds: int, seeds_for: Callable[[Any], int] | None = None
) -> list[Group]:
    """Seed-major, then the operator sets in the order the rows first use them; a row runs
    on seeds ``0 .. seeds_for(row) - 1`` (default: all ``seeds``); empty groups are left out."""
    keys: list[tuple[str, ...] | None] = []
    for v in rows:
        if v.negative_operators not in keys:
            keys.append(v.negative_operators)

    def n(v: Any) -> int:
        return seeds if seeds_for is None else seeds_for(v)

    groups = [
        Group(seed, key, tuple(v for v in rows if v.negative_operators == key and seed < n(v)))
        for seed in range(seeds)
        for key in keys
    ]
    return [g for g in groups if g.variants]


@dataclass(frozen=True)
class GroupOutcome:
    """``runs``: a ``RunRecord`` per variant, in the group's order; ``losses``: per-step loss
    terms of each variant that produced a candidate."""

    runs: tuple[Any, ...]
    losses: dict[str, list[dict[str, Any]]]


def draw_seed(seed: int, draw: int) -> int:
    """The augmentation seed of ``draw`` of training seed ``seed`` (draw 0: the seed)."""
    return seed + 1000 * draw


def validation_selector(
    sets: Any, incumbent: Any, reactive: bool, judged: dict[int, Any]
) -> Callable[[int, Path], Any]:
    """A ``finetune`` selector: the checkpoint closed loop on the validation ``sets``, judged
    by the gate's rules against π_0's validation figures (``incumbent``): eligible when the
    gate would promote it, valued by its validation disengagement score; each step's
    evaluation lands in ``judged``. The test split is never seen here."""
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.gate.harness import DISENGAGEMENT, NOMINAL, evaluate_policy
    from services.gate.rules import decide
    from services.trainer.finetune import Selection

    def select(step: int, path: Path) -> Selection:
        ev = evaluate_policy(LearnedPlanner.from_checkpoint(path), sets, reactive=reactive)
        judged[step] = ev
        means = ev.means()
        decision = decide(means, incumbent.means())
        return Selection(
            decision.promote,
            float(means[DISENGAGEMENT]["score"]),
            {"nominal": float(means[NOMINAL]["score"]), "reason": decision.reason},
        )

    return select


def build_shards(
    group: Group, *, policy_dir: str | Path, data: Any, runs_dir: Path, draws: int = 1
) -> tuple[tuple[Path, ...], int]:
    """The group's triplet shards (``draws`` augmentations of the train clips) and its
    anchors per draw (draws share the frames, so the largest draw's count)."""
    from services.augment.triplets import write_shard
    from services.trainer.round import build_triplets

    shards, n_trip = [], 0
    for k in range(draws):
        batch = build_triplets(
            data.train_clips, policy_dir, seed=draw_seed(group.seed, k),
            negative_operators=group.negative_operators,
        )  # fmt: skip
        if len(batch) == 0:
            continue
        name = f"triplets-{group.shard_name}-draw{k}.safetensors"
        shards.append(write_shard(batch, runs_dir / f"seed-{group.seed}" / name))
        n_trip = max(n_trip, len(batch))
    return tuple(shards), n_trip


def run_variant(
    v: Any,
    seed: int,
    shards: Sequence[Path],
    n_trip: int,
    *,
    policy_dir: str | Path,
    data: Any,
    finetune_base: Any,
    runs_dir: Path,
    reactive: bool,
    command: str,
    log: Callable[[str], None],
    distill_dir: str | Path | None = None,
    base_validation: Any = None,
) -> tuple[Any, list[dict[str, Any]] | None]:
    """Fine-tune variant ``v`` of seed ``seed`` on ``shards`` (its checkpoint selected on the
    validation split when the config asks for it) and evaluate the candidate on the test
    split: its ``RunRecord`` and per-step loss terms (None: no candidate)."""
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.gate.harness import DISENGAGEMENT, NOMINAL, evaluate_policy
    from services.trainer.finetune import FinetuneError, finetune
    from services.trainer.naming import slug

    t = time.perf_counter()
    run_dir = runs_dir / f"seed-{seed}" / slug(v.name)
    config = v.finetune_config(finetune_base, seed)
    judged: dict[int, Any] = {}
    selector = None
    if config.select_every and base_validation is not None:
        selector = validation_selector(data.validation, base_validation, reactive, judged)
    elif config.select_every:
        config = dataclasses.replace(config, select_every=0)
    try:
        if run_dir.exists():
            shutil.rmtree(run_dir)  # a rerun starts this variant afresh
        if not shards:
            raise FinetuneError("finetune: the augmentation gave no triplet")
        result = finetune(
            policy_dir, list(shards), [data.replay_dir], run_dir, config, command=command,
            distill_data_dirs=[distill_dir] if distill_dir else (), selector=selector,
        )  # fmt: skip
    except (FinetuneError, FloatingPointError) as exc:
        log(f"seed {seed} {v.name}: no candidate: {exc}")
        return RunRecord(v.name, seed, None, str(exc), n_trip), None
    evaluation = evaluate_policy(
        LearnedPlanner.from_checkpoint(result.candidate), data.test, reactive=reactive
    )
    keys = ("final", "seconds", "samples_per_second", "selected_step", "selections",
            "w2_effective", "negatives_labeled", "negatives_distinct")  # fmt: skip
    ft = {k: result.metrics.get(k) for k in keys}
    validation = judged.get(result.metrics["selected_step"])
    record = RunRecord(
        v.name, seed, evaluation, None, n_trip, ft, str(result.candidate), validation
    )
    dis = evaluation.means()[DISENGAGEMENT]["score"]
    nom = evaluation.means()[NOMINAL]["score"]
    log(
        f"seed {seed} {v.name}: test disengagement {100 * dis:.1f}, nominal {100 * nom:.1f}, "
        f"step {result.metrics['selected_step']} ({time.perf_counter() - t:.0f} s)"
    )
    return record, result.metrics["steps"]


def _outcome(group: Group, done: Sequence[tuple[Any, list[dict[str, Any]] | None]]) -> GroupOutcome:
    losses = {v.name: steps for v, (_, steps) in zip(group.variants, done, strict=True) if steps}
    return GroupOutcome(tuple(r for r, _ in done), losses)


def run_group(
    group: Group,
    *,
    policy_dir: str | Path,
    data: Any,
    finetune_base: Any,
    runs_dir: Path,
    reactive: bool,
    command: str,
    log: Callable[[str], None],
    draws: int = 1,
    distill_dir: str | Path | None = None,
    base_validation: Any = None,
) -> GroupOutcome:
    """Build the group's triplets, then fine-tune and evaluate each of its variants."""
    shards, n_trip = build_shards(
        group, policy_dir=policy_dir, data=data, runs_dir=runs_dir, draws=draws
    )
    done = [
        run_variant(
            v,
            group.seed,
            shards,
            n_trip,
            policy_dir=policy_dir,
            data=data,
            finetune_base=finetune_base,
            runs_dir=runs_dir,
            reactive=reactive,
            command=command,
            log=log,
            distill_dir=distill_dir,
            base_validation=base_validation,
        )
        for v in group.variants
    ]
    return _outcome(group, done)


def run_cost(variant: Any) -> int:
    """A rough rank of a variant's run time: the contrastive methods forward three views and
    the distillation states, the imitation baselines one view (for the pool's order)."""
    return 0 if variant.method in ("direct-il", "augmented-il") else 1


def run_groups(
    groups: Sequence[Group],
    *,
    jobs: int,
    policy_dir: str | Path,
    data: Any,
    data_config: Any,
    train_clips: int | None = None,
    work: Path,
    finetune_base: Any,
    runs_dir: Path,
    reactive: bool,
    command: str,
    log: Callable[[str], None],
    draws: int = 1,
    distill_dir: str | Path | None = None,
    base_validation: Any = None,
) -> list[GroupOutcome]:
    """Every group's outcome, in ``groups``' order; ``jobs`` worker processes (1: here).

    With a pool, the work is cut finer than groups so no worker idles while another still
    has a group's variants queued: first every group's shards (one task per group), then
    one task per (group, variant), the slower kinds of run first. The figures are those of
    one process: each run reads the same shards and seeds whichever worker takes it."""
    common = dict(finetune_base=finetune_base, runs_dir=runs_dir, reactive=reactive,
                  command=command, distill_dir=distill_dir,
                  base_validation=base_validation)  # fmt: skip
    n_runs = sum(len(g.variants) for g in groups)
    if jobs <= 1 or n_runs <= 1:
        return [
            run_group(g, policy_dir=policy_dir, data=data, log=log, draws=draws, **common)
            for g in groups
        ]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import torch

    threads = finetune_base.threads or torch.get_num_threads()
    tasks = [(gi, vi) for gi, g in enumerate(groups) for vi in range(len(g.variants))]
    pool = ProcessPoolExecutor(
        min(jobs, n_runs),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(str(policy_dir), data_config, train_clips, str(work), reactive, threads),
    )
    with pool:
        built = [
            f.result() for f in [pool.submit(_shards_in_worker, g, runs_dir, draws) for g in groups]
        ]
        order = sorted(tasks, key=lambda t: -run_cost(groups[t[0]].variants[t[1]]))  # stable
        futures = {
            t: pool.submit(
                _variant_in_worker,
                groups[t[0]].variants[t[1]],
                groups[t[0]].seed,
                *built[t[0]],
                common,
            )
            for t in order
        }
        return [
            _outcome(g, [futures[(gi, vi)].result() for vi in range(len(g.variants))])
            for gi, g in enumerate(groups)
        ]


def _worker_log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _init_worker(
    policy_dir: str,
    data_config: Any,
    train_clips: int | None,
    work: str,
    reactive: bool,
    threads: int,
) -> None:
    import torch

    from services.trainer.data import prepare_experiment_data, with_train_clips

    torch.set_num_threads(threads)
    data = prepare_experiment_data(policy_dir, data_config, Path(work))  # the parent's, reused
    _WORKER["policy_dir"] = policy_dir
    _WORKER["data"] = with_train_clips(data, train_clips, data_config.seed)


def _shards_in_worker(group: Group, runs_dir: Path, draws: int) -> tuple[tuple[Path, ...], int]:
    return build_shards(
        group, policy_dir=_WORKER["policy_dir"], data=_WORKER["data"], runs_dir=runs_dir,
        draws=draws,
    )  # fmt: skip


def _variant_in_worker(
    v: Any, seed: int, shards: tuple[Path, ...], n_trip: int, common: dict[str, Any]
) -> tuple[Any, list[dict[str, Any]] | None]:
    return run_variant(
        v, seed, shards, n_trip, policy_dir=_WORKER["policy_dir"], data=_WORKER["data"],
        log=_worker_log, **common,
    )  # fmt: skip


__all__ = [
    "Group",
    "GroupOutcome",
    "build_shards",
    "groups_of",
    "run_cost",
    "run_group",
    "run_groups",
    "run_variant",
]
