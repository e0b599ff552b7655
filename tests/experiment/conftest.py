"""Experiment fixtures: the tiny pretrained policy of ``tests/conftest.py`` driving hotspot
passes on the corridor (it fails there for real: a 2-epoch policy), and held-out sets."""

from __future__ import annotations

import pytest
from experiment_setup import CORRIDOR
from learning_setup import one_torch_thread  # noqa: F401 (autouse fixture)


@pytest.fixture(scope="session")
def corridor_passes(tiny_policy):
    """8 hotspot passes of the tiny policy on the corridor: its clips (a few events)."""
    from dtccl.fleet.passes import drive_passes, pass_specs
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner

    report = drive_passes(
        LearnedPlanner.from_checkpoint(tiny_policy), ExpertPlanner(),
        pass_specs(8, 1, CORRIDOR), "tiny@test", seed=1, label="train",
    )  # fmt: skip
    assert report.clips, "the tiny policy should be taken over on some corridor passes"
    return report


@pytest.fixture(scope="session")
def held_out(corridor_passes):
    """Held-out sets: two clips' scenes and two nominal corridor scenes."""
    from services.gate.harness import EvalSets, disengagement_scenarios
    from services.trainer.data import nominal_set

    clips = corridor_passes.clips[:2]
    return EvalSets(
        tuple(disengagement_scenarios(clips)),
        nominal_set(2, 5, CORRIDOR),
        tuple(c.metadata.clip_id for c in clips),
    )
