"""Helpers that damage or rewrite clip files for the bad-input tests."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

from dtccl.clips.container import scan_mcap


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """``(offset, end)`` of every chunk record, in file order (chunk 0 = the scene)."""
    scan = scan_mcap(path.read_bytes(), source=str(path), max_uncompressed=1 << 30)
    return [(c.offset, c.offset + c.length) for c in scan.chunks]


def frames_before(path: Path, cut: int) -> int:
    """How many frame chunks (one frame each) end at or before byte ``cut``."""
    return sum(end <= cut for _, end in chunk_spans(path)[1:])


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
