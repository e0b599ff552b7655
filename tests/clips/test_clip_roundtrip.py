"""Write -> read is lossless, replays exactly, and the bytes are deterministic."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from clip_files import chunks_of

from dtccl.clips import ClipRecord, read_clip, write_clip
from dtccl.clips.arrays import B1, F8, I8, ArrayDecodeError, decode_array, encode_array
from dtccl.clips.container import scan_mcap
from dtccl.clips.reader import SalvagedClip
from dtccl.clips.record import CLIP_FORMAT_VERSION, STATUS_OFF
from dtccl.sim.simulator import Simulator


def _assert_same(a, b, where="") -> None:
    """Every field equal, floats bit for bit (NaN included), recursively."""
    if dataclasses.is_dataclass(a):
        assert dataclasses.is_dataclass(b)
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        b = np.asarray(b)
        assert a.shape == b.shape, where
        if a.dtype.kind == "f":
            assert b.dtype == np.float64, where
            assert a.astype(np.float64).tobytes() == b.tobytes(), where  # bit-exact, NaN too
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


def test_round_trip_is_lossless(clip_record, clip_file):
    back = read_clip(clip_file)
    assert type(back) is ClipRecord
    _assert_same(clip_record, back)
    assert back.status.dtype == np.uint8 and back.trigger.dtype == np.uint8
    assert np.isnan(back.planner_plans[: back.scenario.history_steps]).all()  # NaN survives
    assert back.metadata.format_version == CLIP_FORMAT_VERSION


def test_replay_of_the_executed_plans_gives_the_log_back_exactly(clip_file):
    record = read_clip(clip_file)
    sc = record.scenario
    h = sc.history_steps
    plans = record.executed_plans()
    sim = Simulator()
    state = sim.reset([sc], reactive=False, start_frame=h)
    driven = [state.ego[0]]
    for f in range(h, sc.num_frames - 1):
        state = sim.step(state, plans[f][None])
        driven.append(state.ego[0])
    np.testing.assert_array_equal(np.array(driven), sc.ego_log[h:])  # bit-exact
    # The takeover changed who drives: the executed plans switch at the takeover frame.
    k = record.metadata.takeover_frame
    assert record.status[k] == STATUS_OFF and record.status[k - 1] != STATUS_OFF
    np.testing.assert_array_equal(plans[k], record.human_plans[k])
    np.testing.assert_array_equal(plans[k - 1], record.planner_plans[k - 1])
    assert not np.array_equal(record.planner_plans[k], record.human_plans[k])


def test_same_record_same_bytes(clip_record, clip_file, tmp_path):
    again = write_clip(clip_record, tmp_path / "again.mcap")
    assert again.read_bytes() == clip_file.read_bytes()


def test_file_layout_metadata_first_then_one_chunk_per_frame(clip_record, clip_file):
    data = clip_file.read_bytes()
    scan = scan_mcap(data, source="x", max_uncompressed=1 << 30)
    assert scan.complete and scan.problem is None
    chunks = chunks_of(scan)
    assert len(chunks) == 2 + clip_record.num_frames  # channels + map, the scene, the frames
    assert chunks[0].topics == ("/map",)
    assert chunks[1].topics == ("/dtccl/scene",)
    frame_topics = ("/dtccl/frame", "/tf", "/objects", "/plan/planner", "/plan/human")
    assert all(c.topics == frame_topics for c in chunks[2:])
    # Chunk 0 is small: a cut after it keeps every schema and channel (test_clip_salvage).
    assert chunks[0].end - chunks[0].start < 0.05 * len(data)  # 2.4 %; it was 17 % with the scene
    # The metadata record lies before the first chunk: it survives any truncation after it.
    assert data.find(b"dtccl.clip") < chunks[0].start
    meta = scan.metadata_named("dtccl.clip")
    assert meta["clip_id"] == clip_record.metadata.clip_id
    assert meta["takeover_frame"] == str(clip_record.metadata.takeover_frame)
    assert meta["format_version"] == CLIP_FORMAT_VERSION
    assert set(meta) == {f.name for f in dataclasses.fields(clip_record.metadata)}
    assert "dtccl" in scan.library


def test_official_mcap_reader_reads_the_file(clip_record, clip_file):
    from mcap.reader import make_reader

    with open(clip_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        frames = [m for _, ch, m in reader.iter_messages(topics=["/dtccl/frame"])]
    assert summary.statistics.channel_count == 7
    t0 = clip_record.metadata.start_time_ns
    assert [m.log_time for m in frames] == [t0 + i * 100_000_000 for i in range(131)]


def test_frames_per_chunk_is_a_knob_that_keeps_the_content(clip_record, tmp_path):
    path = write_clip(clip_record, tmp_path / "k5.mcap", frames_per_chunk=5)
    scan = scan_mcap(path.read_bytes(), source="x", max_uncompressed=1 << 30)
    assert len(scan.chunks) == 2 + -(-clip_record.num_frames // 5)
    _assert_same(clip_record, read_clip(path))


def test_salvaged_clip_is_a_record(clip_record):
    values = {f.name: getattr(clip_record, f.name) for f in dataclasses.fields(ClipRecord)}
    s = SalvagedClip(**values, declared_frames=200, problem="cut")
    assert isinstance(s, ClipRecord) and s.num_frames == clip_record.num_frames


@pytest.mark.parametrize(
    ("values", "dtype"),
    [
        (np.array([[0.1, np.nan], [-np.inf, 5e-324]]), F8),
        (np.array([-1, 0, 2**62], dtype=np.int64), I8),
        (np.array([True, False]), B1),
        (np.zeros((3, 0, 2)), F8),
    ],
)
def test_arrays_round_trip_bit_for_bit(values, dtype):
    doc = encode_array(values, dtype)
    back = decode_array(doc, dtype)
    assert back.shape == values.shape and back.tobytes() == values.astype(back.dtype).tobytes()
    assert back.flags.writeable


def test_arrays_refuse_what_they_cannot_hold_or_read():
    with pytest.raises(ValueError, match="int64"):
        encode_array(np.array([1.5]), I8)
    doc = encode_array(np.arange(4.0), F8)
    with pytest.raises(ArrayDecodeError, match="dtype"):
        decode_array(doc, I8)
    with pytest.raises(ArrayDecodeError, match="bytes"):
        decode_array({**doc, "shape": [5]}, F8)
    with pytest.raises(ArrayDecodeError, match="base64"):
        decode_array({**doc, "data": "not base64!"}, F8)
    bad_bool = encode_array(np.array([2], dtype=np.int64).astype(np.uint8).view(bool), B1)
    with pytest.raises(ArrayDecodeError, match="0 and 1"):
        decode_array(bad_bool, B1)


def test_hand_made_scene_of_an_unknown_network(tiny_record, tmp_path):
    """The tiny test scene (network "tiny" is not registered; NaN agent frames; a static
    cone): lossless all the same, and /map falls back to the route's drivable limits."""
    import json

    from mcap.reader import make_reader

    record = tiny_record
    path = write_clip(record, tmp_path / "tiny.mcap")
    _assert_same(record, read_clip(path))
    with open(path, "rb") as f:
        (update,) = [
            json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/map"])
        ]
    lines = update["entities"][0]["lines"]
    assert len(lines) == 4  # left limit, right limit, the guardrail stretch, the route
