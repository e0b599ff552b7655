"""Continual fine-tuning: every method on real triplets + the tiny pretraining data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint
from dtccl.planners.learned.config import ConfigError
from services.trainer.finetune import (
    CANDIDATE_DIR,
    METRICS_FILE,
    FinetuneConfig,
    FinetuneError,
    finetune,
)

FAST = dict(steps=3, batch_size=6, replay_ratio=1.0, lr=1e-3, seed=2, threads=1)


@pytest.mark.parametrize("method", ["direct-il", "augmented-il", "dtccl"])
def test_each_method_writes_a_loadable_candidate(
    method, policy_dir, triplet_shard, tiny_dataset, tmp_path
):
    cfg = FinetuneConfig(method=method, stab_l2=1e-3, **FAST)
    res = finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft", cfg)
    _, _, _, meta = load_checkpoint(res.candidate)
    assert res.candidate == tmp_path / "ft" / CANDIDATE_DIR
    assert meta["extra"]["method"] == method
    assert meta["extra"]["parent_sha256"] == checkpoint_sha256(policy_dir)
    doc = json.loads((tmp_path / "ft" / METRICS_FILE).read_text())
    # The same replay ratio for every method: one replayed sample per imitated row (6
    # anchors; + 6 positives for the others).
    assert len(doc["steps"]) == 3
    assert doc["replay_per_step"] == (6 if method == "direct-il" else 12)
    row = doc["steps"][0]
    assert {"loss", "bc", "bc_replay", "imitation", "grad_norm", "lr"} <= set(row)
    assert row["imitated"] == (6 if method == "direct-il" else 12)
    if method == "dtccl":
        assert {"cl", "cl_accuracy", "stab", "distill_traj", "l2"} <= set(row)
    else:  # L_stab is off by default for the imitation-only methods
        assert "cl" not in row and "stab" not in row
    assert checkpoint_sha256(res.candidate) != checkpoint_sha256(policy_dir)


def test_contrastive_term_decreases(policy_dir, triplet_shard, tmp_path):
    cfg = FinetuneConfig(
        method="dtccl", steps=20, batch_size=64, replay_ratio=0.0, w1=0.0, w2=1.0, w3=0.0,
        lr=1e-3, warmup_fraction=0.0, seed=0, threads=1,
    )  # fmt: skip
    res = finetune(policy_dir, [triplet_shard[0]], [], tmp_path / "ft", cfg)
    cl = [row["cl"] for row in res.metrics["steps"]]
    assert np.mean(cl[-3:]) < 0.7 * np.mean(cl[:3]), cl


def test_same_seed_same_weights(policy_dir, triplet_shard, tiny_dataset, tmp_path):
    cfg = FinetuneConfig(method="dtccl", **FAST)
    args = (policy_dir, [triplet_shard[0]], [tiny_dataset[0]])
    a = finetune(*args, tmp_path / "a", cfg)
    b = finetune(*args, tmp_path / "b", cfg)
    assert checkpoint_sha256(a.candidate) == checkpoint_sha256(b.candidate)
    c = finetune(*args, tmp_path / "c", FinetuneConfig(method="dtccl", **{**FAST, "seed": 3}))
    assert checkpoint_sha256(c.candidate) != checkpoint_sha256(a.candidate)


def test_nan_loss_stops_without_checkpoint(
    policy_dir, triplet_shard, tiny_dataset, tmp_path, monkeypatch
):
    import torch

    from services.trainer import losses

    real = losses.infonce_triplet
    calls = []

    def poisoned(*a, **k):
        calls.append(1)
        out = real(*a, **k)
        return out * torch.nan if len(calls) == 2 else out

    monkeypatch.setattr(losses, "infonce_triplet", poisoned)
    before = checkpoint_sha256(policy_dir)
    with pytest.raises(FloatingPointError, match="no checkpoint written"):
        finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft",
                 FinetuneConfig(method="dtccl", **FAST))  # fmt: skip
    assert not (tmp_path / "ft").exists()
    assert checkpoint_sha256(policy_dir) == before


def test_triplets_with_other_mode_bins_are_refused(policy_dir, triplet_shard, tmp_path):
    import dataclasses

    from services.augment.triplets import read_shard, write_shard

    batch = triplet_shard[1]
    edges = tuple(float(x) + 1.0 for x in batch.lon_bin_edges)
    path = write_shard(dataclasses.replace(batch, lon_bin_edges=edges), tmp_path / "b.safetensors")
    assert read_shard(path).lon_bin_edges == edges  # the bins travel with the shard
    with pytest.raises(FinetuneError, match="lon_bin_edges"):
        finetune(policy_dir, [path], [], tmp_path / "ft",
                 FinetuneConfig(method="direct-il", **{**FAST, "replay_ratio": 0.0}))  # fmt: skip
    assert not (tmp_path / "ft").exists()


def test_nan_targets_are_refused(policy_dir, triplet_shard, tmp_path):
    import dataclasses

    from services.augment.triplets import write_shard

    batch = triplet_shard[1]
    bad = {k: v.copy() for k, v in batch.anchor_targets.items()}
    bad["target_trajectory"][0, 5, 0] = np.nan
    path = write_shard(dataclasses.replace(batch, anchor_targets=bad), tmp_path / "bad.safetensors")
    with pytest.raises(FinetuneError, match="NaN"):
        finetune(policy_dir, [path], [], tmp_path / "ft",
                 FinetuneConfig(method="direct-il", **{**FAST, "replay_ratio": 0.0}))  # fmt: skip
    assert not (tmp_path / "ft").exists()


def test_bad_inputs(policy_dir, triplet_shard, tiny_dataset, tmp_path):
    cfg = FinetuneConfig(**FAST)
    with pytest.raises(FinetuneError, match="no triplet shards"):
        finetune(policy_dir, [], [tiny_dataset[0]], tmp_path / "a", cfg)
    with pytest.raises(FinetuneError, match="min_triplets"):
        finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "b",
                 FinetuneConfig(**{**FAST, "min_triplets": 1000}))  # fmt: skip
    with pytest.raises(FinetuneError, match="no replay data"):
        finetune(policy_dir, [triplet_shard[0]], [], tmp_path / "c", cfg)
    with pytest.raises(FinetuneError, match="no such shard"):
        finetune(policy_dir, [tmp_path / "missing.safetensors"], [], tmp_path / "d", cfg)
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "x").write_text("x")
    with pytest.raises(FileExistsError):
        finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "e", cfg)


def test_max_epochs_caps_the_budget_of_a_small_round():
    cfg = FinetuneConfig(steps=200, batch_size=32, max_epochs=25)
    assert cfg.steps_for(46) == 36  # ceil(25 * 46 / 32): 25 passes over 46 triplets
    assert cfg.steps_for(260) == 200  # a large round keeps the whole budget
    assert cfg.steps_for(4) == 25  # batches of 4: one pass per step
    assert FinetuneConfig(steps=200).steps_for(46) == 200  # no cap by default


def test_a_capped_run_takes_the_capped_steps(policy_dir, triplet_shard, tiny_dataset, tmp_path):
    cfg = FinetuneConfig(method="dtccl", **{**FAST, "steps": 50, "max_epochs": 0.5})
    res = finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft", cfg)
    expected = cfg.steps_for(res.metrics["triplets"])
    assert expected < 50
    assert res.metrics["steps_run"] == expected == len(res.metrics["steps"])


@pytest.mark.parametrize(
    "kw",
    [
        {"method": "bc"},
        {"tau": 0.0},
        {"w2": -1.0},
        {"steps": 0},
        {"batch_size": 0},
        {"replay_ratio": float("nan")},
        {"replay_ratio": 0.0, "stab_l2": 0.0},
        {"max_epochs": 0.0},
        {"max_epochs": float("inf")},
    ],
)
def test_config_validates(kw):
    with pytest.raises(ConfigError):
        FinetuneConfig(**kw)


def test_cli_finetune(policy_dir, triplet_shard, tiny_dataset, tmp_path, capsys):
    from dtccl_cli import main

    out = tmp_path / "ft"
    argv = ["finetune", "--policy", str(policy_dir), "--triplets", str(triplet_shard[0]),
            "--replay", str(tiny_dataset[0]), "--method", "augmented-il", "--steps", "2",
            "--batch-size", "4", "--threads", "1", "--out", str(out), "--json"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "augmented-il" and doc["triplets_per_step"] == 4
    assert load_checkpoint(doc["candidate"])[3]["extra"]["method"] == "augmented-il"
    argv[argv.index("--triplets") + 1] = str(tmp_path / "missing.safetensors")
    argv[argv.index("--out") + 1] = str(tmp_path / "ft2")
    assert main(argv) != 0
    assert "no such shard" in capsys.readouterr().err
