"""Checkpoints of the learned planner: ``model.safetensors`` + ``config.json``, written atomically.

Layout of a checkpoint directory::

    <directory>/model.safetensors   the state dict (tensor name → tensor)
    <directory>/config.json         format + version, feature and model configs, the weights'
                                    sha256 and size, parameter count, metrics, extra

``save_checkpoint`` writes both files into a temporary directory beside the target, fsyncs
them and renames the directory into place, so a reader sees either no checkpoint or a
complete one. An existing checkpoint is never replaced unless ``overwrite=True``, and then
only after the new one is fully written. ``load_checkpoint`` checks everything it reads and
raises ``CheckpointError`` naming the file and the problem.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from dtccl.errors import UserFacingError
from dtccl.planners.learned.config import ConfigError, FeatureConfig, ModelConfig
from dtccl.planners.learned.model import PlutoModel

FORMAT = "dtccl-pluto-checkpoint"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
MODEL_CLASS = "PlutoModel"


class CheckpointError(UserFacingError, ValueError):
    """A checkpoint directory is missing, incomplete, corrupt or does not match the code."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def checkpoint_sha256(directory: str | os.PathLike[str]) -> str:
    """sha256 (hex) of the checkpoint's weights file, as recorded in its ``config.json``.

    Computed from the file itself (not read from the config); ``CheckpointError`` if absent.
    """
    weights = Path(directory) / WEIGHTS_FILE
    if not weights.is_file():
        raise CheckpointError(f"{weights}: weights file missing")
    return _sha256(weights)


def save_checkpoint(
    directory: str | os.PathLike[str],
    model: PlutoModel,
    feature_config: FeatureConfig,
    model_config: ModelConfig,
    *,
    metrics: dict[str, Any],
    extra: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``model`` with its configs into ``directory`` (atomically); returns the path.

    ``metrics`` and ``extra`` (e.g. the producing command, dataset ids) must be strict JSON
    (no NaN / inf: use ``None``). Raises ``FileExistsError`` if ``directory`` exists and
    ``overwrite`` is false; on any failure nothing is left behind and an existing checkpoint
    is untouched.
    """
    target = Path(directory)
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target}: checkpoint already exists (pass overwrite=True)")
    if target.exists() and not target.is_dir():
        raise FileExistsError(f"{target}: exists and is not a checkpoint directory")
    if (feature_config, model_config) != (model.feature_config, model.model_config):
        raise ValueError(f"{target}: the configs given differ from the model's own configs")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        state = {
            name: tensor.detach().to("cpu", copy=True).contiguous()
            for name, tensor in model.state_dict().items()
        }
        weights = tmp / WEIGHTS_FILE
        save_file(state, str(weights), metadata={"format": FORMAT})
        _fsync(weights)
        config = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "model_class": MODEL_CLASS,
            "feature_config": feature_config.to_dict(),
            "model_config": model_config.to_dict(),
            "weights_file": WEIGHTS_FILE,
            "weights_sha256": _sha256(weights),
            "weights_bytes": weights.stat().st_size,
            "num_parameters": sum(p.numel() for p in model.parameters()),
            "torch_version": torch.__version__,
            "metrics": metrics,
            "extra": extra or {},
        }
        try:
            text = json.dumps(config, indent=2, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{target}: metrics / extra are not strict JSON: {exc}") from exc
        config_path = tmp / CONFIG_FILE
        config_path.write_text(text + "\n", encoding="utf-8")
        _fsync(config_path)
        _fsync(tmp)
        _install(tmp, target, overwrite=overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync(target.parent)
    return target


def _install(tmp: Path, target: Path, *, overwrite: bool) -> None:
    """Rename the complete ``tmp`` to ``target``; an old ``target`` goes only after that."""
    if not target.exists():
        try:
            os.rename(tmp, target)  # fails if a non-empty directory appeared meanwhile
        except OSError as exc:
            raise FileExistsError(f"{target}: checkpoint appeared while saving ({exc})") from exc
        return
    if not overwrite:
        raise FileExistsError(f"{target}: checkpoint already exists (pass overwrite=True)")
    backup = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    os.rmdir(backup)
    os.rename(target, backup)
    try:
        os.rename(tmp, target)
    except BaseException:
        os.rename(backup, target)  # put the old checkpoint back
        raise
    shutil.rmtree(backup, ignore_errors=True)


def _read_config(directory: Path) -> dict[str, Any]:
    path = directory / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"{path}: config file missing")
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: invalid JSON: {exc}") from exc
    if not isinstance(config, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(config).__name__}")
    if config.get("format") != FORMAT:
        raise CheckpointError(f"{path}: 'format' is {config.get('format')!r}, expected {FORMAT!r}")
    if config.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: 'format_version' {config.get('format_version')!r} is not supported "
            f"(this code reads {FORMAT_VERSION})"
        )
    if config.get("model_class") != MODEL_CLASS:
        raise CheckpointError(
            f"{path}: 'model_class' is {config.get('model_class')!r}, expected {MODEL_CLASS!r}"
        )
    for key in ("feature_config", "model_config", "weights_sha256"):
        if key not in config:
            raise CheckpointError(f"{path}: field {key!r} missing")
    return config


def load_checkpoint(
    directory: str | os.PathLike[str], map_location: str | torch.device = "cpu"
) -> tuple[PlutoModel, FeatureConfig, ModelConfig, dict[str, Any]]:
    """Load a checkpoint: ``(model in eval mode on map_location, feature cfg, model cfg, meta)``.

    ``meta`` is the parsed ``config.json`` plus ``"path"``. Raises ``CheckpointError`` for a
    missing directory / file, invalid JSON, configs that do not match the code, a sha256
    mismatch, or tensors whose names / shapes do not match the model.
    """
    root = Path(directory)
    if not root.is_dir():
        raise CheckpointError(f"{root}: checkpoint directory does not exist")
    config = _read_config(root)
    config_path = root / CONFIG_FILE
    try:
        feature_config = FeatureConfig.from_dict(config["feature_config"])
    except ConfigError as exc:
        raise CheckpointError(f"{config_path}: feature_config: {exc}") from exc
    try:
        model_config = ModelConfig.from_dict(config["model_config"])
    except ConfigError as exc:
        raise CheckpointError(f"{config_path}: model_config: {exc}") from exc

    weights = root / WEIGHTS_FILE
    if not weights.is_file():
        raise CheckpointError(f"{weights}: weights file missing")
    actual = _sha256(weights)
    if actual != config["weights_sha256"]:
        raise CheckpointError(
            f"{weights}: sha256 {actual} does not match {config['weights_sha256']} recorded in "
            f"{config_path} (corrupt or replaced weights)"
        )
    try:
        state = load_file(str(weights), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights}: unreadable safetensors file: {exc}") from exc

    model = PlutoModel(feature_config, model_config)
    expected = model.state_dict()
    problems = []
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing:
        problems.append(f"missing tensors {missing}")
    if unexpected:
        problems.append(f"unexpected tensors {unexpected}")
    for name in sorted(set(expected) & set(state)):
        if tuple(state[name].shape) != tuple(expected[name].shape):
            problems.append(
                f"{name}: shape {tuple(state[name].shape)} in file, "
                f"{tuple(expected[name].shape)} in the model"
            )
    if problems:
        raise CheckpointError(
            f"{weights}: weights do not match PlutoModel({model_config}): " + "; ".join(problems)
        )
    model.load_state_dict(state, strict=True)
    model.to(map_location).eval()
    meta = dict(config)
    meta["path"] = str(root)
    return model, feature_config, model_config, meta
