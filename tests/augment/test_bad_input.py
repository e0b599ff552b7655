"""Bad clips get a verdict that says why, never an exception that kills a worker."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from services.augment.pipeline import AugmentConfig, augment_clip, augment_clip_file, augment_clips


def verdict_of(record, **kw) -> str:
    result = augment_clip(record, **kw)
    assert len(result.clips) == 1 and len(result.batch) == 0
    return str(result.clips[0].verdict)


def test_no_cruise_frames_before_the_takeover(fleet_clips) -> None:
    record = fleet_clips[1][0]
    meta = replace(record.metadata, takeover_frame=record.scenario.history_steps)
    status = record.status.copy()
    status[record.scenario.history_steps :] = 1
    assert verdict_of(replace(record, metadata=meta, status=status)) == (
        "unusable: no cruise frames before the takeover (replay start 20, takeover at frame 20)"
    )


def test_history_too_short(fleet_clips) -> None:
    record = fleet_clips[1][0]
    # The replay would start at frame 2 and the takeover come at frame 8: no frame has the
    # 10 frames of history the features need.
    sc = replace(record.scenario, history_steps=2)
    meta = replace(record.metadata, takeover_frame=8)
    status = record.status.copy()
    status[8:] = 1
    verdict = verdict_of(replace(record, scenario=sc, metadata=meta, status=status))
    assert verdict == (
        "unusable: no usable frame before the takeover: history too short (frames 2, 7)"
    )


def test_non_finite_states(fleet_clips) -> None:
    record = fleet_clips[1][0]
    ego = record.scenario.ego_log.copy()
    ego[30, 1] = np.nan
    verdict = verdict_of(replace(record, scenario=replace(record.scenario, ego_log=ego)))
    assert verdict == "unusable: invalid clip: ego_log holds non-finite values"


def test_no_human_plans(fleet_clips) -> None:
    record = fleet_clips[1][0]
    plans = np.full_like(record.human_plans, np.nan)
    verdict = verdict_of(replace(record, human_plans=plans))
    assert verdict.startswith(
        "unusable: no usable frame before the takeover: no human plan at this frame (frames 20, "
    )


def test_unknown_network_cannot_be_reconstructed(fleet_clips) -> None:
    record = fleet_clips[1][0]
    verdict = verdict_of(replace(record, scenario=replace(record.scenario, network="atlantis")))
    assert verdict.startswith("unusable: cannot reconstruct the scene:") and "atlantis" in verdict


def test_clip_ending_right_after_the_takeover_skips_the_late_frames(fleet_clips) -> None:
    record = fleet_clips[1][0]
    result = augment_clip(record, AugmentConfig(stride=1))
    clip = result.clips[0]
    late = [s for s in clip.skipped if "checker needs" in s.reason]
    last = record.num_frames - 1
    assert all(s.frame + 30 > last for s in late)
    assert clip.verdict.usable


def test_unreadable_files_are_verdicts(tmp_path, fleet_clips) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    result = augment_clip_file(junk)
    assert str(result.clips[0].verdict).startswith("unusable: unreadable clip:")
    assert len(result.batch) == 0
    missing = augment_clip_file(tmp_path / "missing.mcap")
    assert str(missing.clips[0].verdict).startswith("unusable: unreadable clip:")
    cut = tmp_path / "cut.mcap"
    data = Path(fleet_clips[0][0]).read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    assert not augment_clip_file(cut).clips[0].verdict.usable


def test_one_bad_clip_does_not_take_the_others_down(fleet_clips, monkeypatch) -> None:
    good, other = fleet_clips[1][:2]
    bad = replace(good, metadata=replace(good.metadata, takeover_frame=5))
    result = augment_clips([bad, other])
    assert not result.clips[0].verdict.usable and result.clips[1].verdict.usable
    assert len(result.batch) == len(result.clips[1].triplets) > 0
    # An error nobody foresaw inside the batched run: retried clip by clip, isolated.
    from services.augment import pipeline

    real = pipeline.observe_anchors

    def flaky(items, cfg):
        if any(it.clip_id == good.metadata.clip_id for it in items):
            raise RuntimeError("boom")
        return real(items, cfg)

    monkeypatch.setattr(pipeline, "observe_anchors", flaky)
    result = augment_clips([good, other])
    assert str(result.clips[0].verdict) == "unusable: internal error: RuntimeError: boom"
    assert result.clips[1].verdict.usable and len(result.batch) == len(result.clips[1].triplets)
    assert [t.index for t in result.triplets] == list(range(len(result.batch)))


def test_bad_arguments_are_refused(fleet_clips) -> None:
    with pytest.raises(ValueError, match="seed"):
        augment_clips(fleet_clips[1][:1], seed=-1)
    with pytest.raises(ValueError, match="stride"):
        AugmentConfig(stride=0)
    assert len(augment_clips([]).batch) == 0
