"""A clip cut short anywhere keeps every complete chunk, on a fleet-sized file.

The bus may lose power while writing; the link may drop mid-file. Cut a fleet clip at every
2 % of its bytes, and inside each of its head chunks and around the takeover frame's chunk,
and check three readers:

- our scanner (``dtccl.clips.container``) keeps exactly the messages of the complete chunks,
  and ``read_clip(salvage=True)`` keeps every complete frame once the scene and the takeover
  frame survive (and refuses, kind ``salvage``, naming what is missing before that);
- the plain ``mcap`` package, read the way docs/CLIPS.md tells third parties ("Reading a cut
  file"): ``StreamReader(f, validate_crcs=True)`` stopped at the first error recovers the
  same messages byte for byte, with the metadata, schemas and channels;
  ``NonSeekingReader.iter_messages(log_time_order=False)`` yields them too before raising (in
  log-time order, nothing); ``make_reader`` on a file (the seeking reader) needs the summary
  and raises.

The loss is at most the chunk being written: one frame, or the scene while chunk 1 is cut.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from clip_files import Chunk, chunk_layout
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from dtccl.clips import ClipError, read_clip
from dtccl.clips.container import scan_mcap
from dtccl.clips.errors import SALVAGE
from dtccl.clips.reader import SalvagedClip

# What a cut file raises in the mcap package: EndOfFile / RecordLengthLimitExceeded
# (McapError), a short fixed-size field (struct.error), a CRC mismatch or a string cut inside a
# UTF-8 sequence (ValueError).
CUT_ERRORS = (McapError, struct.error, ValueError)


@dataclass
class McapSalvage:
    """What the plain mcap package gives of a cut file."""

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    stopped: str = ""  # the exception that ended the read ("" if the file was whole)


def mcap_salvage(data: bytes) -> McapSalvage:
    """The third-party recipe of docs/CLIPS.md: stream the records, keep them, stop at the
    first error. The stream reader yields a chunk's records only once the whole chunk has been
    read (and, with ``validate_crcs``, its CRC checked), so what it yielded is whole."""
    out = McapSalvage()
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Metadata):
                out.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Schema):
                out.schemas[record.id] = record
            elif isinstance(record, Channel):
                out.channels[record.id] = record
            elif isinstance(record, Message):
                out.messages.append(record)
    except CUT_ERRORS as e:
        out.stopped = type(e).__name__
    return out


def _cuts(size: int, chunks: list[Chunk], takeover: int) -> list[int]:
    """Every 2 % of the file, plus the start, middle and end of the two head chunks (channels
    and map; the scene) and of the chunks of the frame before the takeover and the takeover."""
    cuts = {round(f * size) for f in np.arange(0.02, 1.0, 0.02)}
    frames = [c for c in chunks if "/dtccl/frame" in c.topics]
    for c in (chunks[0], chunks[1], frames[takeover - 1], frames[takeover]):
        cuts |= {c.start + 1, (c.start + c.end) // 2, c.end - 1, c.end}
    cuts |= {chunks[0].start, size - 1}  # before any chunk; inside the closing magic
    return sorted(cuts)


def _message_keys(messages) -> list[tuple[int, int, int, bytes]]:
    return [(m.channel_id, m.sequence, m.log_time, bytes(m.data)) for m in messages]


@pytest.fixture(scope="module", params=["fleet_clip", "clip_file"])
def clip(request) -> Path:
    return request.getfixturevalue(request.param)


def test_the_head_is_small_and_makes_every_later_chunk_readable(clip):
    """Chunk 0 holds the 5 schemas, the 7 channels and /map; chunk 1 the scene alone."""
    data = clip.read_bytes()
    chunks = chunk_layout(clip)
    assert chunks[0].topics == ("/map",) and chunks[1].topics == ("/dtccl/scene",)
    share = (chunks[0].end - chunks[0].start) / len(data)
    assert share < 0.08, f"chunk 0 is {share:.1%} of {clip.name}"
    head = mcap_salvage(data[: chunks[0].end])
    assert (len(head.schemas), len(head.channels)) == (5, 7)
    assert [head.channels[m.channel_id].topic for m in head.messages] == ["/map"]
    assert set(head.metadata) == {"dtccl.clip"}


def test_a_cut_anywhere_keeps_every_complete_chunk(clip, tmp_path):
    data = clip.read_bytes()
    chunks = chunk_layout(clip)
    full = read_clip(clip)
    meta = scan_mcap(data, source="x", max_uncompressed=1 << 30).metadata_named("dtccl.clip")
    k, h = full.metadata.takeover_frame, full.scenario.history_steps
    need = max(k + 1, h + 2)  # what salvage requires (docs/CLIPS.md, "Salvage")
    cuts = _cuts(len(data), chunks, k)
    assert len(cuts) > 60
    outcomes = {"salvaged": 0, "refused": 0}
    for cut in cuts:
        part = data[:cut]
        complete = [c for c in chunks if c.end <= cut]
        want = _message_keys(m for c in complete for m in c.messages)
        where = f"{clip.name} cut at byte {cut} of {len(data)} ({cut / len(data):.1%})"

        scan = scan_mcap(part, source=where, max_uncompressed=1 << 30)
        assert not scan.complete and scan.problem, where
        assert _message_keys(scan.messages) == want, where

        third = mcap_salvage(part)
        assert third.stopped, where
        assert _message_keys(third.messages) == want, where
        if cut >= chunks[0].start:  # the metadata record lies before every chunk
            assert third.metadata == {"dtccl.clip": meta}, where
        if cut >= chunks[0].end:
            assert (len(third.schemas), len(third.channels)) == (5, 7), where

        yielded = []
        with pytest.raises(CUT_ERRORS):
            for _, _, msg in NonSeekingReader(io.BytesIO(part), validate_crcs=True).iter_messages(
                log_time_order=False
            ):
                yielded.append(msg)
        assert _message_keys(yielded) == want, where
        with pytest.raises(CUT_ERRORS):  # in log-time order it sorts first: nothing comes out
            next(iter(NonSeekingReader(io.BytesIO(part)).iter_messages()))
        with pytest.raises(CUT_ERRORS):  # the seeking reader starts from the missing footer
            next(iter(make_reader(io.BytesIO(part)).iter_messages(log_time_order=False)))

        path = tmp_path / "cut.mcap"
        path.write_bytes(part)
        frames = sum("/dtccl/frame" in c.topics for c in complete)
        if chunks[1].end <= cut and frames >= need:
            record = read_clip(path, salvage=True)
            assert isinstance(record, SalvagedClip), where
            assert record.num_frames == frames and record.declared_frames == full.num_frames
            for got, ref in [
                (record.scenario.ego_log, full.scenario.ego_log[:frames]),
                (record.scenario.agents.xy, full.scenario.agents.xy[:, :frames]),
                (record.status, full.status[:frames]),
                (record.human_plans, full.human_plans[:frames]),
                (record.planner_plans, full.planner_plans[:frames]),
            ]:
                np.testing.assert_array_equal(got, ref, err_msg=where, strict=True)
            outcomes["salvaged"] += 1
        else:
            with pytest.raises(ClipError) as info:
                read_clip(path, salvage=True)
            assert info.value.kind == SALVAGE, f"{where}: {info.value}"
            missing = (
                "channel /dtccl/scene"
                if cut < chunks[0].end
                else "the scene message"
                if cut < chunks[1].end
                else f"only {frames} of {full.num_frames} frames survive"
            )
            assert missing in str(info.value), f"{where}: {info.value}"
            outcomes["refused"] += 1
    assert outcomes["salvaged"] >= 20 and outcomes["refused"] >= 20, outcomes
