"""Hotspot passes: the same safety driver, mining and clips as a fleet drive."""

from __future__ import annotations

import numpy as np
from experiment_setup import CORRIDOR

from dtccl.fleet.passes import drive_passes, pass_specs
from dtccl.planners.expert import ExpertPlanner
from dtccl.planners.learned.planner import LearnedPlanner
from services.augment.replay_filter import check_replayable


def test_passes_cover_the_kinds_and_cut_replayable_clips(corridor_passes):
    r = corridor_passes
    assert r.scenes == 8 and sum(r.scenes_per_kind.values()) == 8
    assert len(r.scenes_per_kind) == 6  # every hotspot kind of the corridor, in turn
    assert sum(r.events_per_kind.values()) == len(r.clips)
    ids = [c.metadata.clip_id for c in r.clips]
    assert len(set(ids)) == len(ids) and all(i.startswith("train-") for i in ids)
    for clip in r.clips:
        assert check_replayable(clip) is None, clip.metadata.clip_id
        assert clip.metadata.bus_id == "train"
    assert r.km > 0
    doc = r.as_dict()
    assert doc["events"] == len(r.clips) and doc["scenes"] == 8


def test_passes_are_deterministic(tiny_policy):
    def run():
        return drive_passes(
            LearnedPlanner.from_checkpoint(tiny_policy), ExpertPlanner(),
            pass_specs(2, 4, CORRIDOR), "tiny@test", seed=4,
        )  # fmt: skip

    a, b = run(), run()
    assert [c.metadata.clip_id for c in a.clips] == [c.metadata.clip_id for c in b.clips]
    for x, y in zip(a.clips, b.clips, strict=True):
        np.testing.assert_array_equal(x.scenario.ego_log, y.scenario.ego_log)
        np.testing.assert_array_equal(x.status, y.status)


def test_expert_is_not_taken_over_on_passes():
    """The human's own driving gives no events: the passes' clips are the planner's."""
    report = drive_passes(
        ExpertPlanner(), ExpertPlanner(), pass_specs(6, 2, CORRIDOR), "expert@test", seed=2
    )
    assert report.clips == ()
