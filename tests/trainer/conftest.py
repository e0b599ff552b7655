"""Fine-tuning fixtures: a real triplet shard (a red-light clip augmented) and the tiny
pretrained policy of ``tests/conftest.py``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from learning_setup import one_torch_thread  # noqa: F401 (autouse fixture)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "augment"))


@pytest.fixture(scope="session")
def triplet_shard(tmp_path_factory):
    """(path, batch) of one shard: the triplets of a red-light takeover clip."""
    from augment_setup import clip_from_scenario, red_light_scene

    from dtccl.generation.generator import generate_scenarios, split_specs
    from services.augment.pipeline import augment_clips
    from services.augment.triplets import write_shard

    specs = split_specs("red_light", 3, seed=11, routes=["corridor-main"])
    scene = red_light_scene(generate_scenarios(specs), frame=60)
    clip = clip_from_scenario(scene, start=60, takeover=90, clip_id="red-light-ft")
    result = augment_clips([clip], seed=0)
    assert len(result.batch) >= 4, "the red-light clip should give a few triplets"
    path = tmp_path_factory.mktemp("triplets") / "red-light-ft.triplets.safetensors"
    return write_shard(result.batch, path), result.batch


@pytest.fixture(scope="session")
def policy_dir(tiny_run):
    return tiny_run[0] / "last"
