"""The learning recipe end to end on a tiny run: dataset build -> pretrain -> closed loop.

Real parts throughout: the expert drives generated corridor scenarios, shards are real
``.npz`` files, the model trains for real, and the learned planner drives the simulator.
"""

from __future__ import annotations

import itertools
import json
import shutil
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
from learning_setup import TINY, TRAIN

from dtccl.atomic import write_json_atomic
from dtccl.imitation.dataset import (
    MANIFEST,
    DatasetConfig,
    DatasetError,
    build_dataset,
    dataset_summary,
    load_dataset,
    sample_frames,
)
from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.checkpoint import CheckpointError, load_checkpoint
from dtccl.planners.learned.optim import lr_factor
from dtccl.planners.learned.planner import LearnedPlanner
from services.trainer.pretrain import PretrainConfig, pretrain


def test_sample_frames_leave_full_history_and_future():
    frames = sample_frames(171, 20, 2)
    assert frames[0] == 20 and frames[-1] == 90 and np.all(np.diff(frames) == 2)
    with pytest.raises(ValueError, match="80 future steps"):
        sample_frames(90, 20, 1)


def test_dataset_has_the_planned_mix_shards_and_splits(tiny_dataset):
    out, manifest = tiny_dataset
    per_scenario = len(sample_frames(171, 20, TINY.frame_stride))
    summary = dataset_summary(manifest)
    assert summary["samples"] >= TINY.samples
    assert summary["samples"] == summary["scenarios"] * per_scenario
    assert summary["shards"] == manifest["num_shards"] == len(list(out.glob("shard-*.npz")))
    assert summary["val_samples"] > 0 and summary["train_samples"] > 0
    # 25 % of the scenarios are hotspots here (a few percent by default).
    assert 0.1 < summary["hotspot_fraction"] < 0.4
    assert not list(out.glob("*.tmp"))
    train, val = load_dataset(out, "train"), load_dataset(out, "val")
    assert train.num_samples + val.num_samples == summary["samples"]
    names = {s["file"]: s for s in manifest["shards"]}
    assert not set(names[f]["scenarios"][0] for f in names if names[f]["split"] == "val") & set(
        names[f]["scenarios"][0] for f in names if names[f]["split"] == "train"
    )
    for key in (*bk.FEATURE_KEYS, *bk.TARGET_KEYS):
        assert len(train.arrays[key]) == train.num_samples
    assert np.all(np.isfinite(train.arrays[bk.TARGET_TRAJECTORY]))


def test_targets_match_the_expert_log_seen_from_the_bus(tiny_dataset):
    """The stored target is the logged drive that followed, in the ego frame."""
    data = load_dataset(tiny_dataset[0], "all")
    traj = data.arrays[bk.TARGET_TRAJECTORY]
    # The bus drives forward: the target's x grows, and its heading stays a unit vector.
    assert np.all(traj[:, -1, 0] >= traj[:, 0, 0] - 0.5)
    assert np.allclose(np.hypot(traj[..., 2], traj[..., 3]), 1.0, atol=1e-3)
    lon = data.arrays[bk.TARGET_LON]
    dist = np.sum(np.linalg.norm(np.diff(traj[..., :2], axis=1), axis=-1), 1)
    dist += np.linalg.norm(traj[:, 0, :2], axis=-1)
    assert np.array_equal(lon, np.digitize(dist, data.lon_bin_edges))


def test_rebuild_resumes_without_regenerating(tiny_dataset):
    # A complete build is only read, its manifest included: the experiment's variant workers
    # open one at the same time (two processes rewriting the manifest once collided).
    out, manifest = tiny_dataset
    stamps = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    again = build_dataset(out, TINY)
    assert again["shards"] == manifest["shards"]
    assert stamps == {p.name: p.stat().st_mtime_ns for p in out.iterdir()}


def test_writers_of_one_json_file_do_not_collide(tmp_path):
    path = tmp_path / "dataset.json"

    def write(writer: int) -> None:
        for j in range(200):
            write_json_atomic(path, {"writer": writer, "j": j})

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(write, range(4)))  # re-raises a writer's error
    assert json.loads(path.read_text())["j"] == 199
    assert [p.name for p in tmp_path.iterdir()] == ["dataset.json"]  # no temp files left


def test_rebuild_with_another_config_is_refused(tiny_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset[0], out)
    other = DatasetConfig(**{**TINY.to_dict(), "seed": 4})
    with pytest.raises(DatasetError, match="another configuration"):
        build_dataset(out, other)


def test_a_corrupt_shard_is_named(tiny_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset[0], out)
    victim = sorted(out.glob("shard-*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(DatasetError, match=victim.name):
        load_dataset(out, "all", verify=True)
    with pytest.raises(DatasetError, match=victim.name):
        load_dataset(out, "all")
    (out / MANIFEST).write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_dataset(out, "train")


def test_dataset_is_deterministic_under_its_seed(tmp_path):
    small = DatasetConfig(**{**TINY.to_dict(), "samples": 16, "val_every": 2})
    a = load_dataset(build_dataset(tmp_path / "a", small) and tmp_path / "a", "all")
    b = load_dataset(build_dataset(tmp_path / "b", small) and tmp_path / "b", "all")
    for key in (*bk.FEATURE_KEYS, *bk.TARGET_KEYS):
        assert np.array_equal(a.arrays[key], b.arrays[key]), key


def test_lr_schedule_warms_up_then_decays_to_min():
    total, warmup = 100, 10
    f = [lr_factor(s, total, warmup, 1e-3) for s in range(total + 1)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(f[10:]))
    assert f[-1] == pytest.approx(1e-3)


def test_pretrain_learns_and_writes_checkpoints(tiny_run):
    out, doc = tiny_run
    epochs = doc["epochs"]
    assert len(epochs) == TRAIN.epochs
    assert epochs[-1]["train"]["loss"] < epochs[0]["train"]["loss"]
    for name in ("last", "best"):
        model, fc, _, meta = load_checkpoint(out / name)
        assert meta["metrics"]["epoch"] >= 1 and fc == model.feature_config
    metrics = json.loads((out / "metrics.json").read_text())
    assert [e["epoch"] for e in metrics["epochs"]] == [1, 2]


def test_pretrain_is_deterministic_and_resume_continues_exactly(tiny_dataset, tiny_run, tmp_path):
    one = PretrainConfig(**{**TRAIN.to_dict(), "epochs": 1})
    pretrain(tiny_dataset[0], tmp_path / "r", one)
    # Resuming the 1-epoch run under the 2-epoch config is refused (schedule differs) ...
    from dtccl.planners.learned.config import ConfigError

    with pytest.raises(ConfigError, match="another config"):
        pretrain(tiny_dataset[0], tmp_path / "r", TRAIN, resume=True)
    # ... while a 2-epoch run stopped after epoch 1 and resumed matches the straight run.
    straight = load_checkpoint(tiny_run[0] / "last")[0].state_dict()
    part = tmp_path / "p"
    pretrain(tiny_dataset[0], part, TRAIN, stop_after=1)
    state = torch.load(part / "train_state.pt", weights_only=False)
    assert state["epoch"] == 0  # finished epochs are 0-based in the state file
    pretrain(tiny_dataset[0], part, TRAIN, resume=True)
    resumed = load_checkpoint(part / "last")[0].state_dict()
    for k, v in straight.items():
        assert torch.equal(v, resumed[k]), k


def test_pretrain_refuses_a_used_directory_and_nan_data(tiny_dataset, tiny_run, tmp_path):
    with pytest.raises(FileExistsError):
        pretrain(tiny_dataset[0], tiny_run[0], TRAIN)
    bad = tmp_path / "nan"
    shutil.copytree(tiny_dataset[0], bad)
    for shard in bad.glob("shard-*.npz"):
        with np.load(shard) as z:
            arrays = {k: z[k] for k in z.files}
        arrays[bk.TARGET_TRAJECTORY][:] = np.nan
        np.savez(shard, **arrays)
    with pytest.raises(FloatingPointError):
        pretrain(bad, tmp_path / "run", TRAIN)
    assert not (tmp_path / "run" / "last").exists()


def test_learned_planner_drives_closed_loop(tiny_run, corridor_scenarios):
    from dtccl.evaluation import evaluate_planner

    planner = LearnedPlanner.from_checkpoint(tiny_run[0] / "best", device="cpu")
    assert planner.may_see_future is False
    report = evaluate_planner(planner, corridor_scenarios[:2], reactive=False)
    assert len(report.scores) == 2
    assert all(0.0 <= s.score <= 1.0 for s in report.scores)
    assert planner.call_seconds  # timed through the public interface


def test_missing_policy_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="nowhere"):
        LearnedPlanner.from_checkpoint(tmp_path / "nowhere")


def test_dagger_labels_the_policys_own_states_with_the_expert_plan(tiny_run, tmp_path):
    from dtccl.imitation.dagger import build_dagger_dataset, dagger_frames
    from dtccl.planners.learned.checkpoint import checkpoint_sha256

    policy = tiny_run[0] / "best"
    config = DatasetConfig(**{**TINY.to_dict(), "samples": 20, "frame_stride": 15})
    manifest = build_dagger_dataset(tmp_path / "dag", policy, config)
    frames = dagger_frames(171, 20, 15)
    assert frames[-1] == 155  # past the last frame with a logged 80-step future (90)
    summary = dataset_summary(manifest)
    assert summary["samples"] == summary["scenarios"] * len(frames)
    assert manifest["policy_sha256"] == checkpoint_sha256(policy)
    data = load_dataset(tmp_path / "dag", "all")
    assert np.all(np.isfinite(data.arrays[bk.TARGET_TRAJECTORY]))
    assert set(np.unique(data.arrays["frame"])) == set(frames.tolist())
    # The same directory with another labelling policy is refused.
    other = tmp_path / "other"
    shutil.copytree(policy, other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["weights_sha256"] = "0" * 64
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises((DatasetError, CheckpointError)):
        build_dagger_dataset(tmp_path / "dag", other, config)


def test_pretrain_on_the_union_of_datasets(tiny_dataset, tmp_path):
    small = PretrainConfig(**{**TRAIN.to_dict(), "epochs": 1})
    doc = pretrain([tiny_dataset[0], tiny_dataset[0]], tmp_path / "u", small)
    single = load_dataset(tiny_dataset[0], "train").num_samples
    assert doc["train_samples"] == 2 * single
