"""Checkpoints: exact round trip, every bad-input case, atomic and non-overwriting saves."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import load_file, save_file

from dtccl.planners.learned import checkpoint as ckpt
from dtccl.planners.learned.checkpoint import (
    CheckpointError,
    checkpoint_sha256,
    load_checkpoint,
    save_checkpoint,
)
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.model import PlutoModel
from dtccl.planners.learned.policy_bench import synthetic_batch

FC = FeatureConfig(max_agents=4, max_polylines=6)
MC = ModelConfig(d_model=32, num_heads=2, encoder_layers=1, decoder_layers=1)


def _model(seed: int = 0) -> PlutoModel:
    torch.manual_seed(seed)
    return PlutoModel(FC, MC)


def _save(directory: Path, seed: int = 0, **kwargs: Any) -> Path:
    kwargs.setdefault("metrics", {"val_ade": 1.25})
    return save_checkpoint(directory, _model(seed), FC, MC, **kwargs)


def _siblings(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


def test_round_trip_gives_identical_outputs(tmp_path: Path) -> None:
    model = _model().eval()
    path = save_checkpoint(
        tmp_path / "ckpt",
        model,
        FC,
        MC,
        metrics={"val_ade": 1.25, "epochs": 3},
        extra={"command": "dtccl train --epochs 3"},
    )
    assert sorted(p.name for p in path.iterdir()) == ["config.json", "model.safetensors"]
    loaded, fc, mc, meta = load_checkpoint(path)
    assert (fc, mc) == (FC, MC)
    assert not loaded.training
    batch = synthetic_batch(FC, MC, 5, seed=1)
    a, b = model.plan(batch), loaded.plan(batch)
    assert torch.equal(a.all_trajectories, b.all_trajectories)
    assert torch.equal(a.scores, b.scores)
    assert torch.equal(model.embed(batch), loaded.embed(batch))
    assert meta["metrics"] == {"val_ade": 1.25, "epochs": 3}
    assert meta["extra"] == {"command": "dtccl train --epochs 3"}
    assert meta["num_parameters"] == sum(p.numel() for p in model.parameters())
    assert meta["format_version"] == ckpt.FORMAT_VERSION
    assert meta["weights_sha256"] == checkpoint_sha256(path)
    assert _siblings(tmp_path) == ["ckpt"]  # no temporary directory left


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="nope: checkpoint directory does not exist"):
        load_checkpoint(tmp_path / "nope")


def test_missing_config(tmp_path: Path) -> None:
    path = _save(tmp_path / "c")
    (path / "config.json").unlink()
    with pytest.raises(CheckpointError, match=r"config\.json: config file missing"):
        load_checkpoint(path)


def test_missing_weights(tmp_path: Path) -> None:
    path = _save(tmp_path / "c")
    (path / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"model\.safetensors: weights file missing"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="weights file missing"):
        checkpoint_sha256(path)


def test_invalid_json(tmp_path: Path) -> None:
    path = _save(tmp_path / "c")
    (path / "config.json").write_text('{"format": "dtccl-pluto-checkpoint", ', encoding="utf-8")
    with pytest.raises(CheckpointError, match=r"config\.json: invalid JSON"):
        load_checkpoint(path)


def _edit_config(path: Path, edit) -> None:  # type: ignore[no-untyped-def]
    config_path = path / "config.json"
    config = json.loads(config_path.read_text(encoding="utf-8"))
    edit(config)
    config_path.write_text(json.dumps(config), encoding="utf-8")


def test_config_fields_that_do_not_match_the_code(tmp_path: Path) -> None:
    path = _save(tmp_path / "c")
    _edit_config(path, lambda c: c["model_config"].update(attention_kind="flash"))
    with pytest.raises(CheckpointError, match=r"config\.json: model_config: .*attention_kind"):
        load_checkpoint(path)
    path = _save(tmp_path / "d")
    _edit_config(path, lambda c: c["feature_config"].pop("radius"))
    with pytest.raises(CheckpointError, match=r"config\.json: feature_config: .*radius"):
        load_checkpoint(path)
    path = _save(tmp_path / "e")
    _edit_config(path, lambda c: c["model_config"].update(num_heads=5))  # 32 % 5 != 0
    with pytest.raises(CheckpointError, match=r"model_config: .*divisible"):
        load_checkpoint(path)
    path = _save(tmp_path / "f")
    _edit_config(path, lambda c: c.update(format_version=99))
    with pytest.raises(CheckpointError, match="format_version"):
        load_checkpoint(path)


def test_corrupt_weights_fail_the_sha256_check(tmp_path: Path) -> None:
    path = _save(tmp_path / "c")
    weights = path / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"model\.safetensors: sha256 .* does not match"):
        load_checkpoint(path)


def test_weights_that_do_not_match_the_model(tmp_path: Path) -> None:
    path = _save(tmp_path / "c")
    # Shapes: the configs now describe a wider model than the weights hold.
    _edit_config(path, lambda c: c["model_config"].update(d_model=64))
    with pytest.raises(CheckpointError, match=r"model\.safetensors: .*shape \(32,\) in file"):
        load_checkpoint(path)
    # Names: a renamed tensor (with a consistent sha256, so only the names are wrong).
    path = _save(tmp_path / "d")
    weights = path / "model.safetensors"
    state = load_file(str(weights))
    state["renamed.weight"] = state.pop("score_head.0.weight")
    save_file(state, str(weights))
    _edit_config(path, lambda c: c.update(weights_sha256=checkpoint_sha256(path)))
    with pytest.raises(CheckpointError, match=r"missing tensors \['score_head\.0\.weight'\]"):
        load_checkpoint(path)


def test_existing_checkpoint_is_not_overwritten(tmp_path: Path) -> None:
    path = _save(tmp_path / "c", seed=0)
    sha = checkpoint_sha256(path)
    with pytest.raises(FileExistsError, match="already exists"):
        _save(tmp_path / "c", seed=1)
    assert checkpoint_sha256(path) == sha
    _save(tmp_path / "c", seed=1, overwrite=True)
    assert checkpoint_sha256(path) != sha
    assert load_checkpoint(path)[3]["weights_sha256"] == checkpoint_sha256(path)
    assert _siblings(tmp_path) == ["c"]


def test_failed_save_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="strict JSON"):
        _save(tmp_path / "c", metrics={"val_ade": float("nan")})
    assert _siblings(tmp_path) == []

    def broken(*args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(ckpt, "save_file", broken)
    with pytest.raises(OSError, match="disk full"):
        _save(tmp_path / "c")
    assert _siblings(tmp_path) == []


def test_failed_overwrite_keeps_the_old_checkpoint(tmp_path: Path) -> None:
    path = _save(tmp_path / "c", seed=0)
    sha = checkpoint_sha256(path)
    with pytest.raises(ValueError, match="strict JSON"):
        _save(tmp_path / "c", seed=1, overwrite=True, metrics={"bad": object()})
    assert checkpoint_sha256(path) == sha
    load_checkpoint(path)
    assert _siblings(tmp_path) == ["c"]


def test_configs_must_be_the_models_own(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="differ from the model"):
        save_checkpoint(tmp_path / "c", _model(), FeatureConfig(), MC, metrics={})
    assert _siblings(tmp_path) == []
