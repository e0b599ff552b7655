"""Imitation pretraining of the PLUTO-style planner on the expert dataset.

PLUTO's recipe (``../shared/ANCHORS.md`` §3): AdamW (lr 1e-3, weight decay 1e-4), linear
warm-up then cosine decay to 1e-6, gradient clipping at 5; the model itself applies PLUTO's
state dropout on the ego's [a, steer] in training mode. Every epoch ends with a validation
pass and a checkpoint::

    OUT/last/              model.safetensors + config.json of the latest epoch
    OUT/best/              the epoch with the lowest validation ADE (see ``BEST_BY``)
    OUT/metrics.json       per-epoch train / validation losses, timings
    OUT/training.png       the curves
    OUT/train_state.pt     optimizer + scheduler state for ``resume``

Deterministic under ``seed``: the shuffle of epoch ``e`` and its dropout draws are seeded by
``(seed, e)`` alone, so a run resumed after epoch ``e`` continues exactly as if it had never
stopped. A NaN / inf loss aborts the run with ``FloatingPointError`` (raised by the model's
loss, ``PlutoModel.imitation_loss``) before anything is written, so the last good checkpoint is
never replaced by a broken one.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dtccl.atomic import torch_save_atomic, write_json_atomic
from dtccl.imitation.dataset import LoadedDataset, union_datasets
from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.checkpoint import load_checkpoint, save_checkpoint
from dtccl.planners.learned.config import ConfigError, ModelConfig
from dtccl.planners.learned.model import PlutoModel
from dtccl.planners.learned.optim import adamw, optimizer_step, warmup_cosine
from dtccl.planners.learned.plots import plot_training_curves
from dtccl.planners.learned.tensors import to_tensors

STATE_FILE = "train_state.pt"
METRICS_FILE = "metrics.json"
CURVES_FILE = "training.png"
# ``best/`` is chosen by the validation ADE of the target mode, not the total loss: on our
# strongly correlated samples (36 per scenario) the mode cross-entropy overfits from epoch ~3
# while the trajectories keep improving, and the closed loop follows the trajectories (the
# epoch-3 "lowest loss" policy scored 61.3 on 32 nominal scenarios, epoch 7 scored 68.8).
BEST_BY = "ade"


@dataclass(frozen=True)
class PretrainConfig:
    epochs: int = 10
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_fraction: float = 0.12  # PLUTO: 3 of 25 epochs
    min_lr: float = 1e-6
    grad_clip: float = 5.0
    seed: int = 0
    max_train_samples: int | None = None  # subsample the training split (tiny runs)
    threads: int | None = None  # torch CPU threads (None: torch's default)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError("PretrainConfig: epochs and batch_size must be ≥ 1")
        if not (self.lr > 0 and self.min_lr >= 0 and self.grad_clip > 0):
            raise ConfigError("PretrainConfig: lr and grad_clip must be > 0, min_lr ≥ 0")
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise ConfigError("PretrainConfig.warmup_fraction must be in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _subsample(data: LoadedDataset, n: int | None, seed: int) -> LoadedDataset:
    if n is None or n >= data.num_samples:
        return data
    idx = np.sort(np.random.default_rng([seed, 7]).choice(data.num_samples, n, replace=False))
    return dataclasses.replace(data, arrays={k: v[idx] for k, v in data.arrays.items()})


@torch.no_grad()
def validate(model: PlutoModel, data: LoadedDataset, batch_size: int, device) -> dict[str, float]:
    """Sample-weighted mean of every loss term over ``data`` (eval mode, no dropout)."""
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    n = 0
    for batch in data.batches(max(batch_size, 256), rng=None):
        _, terms = model(to_tensors(batch, device))
        m = len(batch[bk.TARGET_TRAJECTORY])
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v) * m
        n += m
    model.train(was_training)
    return {k: v / n for k, v in sums.items()}


def pretrain(
    data_dir: str | Path | Sequence[str | Path],
    out_dir: str | Path,
    config: PretrainConfig = PretrainConfig(),
    model_config: ModelConfig = ModelConfig(),
    *,
    resume: bool = False,
    stop_after: int | None = None,
    progress: bool = False,
    command: str = "",
) -> dict:
    """Train (or resume training) a policy; returns the metrics document.

    ``data_dir``: one dataset directory or several (their union; e.g. the expert's drives
    plus DAgger rounds), all built with the same feature configuration.

    ``stop_after``: end after that many finished epochs (a preemptible worker's slice); the
    run continues with ``resume=True``.
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise FileExistsError(f"{out}: not empty; pass resume to continue the run in it")
    out.mkdir(parents=True, exist_ok=True)
    prev_threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        dirs = [Path(data_dir)] if isinstance(data_dir, str | Path) else [Path(d) for d in data_dir]
        return _train(dirs, out, config, model_config, resume, stop_after, progress, command)
    finally:
        torch.set_num_threads(prev_threads)


def _train(
    data_dirs: list[Path],
    out: Path,
    config: PretrainConfig,
    model_config: ModelConfig,
    resume: bool,
    stop_after: int | None,
    progress: bool,
    command: str,
) -> dict:
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    train = _subsample(union_datasets(data_dirs, "train"), config.max_train_samples, config.seed)
    val = union_datasets(data_dirs, "val")
    feature_config = train.feature_config
    if tuple(model_config.lon_bin_edges) != tuple(train.lon_bin_edges):
        raise ConfigError(
            f"{data_dirs[0]}: targets were built with lon_bin_edges {train.lon_bin_edges}, "
            f"the model config has {model_config.lon_bin_edges}"
        )
    history: list[dict] = []
    start_epoch = 0
    best = math.inf
    state = None
    if resume and (out / STATE_FILE).exists():
        state = torch.load(out / STATE_FILE, map_location=device, weights_only=False)
        # Threads only change speed (and float summation order), not the run's identity.
        same = {k: v for k, v in config.to_dict().items() if k != "threads"}
        then = {k: v for k, v in state["config"].items() if k != "threads"}
        if then != same or state["model"] != model_config.to_dict():
            raise ConfigError(f"{out / STATE_FILE}: the run was started with another config")
        model, _, _, _ = load_checkpoint(out / "last", map_location=device)
        start_epoch, best, history = state["epoch"] + 1, state["best"], state["history"]
    else:
        torch.manual_seed(config.seed)
        model = PlutoModel(feature_config, model_config)
    model.to(device)
    optimizer = adamw(model, config.lr, config.weight_decay)
    steps_per_epoch = math.ceil(train.num_samples / config.batch_size)
    total = steps_per_epoch * config.epochs
    scheduler = warmup_cosine(optimizer, total, config.warmup_fraction, config.lr, config.min_lr)
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])

    meta = {
        "command": command,
        "dataset": [str(d) for d in data_dirs],
        "train_samples": train.num_samples,
        "val_samples": val.num_samples,
        "pretrain": config.to_dict(),
        "device": str(device),
    }
    end_epoch = config.epochs if stop_after is None else min(config.epochs, stop_after)
    for epoch in range(start_epoch, end_epoch):
        rng = np.random.default_rng([config.seed, epoch])
        torch.manual_seed(config.seed * 100_003 + epoch)
        model.train()
        sums: dict[str, float] = {}
        seen = 0
        t0 = time.perf_counter()
        batches = train.batches(config.batch_size, rng)
        if progress:
            from tqdm import tqdm

            batches = tqdm(
                batches, total=steps_per_epoch, desc=f"epoch {epoch + 1}/{config.epochs}"
            )
        for batch in batches:
            loss, terms = model(to_tensors(batch, device))
            optimizer_step(model, optimizer, loss, config.grad_clip)
            scheduler.step()
            m = len(batch[bk.TARGET_TRAJECTORY])
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v) * m
            seen += m
        seconds = time.perf_counter() - t0
        val_terms = validate(model, val, config.batch_size, device)
        row = {
            "epoch": epoch + 1,
            "train": {k: v / seen for k, v in sums.items()},
            "val": val_terms,
            "lr": scheduler.get_last_lr()[0],
            "seconds": seconds,
            "samples_per_second": seen / seconds,
        }
        history.append(row)
        metrics = {"epochs": history, **meta}
        targets = ["last"]
        if val_terms[BEST_BY] < best:
            best = val_terms[BEST_BY]
            targets.append("best")
        for name in targets:
            save_checkpoint(
                out / name, model, feature_config, model_config, metrics=row, extra=meta,
                overwrite=True,
            )  # fmt: skip
        torch_save_atomic(
            {
                "epoch": epoch,
                "best": best,
                "history": history,
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "config": config.to_dict(),
                "model": model_config.to_dict(),
            },
            out / STATE_FILE,
        )
        write_json_atomic(out / METRICS_FILE, metrics)
        plot_training_curves(history, out / CURVES_FILE)
    return {"epochs": history, **meta, f"best_val_{BEST_BY}": best}
