"""Helpers that damage or rewrite clip files for the bad-input tests."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

from dtccl.clips.container import McapScan, MessageRecord, scan_mcap


@dataclass(frozen=True)
class Chunk:
    """One chunk record of a clip: where it lies (``start`` to ``end``) and its messages."""

    start: int
    end: int
    messages: tuple[MessageRecord, ...]
    topics: tuple[str, ...]  # the topic of each message, in order


def chunks_of(scan: McapScan) -> list[Chunk]:
    """The chunks of a scanned file in file order, each with its messages (the scan keeps the
    messages of each chunk together, in chunk order)."""
    topic = {c.id: c.topic for c in scan.channels.values()}
    out, first = [], 0
    for c in scan.chunks:
        msgs = scan.messages[first : first + c.messages]
        first += c.messages
        out.append(
            Chunk(c.offset, c.offset + c.length, msgs, tuple(topic[m.channel_id] for m in msgs))
        )
    return out


def chunk_layout(path: Path) -> list[Chunk]:
    """``chunks_of`` a whole clip file."""
    scan = scan_mcap(path.read_bytes(), source=str(path), max_uncompressed=1 << 30)
    assert scan.complete, scan.problem
    return chunks_of(scan)


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """``(offset, end)`` of every chunk record, in file order (chunk 0: schemas, channels and
    /map; chunk 1: the scene; then the frames)."""
    return [(c.start, c.end) for c in chunk_layout(path)]


def frame_spans(path: Path) -> list[tuple[int, int]]:
    """``(offset, end)`` of the chunks holding frames, in order: with one frame per chunk,
    ``frame_spans(path)[i]`` is frame ``i``'s chunk."""
    return [(c.start, c.end) for c in chunk_layout(path) if "/dtccl/frame" in c.topics]


def scene_span(path: Path) -> tuple[int, int]:
    """``(offset, end)`` of the chunk holding the scene message."""
    (span,) = [(c.start, c.end) for c in chunk_layout(path) if "/dtccl/scene" in c.topics]
    return span


def frames_before(path: Path, cut: int) -> int:
    """How many frame chunks (one frame each) end at or before byte ``cut``."""
    return sum(end <= cut for _, end in frame_spans(path))


def rewrite(
    src: Path,
    dst: Path,
    *,
    metadata: Callable[[dict[str, str]], dict[str, str]] = lambda m: m,
    schema: Callable[[str, str], tuple[str, str]] = lambda name, enc: (name, enc),
    message: Callable[[str, dict[str, Any], int], tuple[dict[str, Any], int] | None] | None = None,
) -> Path:
    """Copy clip ``src`` to ``dst`` through the official mcap reader and writer, changing the
    metadata record, schema (name, encoding) pairs, or domain messages on the way
    (``message(topic, doc, log_time) -> (doc, log_time)``, or ``None`` to drop it)."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        meta = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        items = list(reader.iter_messages(log_time_order=False))
    with open(dst, "wb") as out:
        w = Writer(out)
        w.start()
        for name, data in meta:
            w.add_metadata(name, metadata(data))
        schema_ids, channel_ids = {}, {}
        for sch, ch, msg in items:
            if sch.id not in schema_ids:
                name, enc = schema(sch.name, sch.encoding)
                schema_ids[sch.id] = w.register_schema(name, enc, sch.data)
            if ch.id not in channel_ids:
                channel_ids[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, schema_ids[sch.id]
                )
            data, t = msg.data, msg.log_time
            if message is not None and ch.topic.startswith("/dtccl/"):
                changed = message(ch.topic, json.loads(data), t)
                if changed is None:
                    continue
                doc, t = changed
                data = json.dumps(doc).encode()
            w.add_message(channel_ids[ch.id], log_time=t, data=data, publish_time=t)
        w.finish()
    return dst


def with_clip_id(src: Path, dst: Path, clip_id: str) -> Path:
    """``src`` rewritten (metadata record and scene message) to claim ``clip_id``, which the
    writer would refuse to write."""

    def meta(m: dict[str, str]) -> dict[str, str]:
        return {**m, "clip_id": clip_id} if "clip_id" in m else m

    def scene(topic: str, doc: dict[str, Any], t: int) -> tuple[dict[str, Any], int]:
        if topic == "/dtccl/scene":
            doc = {**doc, "metadata": {**doc["metadata"], "clip_id": clip_id}}
        return doc, t

    return rewrite(src, dst, metadata=meta, message=scene)
