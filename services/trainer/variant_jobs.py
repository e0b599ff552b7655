"""The paper table's fine-tuning runs, one process or several (``PaperTableConfig.jobs``).

A **group** is one training seed and one set of negative operators: its triplet shard is
built once, then each variant that trains on it is fine-tuned and evaluated in turn. Groups
are independent, so with ``jobs > 1`` they run in a pool of worker processes (``spawn``: a
fresh interpreter, no forked torch / OpenMP state). Each worker loads the experiment's data
once from the work dir's cache (``prepare_data`` wrote it before the pool starts) and uses
the same torch thread count as the parent, so every run gives the same figures as in one
process; results come back in the groups' order whatever order they finish in.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Set in each worker process by ``_init_worker``: ``policy_dir`` and its ``data``.
_WORKER: dict[str, Any] = {}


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


def groups_of(rows: Sequence[Any], seeds: int) -> list[Group]:
    """Seed-major, then the operator sets in the order the rows first use them."""
    keys: list[tuple[str, ...] | None] = []
    for v in rows:
        if v.negative_operators not in keys:
            keys.append(v.negative_operators)
    return [
        Group(seed, key, tuple(v for v in rows if v.negative_operators == key))
        for seed in range(seeds)
        for key in keys
    ]


@dataclass(frozen=True)
class GroupOutcome:
    """``runs``: a ``RunRecord`` per variant, in the group's order; ``losses``: per-step loss
    terms of each variant that produced a candidate."""

    runs: tuple[Any, ...]
    losses: dict[str, list[dict[str, Any]]]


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
) -> GroupOutcome:
    """Build the group's triplets, then fine-tune and evaluate each of its variants."""
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.augment.triplets import write_shard
    from services.gate.harness import DISENGAGEMENT, NOMINAL, evaluate_policy
    from services.trainer.continual import build_triplets
    from services.trainer.experiment import RunRecord
    from services.trainer.finetune import FinetuneError, finetune
    from services.trainer.naming import slug

    seed = group.seed
    t = time.perf_counter()
    batch = build_triplets(
        data.train_clips, policy_dir, seed=seed, negative_operators=group.negative_operators
    )
    path = runs_dir / f"seed-{seed}" / f"triplets-{group.shard_name}.safetensors"
    shard, n_trip = write_shard(batch, path), len(batch)
    runs: list[Any] = []
    losses: dict[str, list[dict[str, Any]]] = {}
    for v in group.variants:
        run_dir = runs_dir / f"seed-{seed}" / slug(v.name)
        try:
            if run_dir.exists():
                shutil.rmtree(run_dir)  # a rerun starts this variant afresh
            result = finetune(
                policy_dir, [shard], [data.replay_dir], run_dir,
                v.finetune_config(finetune_base, seed), command=command,
            )  # fmt: skip
        except (FinetuneError, FloatingPointError) as exc:
            runs.append(RunRecord(v.name, seed, None, str(exc), n_trip))
            log(f"seed {seed} {v.name}: no candidate: {exc}")
            t = time.perf_counter()
            continue
        evaluation = evaluate_policy(
            LearnedPlanner.from_checkpoint(result.candidate), data.sets, reactive=reactive
        )
        ft = {k: result.metrics[k] for k in ("final", "seconds", "samples_per_second")}
        runs.append(RunRecord(v.name, seed, evaluation, None, n_trip, ft, str(result.candidate)))
        losses[v.name] = result.metrics["steps"]
        dis = evaluation.means()[DISENGAGEMENT]["score"]
        nom = evaluation.means()[NOMINAL]["score"]
        log(
            f"seed {seed} {v.name}: disengagement {100 * dis:.1f}, nominal {100 * nom:.1f} "
            f"({time.perf_counter() - t:.0f} s)"
        )
        t = time.perf_counter()
    return GroupOutcome(tuple(runs), losses)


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
) -> list[GroupOutcome]:
    """Every group's outcome, in ``groups``' order; ``jobs`` worker processes (1: here)."""
    common = dict(finetune_base=finetune_base, runs_dir=runs_dir, reactive=reactive,
                  command=command)  # fmt: skip
    if jobs <= 1 or len(groups) <= 1:
        return [run_group(g, policy_dir=policy_dir, data=data, log=log, **common) for g in groups]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import torch

    threads = finetune_base.threads or torch.get_num_threads()
    pool = ProcessPoolExecutor(
        min(jobs, len(groups)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(str(policy_dir), data_config, train_clips, str(work), reactive, threads),
    )
    with pool:
        futures = [pool.submit(_run_in_worker, g, common) for g in groups]
        return [f.result() for f in futures]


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


def _run_in_worker(group: Group, common: dict[str, Any]) -> GroupOutcome:
    return run_group(
        group, policy_dir=_WORKER["policy_dir"], data=_WORKER["data"], log=_worker_log, **common
    )


__all__ = ["Group", "GroupOutcome", "groups_of", "run_group", "run_groups"]
