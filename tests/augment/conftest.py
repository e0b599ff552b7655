"""Augmentation fixtures: real fleet clips (the keep-heading planner taken over on the
corridor), a red-light clip made from a generated scene, and one augmentation of them all."""

from __future__ import annotations

from dataclasses import replace

import pytest
from augment_setup import clip_from_scenario, red_light_scene
from fleet_setup import drive


@pytest.fixture(scope="session")
def fleet_clips(tmp_path_factory):
    """(paths, records) of the clips a 2-bus corridor drive writes (triggered takeovers)."""
    from dtccl.clips import read_clip
    from dtccl.fleet.safety_driver import SafetyDriverConfig

    out = tmp_path_factory.mktemp("augment-fleet")
    quiet = replace(SafetyDriverConfig(), discretionary_per_km=0.0)
    # 0.5 km: three triggered takeovers (the fleet draws per-bus seeds since the batch
    # refills; 0.25 km gave one).
    report = drive(out, safety=quiet, km=0.5)
    assert len(report.clips) >= 2, "the keep-heading planner should be taken over twice"
    paths = list(report.clips)
    return paths, [read_clip(p) for p in paths]


@pytest.fixture(scope="session")
def red_light_clip():
    """The bus slows to a red light; the driver takes over 3 s after the replay start."""
    from dtccl.generation.generator import generate_scenarios, split_specs

    specs = split_specs("red_light", 3, seed=11, routes=["corridor-main"])
    scene = red_light_scene(generate_scenarios(specs), frame=60)
    return clip_from_scenario(scene, start=60, takeover=90, clip_id="red-light-test")


@pytest.fixture(scope="session")
def records(fleet_clips, red_light_clip):
    return [*fleet_clips[1], red_light_clip]


@pytest.fixture(scope="session")
def augmented(records):
    from services.augment.pipeline import augment_clips

    return augment_clips(records, seed=0)
