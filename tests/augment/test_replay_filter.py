"""Replay filtering on real fleet clips: planner failures are kept, casual takeovers are not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from fleet_setup import KeepHeadingPlanner, drive

from dtccl.clips import read_clip
from dtccl.clips.record import STATUS_CRUISE
from dtccl.fleet.safety_driver import SafetyDriverConfig
from dtccl.planners.expert import ExpertPlanner
from services.augment.replay_filter import (
    CASUAL,
    KEPT,
    REASONS,
    UNUSABLE,
    ReplayConfig,
    perturbed_scenarios,
    replay_verdicts,
)

FAST = ReplayConfig(runs=3)


@pytest.fixture(scope="module")
def failure_paths(fleet_clips):
    """Clip files of the keep-heading planner taken over for real reasons (conftest)."""
    paths, _ = fleet_clips
    return list(paths[:2])


@pytest.fixture(scope="module")
def failure_clips(fleet_clips):
    return list(fleet_clips[1][:2])


@pytest.fixture(scope="module")
def casual_clips(tmp_path_factory):
    """Clips of discretionary takeovers: the expert drives, the driver takes over anyway."""
    jumpy = replace(SafetyDriverConfig(), discretionary_per_km=40.0, discretionary_s=(2.5, 4.0))
    report = drive(
        tmp_path_factory.mktemp("casual"),
        planner=ExpertPlanner(),
        buses=1,
        km=0.15,
        seed=4,
        safety=jumpy,
    )
    clips = [read_clip(p) for p in report.clips]
    assert clips and all(c.metadata.trigger_reason == "discretionary" for c in clips)
    return clips[:2]


def test_planner_failures_are_kept_with_their_reasons(failure_clips) -> None:
    verdicts = replay_verdicts(failure_clips, KeepHeadingPlanner(), ExpertPlanner(), config=FAST)
    for clip, v in zip(failure_clips, verdicts, strict=True):
        assert v.clip_id == clip.metadata.clip_id
        assert v.verdict == KEPT, v.detail
        assert v.failures >= FAST.failures_to_keep and v.runs == 3
        assert v.reasons and all(name in REASONS for name, _ in v.reasons)
        assert v.detail.startswith("planner failed in")
        for o in v.outcomes:
            if o.failed:
                assert clip.scenario.history_steps <= o.first_failure_frame < clip.num_frames


def test_the_same_scenes_are_casual_for_a_planner_that_copes(failure_clips) -> None:
    verdicts = replay_verdicts(failure_clips, ExpertPlanner(), ExpertPlanner(), config=FAST)
    assert [v.verdict for v in verdicts] == [CASUAL] * len(failure_clips)
    assert all(v.failures == 0 and v.detail.startswith("casual") for v in verdicts)


def test_discretionary_takeovers_are_casual(casual_clips) -> None:
    verdicts = replay_verdicts(casual_clips, ExpertPlanner(), ExpertPlanner(), config=FAST)
    assert [v.verdict for v in verdicts] == [CASUAL] * len(casual_clips)
    assert all(v.trigger_reason == "discretionary" for v in verdicts)


def test_the_same_seed_gives_the_same_verdicts(failure_clips) -> None:
    clip = failure_clips[:1]
    a = replay_verdicts(clip, KeepHeadingPlanner(), ExpertPlanner(), config=FAST, seed=9)
    b = replay_verdicts(clip, KeepHeadingPlanner(), ExpertPlanner(), config=FAST, seed=9)
    assert [v.as_dict() for v in a] == [v.as_dict() for v in b]


def test_perturbations_are_small_seeded_and_the_first_run_is_the_clip(failure_clips) -> None:
    clip = failure_clips[0]
    config = ReplayConfig(runs=4)
    runs = perturbed_scenarios(clip, config, seed=1)
    again = perturbed_scenarios(clip, config, seed=1)
    h = clip.scenario.history_steps
    assert runs[0] is clip.scenario and len(runs) == 4
    for sc, twin in zip(runs[1:], again[1:], strict=True):
        np.testing.assert_array_equal(sc.ego_log, twin.ego_log)
        delta = np.abs(sc.ego_log[h, :4] - clip.scenario.ego_log[h, :4])
        assert np.all(delta <= np.array(config.ego_noise) + 1e-12) and delta.any()
        np.testing.assert_array_equal(sc.ego_log[:h], clip.scenario.ego_log[:h])


def test_unusable_clips_get_a_reason_not_an_exception(failure_clips) -> None:
    clip = failure_clips[0]
    k = clip.metadata.takeover_frame
    short_cruise = np.array(clip.status)
    short_cruise[k - 5 : k] = 1  # off frames inside the pre-takeover window
    bad_window = replace(clip, status=short_cruise)
    unknown_map = replace(clip, scenario=replace(clip.scenario, network="no-such-network"))
    verdicts = replay_verdicts(
        [bad_window, unknown_map], ExpertPlanner(), ExpertPlanner(), config=FAST
    )
    assert [v.verdict for v in verdicts] == [UNUSABLE, UNUSABLE]
    assert "pre-takeover window" in verdicts[0].detail
    assert verdicts[1].detail.startswith("unusable: unknown network 'no-such-network'")
    assert np.all(clip.status[clip.scenario.history_steps : k] == STATUS_CRUISE)


def test_config_validates_itself() -> None:
    with pytest.raises(ValueError, match="runs"):
        ReplayConfig(runs=0)
    with pytest.raises(ValueError, match="keep_fraction"):
        ReplayConfig(keep_fraction=0.0)
    assert ReplayConfig(runs=5, keep_fraction=0.6).failures_to_keep == 3


def test_cli_clips_replay_gives_a_verdict_per_file(failure_paths, tmp_path) -> None:
    import json
    import subprocess
    import sys

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a clip")
    proc = subprocess.run(
        [sys.executable, "-m", "dtccl_cli", "clips", "replay", failure_paths[0], str(junk)]
        + ["--runs", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert [c["file"] for c in doc["clips"]] == [failure_paths[0], str(junk)]
    assert doc["clips"][0]["verdict"] in (KEPT, CASUAL) and doc["clips"][0]["runs"] == 2
    assert (
        doc["clips"][1]["verdict"] == UNUSABLE and "not an MCAP file" in doc["clips"][1]["detail"]
    )
