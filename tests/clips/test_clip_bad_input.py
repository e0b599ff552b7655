"""Bad input: every damaged, foreign or oversized file is a clear ``ClipError``, never a crash;
``salvage=True`` keeps the complete frames of a damaged clip when the takeover survived."""

from __future__ import annotations

import numpy as np
import pytest
from clip_files import chunk_spans, frame_spans, frames_before, rewrite, scene_span, with_clip_id

from dtccl.clips import ClipError, inspect_clip, read_clip, write_clip
from dtccl.clips import writer as writer_module
from dtccl.clips.errors import (
    CORRUPTED,
    INVALID,
    NOT_MCAP,
    SALVAGE,
    SCHEMA,
    SIZE,
    TRUNCATED,
    VERSION,
)
from dtccl.clips.reader import SalvagedClip
from dtccl.sim.simulator import Simulator


def _copy(clip_file, tmp_path, data: bytes, name: str = "bad.mcap"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _refused(path, kind: str, *words: str, **kw) -> ClipError:
    with pytest.raises(ClipError) as info:
        read_clip(path, **kw)
    e = info.value
    assert e.kind == kind, str(e)
    assert str(e).startswith(f"{path}: ")
    for w in words:
        assert w in str(e), str(e)
    return e


# ---- truncation ------------------------------------------------------------------------------


def test_truncated_is_refused_with_the_frame_it_stops_at(clip_file, tmp_path):
    data = clip_file.read_bytes()
    cut = int(len(data) * 0.6)
    path = _copy(clip_file, tmp_path, data[:cut])
    kept = frames_before(clip_file, cut)
    _refused(path, TRUNCATED, f"truncated after frame {kept - 1} of 131", "use salvage=True")
    with pytest.raises(ClipError, match="truncated"):
        inspect_clip(path)


def test_truncated_salvage_keeps_the_complete_frames_exactly(clip_record, clip_file, tmp_path):
    data = clip_file.read_bytes()
    cut = int(len(data) * 0.6)
    path = _copy(clip_file, tmp_path, data[:cut])
    kept = frames_before(clip_file, cut)
    assert kept >= 0.55 * 131  # most frames survive a cut at 60 % of the bytes
    record = read_clip(path, salvage=True)
    assert isinstance(record, SalvagedClip)
    assert record.num_frames == kept and record.declared_frames == 131
    assert "cut off" in record.problem or "ends" in record.problem
    np.testing.assert_array_equal(record.scenario.ego_log, clip_record.scenario.ego_log[:kept])
    np.testing.assert_array_equal(record.human_plans, clip_record.human_plans[:kept], strict=True)
    np.testing.assert_array_equal(
        record.scenario.agents.xy, clip_record.scenario.agents.xy[:, :kept]
    )
    # The salvaged clip still replays exactly from its start.
    sc, h = record.scenario, record.scenario.history_steps
    sim, plans = Simulator(), record.executed_plans()
    state = sim.reset([sc], start_frame=h)
    for f in range(h, sc.num_frames - 1):
        state = sim.step(state, plans[f][None])
    np.testing.assert_array_equal(state.ego[0], sc.ego_log[-1])
    summary = inspect_clip(path, salvage=True)
    assert summary.salvaged and summary.frames == kept and summary.problem


@pytest.mark.parametrize("drop", [1, 7, 16])
def test_truncated_at_the_very_end_loses_no_frame(clip_file, tmp_path, drop):
    """Cut inside the summary, footer or closing magic: all frames survive the salvage."""
    data = clip_file.read_bytes()
    path = _copy(clip_file, tmp_path, data[:-drop])
    _refused(path, TRUNCATED, "truncated after frame 130 of 131")
    assert read_clip(path, salvage=True).num_frames == 131


def test_salvage_refuses_a_clip_that_lost_its_takeover(clip_file, tmp_path):
    cut = frame_spans(clip_file)[40][1] + 10  # frames 0..40 complete, the takeover (frame 50) lost
    path = _copy(clip_file, tmp_path, clip_file.read_bytes()[:cut])
    _refused(path, SALVAGE, "only 41 of 131 frames", "takeover frame 50", salvage=True)


def test_salvage_refuses_a_clip_that_lost_its_scene(clip_file, tmp_path):
    data = clip_file.read_bytes()
    first, _ = chunk_spans(clip_file)[0]  # the channels' chunk: cut inside it, no channels
    path = _copy(clip_file, tmp_path, data[: first + 100])
    _refused(path, SALVAGE, "nothing to salvage", "channel /dtccl/scene", salvage=True)
    _refused(path, TRUNCATED, "truncated")
    start, end = scene_span(clip_file)  # the channels survive, the scene message does not
    path = _copy(clip_file, tmp_path, data[: (start + end) // 2], "half-scene.mcap")
    _refused(path, SALVAGE, "nothing to salvage", "the scene message", salvage=True)
    _refused(path, TRUNCATED, "truncated before the scene message")


# ---- corruption ------------------------------------------------------------------------------


def test_corrupted_bytes_in_a_chunk(clip_record, clip_file, tmp_path):
    data = bytearray(clip_file.read_bytes())
    start, _ = frame_spans(clip_file)[70]
    for i in range(start + 60, start + 70):
        data[i] ^= 0x5A
    path = _copy(clip_file, tmp_path, bytes(data))
    e = _refused(path, CORRUPTED, "corrupted after frame 69 of 131", f"byte {start}")
    assert "salvage=True" in str(e)
    record = read_clip(path, salvage=True)
    assert record.num_frames == 70
    np.testing.assert_array_equal(record.scenario.ego_log, clip_record.scenario.ego_log[:70])


def test_corrupted_record_length_is_caught(clip_file, tmp_path):
    data = bytearray(clip_file.read_bytes())
    start, _ = frame_spans(clip_file)[29]
    data[start + 1 : start + 9] = (2**40).to_bytes(8, "little")  # the chunk claims 1 TB
    path = _copy(clip_file, tmp_path, bytes(data))
    _refused(path, CORRUPTED, "after frame 28 of 131", "past the end of the file")


def test_corruption_outside_the_chunks_fails_the_data_crc(clip_file, tmp_path):
    data = bytearray(clip_file.read_bytes())
    at = data.find(b"bus-07")  # inside the metadata record, before every chunk
    data[at] = ord("X")
    path = _copy(clip_file, tmp_path, bytes(data))
    _refused(path, CORRUPTED, "data section CRC mismatch")


def test_random_garbage_never_crashes(clip_file, tmp_path):
    rng = np.random.default_rng(0)
    data = clip_file.read_bytes()
    for trial in range(12):
        bad = bytearray(data)
        for i in rng.integers(8, len(data), size=int(rng.integers(1, 20))):
            bad[i] = int(rng.integers(256))
        path = _copy(clip_file, tmp_path, bytes(bad), f"garbage{trial}.mcap")
        for salvage in (False, True):
            try:
                read_clip(path, salvage=salvage)
            except ClipError as e:
                assert e.kind in (CORRUPTED, TRUNCATED, SALVAGE, INVALID, VERSION, SCHEMA, SIZE)


# ---- not a clip ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"", "empty file"),
        (b"\x89MCA", "not an MCAP file"),
        (b'{"format_version": "dtccl.scenario/1"}', "not an MCAP file"),
        (b"\x89PNG\r\n\x1a\n" + bytes(100), "not an MCAP file"),
    ],
)
def test_not_mcap(clip_file, tmp_path, data, words):
    _refused(_copy(clip_file, tmp_path, data), NOT_MCAP, words)


def test_oversized_is_refused_before_reading(clip_file):
    size = clip_file.stat().st_size
    _refused(clip_file, SIZE, f"{size} bytes", "limit of 100000", max_bytes=100_000)
    with pytest.raises(ClipError, match="limit"):
        inspect_clip(clip_file, max_bytes=1000)


def test_decompression_is_capped(tmp_path):
    """A small file whose chunk expands to 4 MB (a zip bomb in miniature) is refused."""
    from mcap.writer import Writer

    path = tmp_path / "bomb.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channel = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(channel, log_time=0, data=bytes(4 << 20), publish_time=0)
        w.finish()
    assert path.stat().st_size < 4096
    _refused(path, SIZE, "decompress to more than", max_bytes=64 << 10)


def test_wrong_format_version(clip_file, tmp_path):
    def v2(m):
        return {**m, "format_version": "dtccl.clip/2"}

    path = rewrite(clip_file, tmp_path / "v2.mcap", metadata=v2)
    _refused(path, VERSION, "'dtccl.clip/2'", "reads 'dtccl.clip/1'")

    def scene_v2(topic, doc, t):
        return ({**doc, "format_version": "dtccl.clip/2"} if topic == "/dtccl/scene" else doc), t

    path = rewrite(clip_file, tmp_path / "scene-v2.mcap", message=scene_v2)
    _refused(path, VERSION, "scene message", "'dtccl.clip/2'")


@pytest.mark.parametrize(
    ("rename", "words"),
    [
        (("dtccl.clip.Frame", "dtccl.clip.Frames", "jsonschema"), "'dtccl.clip.Frames'"),
        (("dtccl.clip.Scene", "dtccl.clip.Scene", "protobuf"), "protobuf"),
    ],
)
def test_wrong_schema(clip_file, tmp_path, rename, words):
    old, new, enc = rename

    def schema(name, encoding):
        return (new, enc) if name == old else (name, encoding)

    path = rewrite(clip_file, tmp_path / "schema.mcap", schema=schema)
    _refused(path, SCHEMA, words, "want")


def test_the_rewrite_helper_itself_keeps_a_valid_clip(clip_file, tmp_path):
    path = rewrite(clip_file, tmp_path / "same.mcap")
    assert read_clip(path).num_frames == 131


def test_gap_in_frame_indices(clip_file, tmp_path):
    def drop_60(topic, doc, t):
        return None if topic == "/dtccl/frame" and doc["index"] == 60 else (doc, t)

    path = rewrite(clip_file, tmp_path / "gap.mcap", message=drop_60)
    _refused(path, INVALID, "frame message 60 has index 61")


def test_timestamps_must_follow_the_frames(clip_file, tmp_path):
    def late(topic, doc, t):
        return doc, (t + 5_000_000 if topic == "/dtccl/frame" and doc["index"] == 9 else t)

    path = rewrite(clip_file, tmp_path / "late.mcap", message=late)
    _refused(path, INVALID, "frame 9 at log time")


def test_wrong_array_shape(clip_file, tmp_path):
    def bad_plan(topic, doc, t):
        if topic == "/dtccl/frame" and doc["index"] == 70:
            doc["human_plan"]["shape"] = [40, 6]
        return doc, t

    path = rewrite(clip_file, tmp_path / "shape.mcap", message=bad_plan)
    _refused(path, INVALID, "frame 70", "human_plan", "axis 0 should be 80")
    assert inspect_clip(path).frames == 131  # inspect does not decode arrays


def test_metadata_record_must_agree_with_the_scene(clip_file, tmp_path):
    path = rewrite(clip_file, tmp_path / "meta.mcap", metadata=lambda m: {**m, "bus_id": "x"})
    _refused(path, INVALID, "disagree on bus_id")


# ---- writing ---------------------------------------------------------------------------------


def test_failed_write_leaves_no_temp_file_and_keeps_the_old_clip(
    clip_record, clip_file, tmp_path, monkeypatch
):
    path = tmp_path / "event.mcap"
    path.write_bytes(clip_file.read_bytes())
    real = writer_module.frame_message

    def broken(record, i):
        if i == 10:
            raise RuntimeError("disk full")
        return real(record, i)

    monkeypatch.setattr(writer_module, "frame_message", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_clip(clip_record, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["event.mcap"]
    assert path.read_bytes() == clip_file.read_bytes()


def test_invalid_record_is_refused_before_any_file(clip_record, tmp_path):
    import dataclasses

    bad = dataclasses.replace(clip_record, status=clip_record.status[:-1])
    with pytest.raises(ValueError, match="status"):
        write_clip(bad, tmp_path / "x.mcap")
    trig = clip_record.trigger.astype(np.int64)
    trig[3] = 300
    with pytest.raises(ValueError, match="TRIGGER"):
        write_clip(dataclasses.replace(clip_record, trigger=trig), tmp_path / "x.mcap")
    no_id = dataclasses.replace(clip_record.metadata, clip_id="")
    with pytest.raises(ValueError, match="clip_id"):
        write_clip(dataclasses.replace(clip_record, metadata=no_id), tmp_path / "x.mcap")
    assert list(tmp_path.iterdir()) == []


# ---- decompression budget (issue 18: a 13 kB clip that inflated to 400 MiB) ----------------


@pytest.mark.parametrize("declared", [None, 1 << 20], ids=["honest-header", "lying-header"])
def test_a_400_mib_zstd_bomb_is_refused_early_with_bounded_memory(tmp_path, declared):
    """The chunk header may tell the truth (refused before inflating) or claim 1 MiB (refused
    while inflating, at the budget): either way Python holds no more than a few MiB."""
    import tracemalloc

    from dtccl.clips.reader import inflate_budget
    from services.ingest.bombs import BOMB_INFLATED, zstd_bomb

    path = _copy(None, tmp_path, zstd_bomb(declared=declared), "bomb.mcap")
    size = path.stat().st_size
    assert size < 16_000 and BOMB_INFLATED == 400 << 20  # the bomb
    tracemalloc.start()
    try:
        _refused(path, SIZE, f"more than {inflate_budget(size)} bytes", "decompression budget")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20, peak  # the budget (1 MiB for this file) + one step, not 400 MiB


def test_the_budget_is_relative_to_the_file_and_absolute(clip_file):
    """A real clip inflates ~4-5x: it reads under the default budget; a budget bounded at a
    third of its contents refuses it, and the relative bound follows the file's size."""
    from dtccl.clips.container import scan_mcap
    from dtccl.clips.reader import INFLATE_FLOOR, INFLATE_RATIO, MAX_INFLATE_BYTES, inflate_budget

    data = clip_file.read_bytes()
    inflated = sum(
        len(m.data) for m in scan_mcap(data, source="x", max_uncompressed=1 << 30).messages
    )
    assert 2 * len(data) < inflated < INFLATE_RATIO * len(data)
    read_clip(clip_file)
    _refused(clip_file, SIZE, "decompression budget", max_inflate_bytes=inflated // 3)
    assert inflate_budget(10) == INFLATE_FLOOR
    assert inflate_budget(1 << 18) == INFLATE_RATIO << 18
    assert inflate_budget(1 << 30) == MAX_INFLATE_BYTES


@pytest.mark.parametrize(
    ("declared", "window_log", "words"),
    [
        (200_000, 0, "Frame requires too much memory"),  # a window over what the chunk may be
        (900_000, 17, "decompresses to more than its header's 900000 bytes"),  # output passes it
    ],
)
def test_a_chunk_that_inflates_past_its_header_is_corrupted(tmp_path, declared, window_log, words):
    """3 MiB of zeros (a 256-byte file: a 1 MiB budget) behind a header that claims less."""
    from services.ingest.bombs import zstd_bomb

    bomb = zstd_bomb(3 << 20, declared=declared, window_log=window_log)
    _refused(_copy(None, tmp_path, bomb, "liar.mcap"), CORRUPTED, "opcode 0x06", words)


# ---- clip ids (issue 18: ids name files, keys, URLs and headers downstream) ------------------


@pytest.mark.parametrize("bad", ["../../etc/passwd", "a/b", "bus-07-\U0001f68c", ".hidden"])
def test_a_clip_id_outside_the_id_rule_is_refused_by_writer_and_reader(
    clip_record, clip_file, tmp_path, bad
):
    import dataclasses

    meta = dataclasses.replace(clip_record.metadata, clip_id=bad)
    with pytest.raises(ValueError, match="clip_id"):
        write_clip(dataclasses.replace(clip_record, metadata=meta), tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()
    path = with_clip_id(clip_file, tmp_path / "bad-id.mcap", bad)
    _refused(path, INVALID, "clip_id", "not a valid id")
    with pytest.raises(ClipError, match="not a valid id"):
        inspect_clip(path)
