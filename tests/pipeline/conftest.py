"""Pipeline fixtures: the tiny pretrained policy of ``tests/conftest.py`` as the base policy,
its real takeover clips on the corridor as MCAP files, and a prepared pipeline state (clips
ingested, replay-filtered and augmented in-process) that each test copies, so that the
expensive stages run once per session."""

from __future__ import annotations

import shutil

import pytest
from learning_setup import one_torch_thread  # noqa: F401 (autouse fixture)
from pipeline_setup import CORRIDOR, Pipeline, choose_modulus, make_pipeline


@pytest.fixture(scope="session")
def clip_files(tiny_policy, tmp_path_factory):
    """The tiny policy's takeover clips on 8 corridor hotspot passes, written as MCAP files,
    named by the version string a bus would report (``<dir>@<sha12>``)."""
    from dtccl.clips.writer import write_clip
    from dtccl.fleet.fleet import policy_version
    from dtccl.fleet.passes import drive_passes, pass_specs
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner

    report = drive_passes(
        LearnedPlanner.from_checkpoint(tiny_policy), ExpertPlanner(),
        pass_specs(8, 1, CORRIDOR), policy_version(tiny_policy), seed=1, label="pipe",
    )  # fmt: skip
    assert len(report.clips) >= 2, "the tiny policy should be taken over on the corridor"
    out = tmp_path_factory.mktemp("clips")
    return [write_clip(r, out / f"{r.metadata.clip_id}.mcap") for r in report.clips[:4]]


@pytest.fixture(scope="session")
def prepared(tiny_policy, tiny_dataset, clip_files, tmp_path_factory) -> Pipeline:
    """Clips ingested, replayed and augmented in-process (the stage functions, no broker),
    with a held-out modulus that leaves at least one kept clip for training and one for the
    gate."""
    from services.pipeline.stages.augment import augment
    from services.pipeline.stages.replay import replay_filter

    root = tmp_path_factory.mktemp("prepared")
    p = make_pipeline(root, tiny_policy, tiny_dataset[0], holdout_modulus=2)
    ids = p.ingest(clip_files)
    kept = [c for c in ids if replay_filter(p.ctx, c).ok]
    assert kept, "the tiny policy's takeovers should replay as its failures"
    modulus = choose_modulus(kept)
    p = p.with_settings(holdout_modulus=modulus)
    for c in kept:
        augment(p.ctx, c)
    p.ctx.registry.dispose()
    return p


@pytest.fixture
def pipeline(prepared, tmp_path) -> Pipeline:
    """A private copy of the prepared state (database, store, unpacked policies)."""
    shutil.copytree(prepared.root, tmp_path / "data")
    return prepared.moved_to(tmp_path / "data")
