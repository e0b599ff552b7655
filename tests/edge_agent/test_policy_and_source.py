"""The real policy loader and its smoke check (a NaN model is rolled back), and the fake bus
behind the agent (dtccl.fleet driving one scene per step)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from link_testing import BASE_POLICY, MODEL, VEHICLE_CLASS, make_release, trusted

from dtccl.protocol.artifact import pack_checkpoint
from dtccl.protocol.link import MemoryHub
from dtccl.protocol.publisher import ModelPublisher
from edge_agent.models import ModelStore
from edge_agent.policy import load_checked_policy
from edge_agent.updater import Updater

ROUTE = "corridor-main"


@pytest.fixture(scope="module")
def nan_policy(tmp_path_factory):
    """The base policy with one weight set to NaN: it loads, its plans are not finite."""
    import torch

    from dtccl.planners.learned.checkpoint import load_checkpoint, save_checkpoint

    model, feature_config, model_config, _ = load_checkpoint(BASE_POLICY)
    with torch.no_grad():
        next(p for p in model.parameters() if p.ndim == 2).fill_(float("nan"))
    out = tmp_path_factory.mktemp("nan") / "base-policy"
    return save_checkpoint(out, model, feature_config, model_config, metrics={})


@pytest.mark.timeout(90)
def test_the_real_loader_accepts_the_base_policy_and_rolls_back_a_nan_one(
    tmp_path, nan_policy
) -> None:
    assert load_checked_policy(BASE_POLICY, ROUTE).name == "learned"
    with pytest.raises(ValueError, match="non-finite"):
        load_checked_policy(nan_policy, ROUTE)

    hub = MemoryHub()
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS)
    u = Updater(
        hub.link(),
        ModelStore(tmp_path, MODEL, BASE_POLICY),
        bus_id="bus-001",
        vehicle_class=VEHICLE_CLASS,
        trusted_keys=trusted(0),
        max_bytes=64 << 20,
    )
    pub.publish(*make_release("1.1", 11, artifact=pack_checkpoint(nan_policy)))
    u.process()
    assert u.swap(lambda p: load_checked_policy(p, ROUTE)) is None
    assert (u.reports[-1].outcome, u.reports[-1].reason) == ("rolled_back", "smoke_failed")
    assert u.store.state.current.path == str(BASE_POLICY)


@pytest.mark.timeout(90)
def test_the_sim_source_drives_one_scene_per_step_and_names_clips_by_boot(tmp_path) -> None:
    from dtccl.clips.reader import read_clip
    from dtccl.fleet.safety_driver import SafetyDriverConfig
    from dtccl.planners.keep_heading import KeepHeadingPlanner
    from edge_agent.source import SimSource

    quiet = replace(SafetyDriverConfig(), discretionary_per_km=0.0)
    source = SimSource("bus-001", ROUTE, seed=3, boot=2, safety=quiet)
    clips = source.step(KeepHeadingPlanner(), "keep-heading@test")
    c = source.counters
    assert c.scenes == 1 and c.km > 0 and c.takeovers >= c.events == len(clips)
    assert clips, "the keep-heading planner is taken over on its first corridor scene"
    clip = clips[0]
    assert clip.clip_id.startswith("bus-001-b0002-s00000-f")
    path = tmp_path / "c.mcap"
    path.write_bytes(clip.data)
    record = read_clip(path)
    assert record.metadata.clip_id == clip.clip_id
    assert record.metadata.policy_version == "keep-heading@test"


def test_the_log_source_mines_recorded_frames_like_a_drive(tmp_path) -> None:
    """A recorded stretch with two events (cruise 50, off 25, cruise 35, off 21) gives two
    clips, cut by the fleet's window; files of other buses and broken files are skipped."""
    import numpy as np
    from link_testing import base_record, write_clips

    from dtccl.clips.reader import read_clip
    from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF
    from dtccl.clips.writer import write_clip
    from edge_agent.source import LogSource

    r = base_record()
    status = np.full(r.num_frames, STATUS_CRUISE, dtype=np.uint8)
    status[50:75] = STATUS_OFF
    status[110:] = STATUS_OFF
    drive = replace(
        r, status=status, metadata=replace(r.metadata, clip_id="bus-001-drive", bus_id="bus-001")
    )
    write_clip(drive, tmp_path / "a-drive.mcap")
    write_clips(tmp_path, "bus-002", 1)  # another bus's recording
    (tmp_path / "z-broken.mcap").write_bytes(b"\x89MCAP0\r\n broken")
    source = LogSource(tmp_path, "bus-001")
    assert not source.done
    clips = source.step(None, "unused")
    assert source.done
    assert [c.clip_id for c in clips] == ["bus-001-drive-k050", "bus-001-drive-k110"]
    c = source.counters
    assert (c.scenes, c.takeovers, c.events) == (1, 2, 2) and c.km > 0
    second = tmp_path / "second.mcap"
    second.write_bytes(clips[1].data)
    rec = read_clip(second)
    assert rec.metadata.takeover_frame == 50 and rec.num_frames == 131 - 60
    assert rec.metadata.takeover_time_ns == r.metadata.start_time_ns + 110 * 100_000_000


def test_the_log_is_done_only_once_its_last_clips_are_handed_back(tmp_path, monkeypatch) -> None:
    """``done`` read while the last file's clips are being cut (as another thread could) is
    still False: a finished log has no clip still to come."""
    from link_testing import write_clips

    import dtccl.clips.writer as writer
    from edge_agent.source import LogSource

    write_clips(tmp_path, "bus-001", 2)
    source = LogSource(tmp_path, "bus-001")
    seen: list[bool] = []
    real = writer.write_clip

    def spy(*args, **kwargs):  # the real writer, noting what done said while it ran
        seen.append(source.done)
        return real(*args, **kwargs)

    monkeypatch.setattr(writer, "write_clip", spy)
    while not source.done:
        assert source.step(None, "unused")
    assert seen and not any(seen)
