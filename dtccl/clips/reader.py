"""Read and validate a clip file: ``read_clip`` (the record) and ``inspect_clip`` (a summary).

Checks, in order (docs/CLIPS.md, "Validation"); the first failure raises ``ClipError``
naming the file and the reason:

1. size: the file is at most ``max_bytes`` (checked with ``stat`` before reading it); its
   chunks may decompress to at most ``inflate_budget(file size)`` in total, checked while
   inflating (a small file must not expand into gigabytes)
2. MCAP structure: magic, header, every record's length, chunk CRCs and decompression, the
   data-section and summary CRCs, the summary's message / chunk counts, the footer and the
   closing magic (``dtccl.clips.container``)
3. the clip format version (the ``dtccl.clip`` metadata record, then the scene message)
4. the domain channels: topic present, schema name, schema encoding ``jsonschema``, message
   encoding ``json``
5. exactly one scene message, JSON that follows its schema, agreeing with the metadata
   record; frame messages that follow theirs, indices 0, 1, 2, ... in order, log times
   ``start_time_ns + i * dt``, as many as the scene declares
6. (``read_clip``) every array's dtype and shape across messages, then
   ``ClipRecord.validate()``

A file that stops early (truncated) or has a damaged record (corrupted) is refused unless
``salvage=True``: then the complete frames before the damage are kept, provided the scene
message and the takeover frame survived; ``read_clip`` returns a ``SalvagedClip`` (a
``ClipRecord`` with ``declared_frames`` and ``problem``) and the summary says ``salvaged``.
Invalid content in an undamaged file is never salvaged.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass, fields
from typing import Any

from dtccl.clips.container import McapScan, MessageRecord, scan_mcap
from dtccl.clips.domain import (
    DomainError,
    metadata_from_dict,
    metadata_strings,
    record_from_messages,
)
from dtccl.clips.errors import (
    CORRUPTED,
    INVALID,
    SALVAGE,
    SCHEMA,
    SIZE,
    TRUNCATED,
    VERSION,
    ClipError,
)
from dtccl.clips.record import (
    CLIP_FORMAT_VERSION,
    STATUS_NAMES,
    ClipMetadata,
    ClipRecord,
    check_ids,
    trigger_names,
)
from dtccl.clips.schemas import (
    CHANNELS,
    FRAME,
    MESSAGE_ENCODING,
    METADATA_NAME,
    SCENE,
    SCHEMA_ENCODING,
    ChannelSpec,
    schema_error,
)

DEFAULT_MAX_BYTES = 64 << 20  # 64 MiB: a typical clip is ~2 MB (docs/CLIPS.md)
# The decompression budget of one file: its chunks may inflate to INFLATE_RATIO x its size
# (at least INFLATE_FLOOR), never past MAX_INFLATE_BYTES. A fleet clip inflates ~4.4x
# (958 kB -> 4.2 MB, the largest message 0.43 MB; its /map is cropped to the clip's area,
# so no network makes it much larger); a zstd bomb of 13 kB claims 400 MiB. A file at the
# budget costs ~2x it in memory (the inflated chunk and the messages copied out of it).
INFLATE_RATIO = 20
INFLATE_FLOOR = 1 << 20
MAX_INFLATE_BYTES = 16 << 20


def inflate_budget(file_bytes: int, max_inflate_bytes: int = MAX_INFLATE_BYTES) -> int:
    """How many bytes the chunks of a ``file_bytes``-byte clip may decompress to in all."""
    return min(max_inflate_bytes, max(INFLATE_FLOOR, INFLATE_RATIO * file_bytes))


@dataclass(frozen=True)
class SalvagedClip(ClipRecord):
    """A record read with ``salvage=True`` from a damaged file: its first ``num_frames`` of
    ``declared_frames`` frames; ``problem`` says why the rest is missing."""

    declared_frames: int
    problem: str


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema: str
    schema_encoding: str
    message_encoding: str
    messages: int


@dataclass(frozen=True)
class ClipSummary:
    """What ``inspect_clip`` reports. ``frames``: complete frames in the file (``<
    declared_frames`` only when ``salvaged``); ``status_counts``: frames per status name;
    ``triggers``: trigger names set in any frame; ``problem``: the damage, if any."""

    path: str
    file_bytes: int
    format_version: str
    metadata: ClipMetadata
    frames: int
    declared_frames: int
    dt: float
    history_steps: int
    status_counts: dict[str, int]
    triggers: tuple[str, ...]
    channels: tuple[ChannelInfo, ...]
    chunks: int
    library: str
    salvaged: bool
    problem: str | None

    @property
    def duration_s(self) -> float:
        return max(self.frames - 1, 0) * self.dt

    def as_dict(self) -> dict[str, Any]:
        m = self.metadata
        return {
            "path": self.path,
            "file_bytes": self.file_bytes,
            "format_version": self.format_version,
            "metadata": {f.name: getattr(m, f.name) for f in fields(m)},
            "frames": self.frames,
            "declared_frames": self.declared_frames,
            "duration_s": round(self.duration_s, 6),
            "dt": self.dt,
            "history_steps": self.history_steps,
            "takeover_frame": m.takeover_frame,
            "takeover_s": round(m.takeover_frame * self.dt, 6),
            "status_counts": dict(self.status_counts),
            "triggers": list(self.triggers),
            "channels": [
                {
                    "topic": c.topic,
                    "schema": c.schema,
                    "schema_encoding": c.schema_encoding,
                    "message_encoding": c.message_encoding,
                    "messages": c.messages,
                }
                for c in self.channels
            ],
            "chunks": self.chunks,
            "library": self.library,
            "salvaged": self.salvaged,
            "problem": self.problem,
        }


@dataclass(frozen=True)
class _Parsed:
    scene: dict[str, Any]
    frames: list[dict[str, Any]]
    summary: ClipSummary


def read_clip(
    path: str | os.PathLike[str],
    *,
    salvage: bool = False,
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_inflate_bytes: int = MAX_INFLATE_BYTES,
) -> ClipRecord:
    """The ``ClipRecord`` in clip file ``path``, validated (module docstring); with
    ``salvage`` a damaged file gives a ``SalvagedClip`` of its complete frames.
    ``max_inflate_bytes``: the absolute bound of the decompression budget (``inflate_budget``)."""
    parsed = _parse(path, salvage=salvage, max_bytes=max_bytes, max_inflate=max_inflate_bytes)
    source = parsed.summary.path
    try:
        record = record_from_messages(parsed.scene, parsed.frames)
        record.validate()
    except DomainError as e:
        raise ClipError(source, str(e), INVALID) from None
    except ValueError as e:  # ClipRecord / Scenario.validate
        raise ClipError(source, f"invalid clip content: {e}", INVALID) from None
    s = parsed.summary
    if s.salvaged:
        values = {f.name: getattr(record, f.name) for f in fields(ClipRecord)}
        return SalvagedClip(**values, declared_frames=s.declared_frames, problem=s.problem or "")
    return record


def inspect_clip(
    path: str | os.PathLike[str],
    *,
    salvage: bool = False,
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_inflate_bytes: int = MAX_INFLATE_BYTES,
) -> ClipSummary:
    """Validate ``path`` through step 5 (module docstring) and summarise it, without decoding
    the arrays or rebuilding the scenario."""
    return _parse(path, salvage=salvage, max_bytes=max_bytes, max_inflate=max_inflate_bytes).summary


# --------------------------------------------------------------------------------------------


def _read_bytes(path: str | os.PathLike[str], source: str, max_bytes: int) -> bytes:
    size = os.stat(path).st_size  # FileNotFoundError names the file
    if size > max_bytes:
        raise ClipError(source, f"{size} bytes, over the limit of {max_bytes} (max_bytes)", SIZE)
    with open(path, "rb") as f:
        # stat's size + 1, not max_bytes + 1: read(n) allocates n bytes before reading
        data = f.read(min(size, max_bytes) + 1)
        if len(data) > size:  # it grew since stat: the rest in steps, up to the limit
            parts = [data]
            while len(data) <= max_bytes and (more := f.read(1 << 20)):
                parts.append(more)
                data = b"".join(parts)
    if len(data) > max_bytes:  # it grew since stat
        raise ClipError(source, f"more than {max_bytes} bytes (max_bytes)", SIZE)
    return data


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-standard JSON token {token}")


def _json(msg: MessageRecord, what: str, source: str) -> Any:
    try:
        return json.loads(msg.data.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as e:
        raise ClipError(source, f"{what} is not JSON ({e})", INVALID) from None


def _damage(scan: McapScan, salvage: bool, source: str, what: str) -> ClipError:
    """The error for a damaged file whose ``what`` did not survive."""
    if salvage:
        return ClipError(
            source, f"nothing to salvage: {what} did not survive ({scan.problem})", SALVAGE
        )
    return ClipError(
        source, f"{scan.problem_kind} before {what}: {scan.problem}", scan.problem_kind or INVALID
    )


def _domain_channel(scan: McapScan, spec: ChannelSpec, salvage: bool, source: str) -> int:
    channel = next((c for c in scan.channels.values() if c.topic == spec.topic), None)
    if channel is None:
        if not scan.complete:
            raise _damage(scan, salvage, source, f"channel {spec.topic}")
        raise ClipError(
            source, f"no channel {spec.topic} (not a {CLIP_FORMAT_VERSION} clip)", SCHEMA
        )
    schema = scan.schemas.get(channel.schema_id)
    got = (schema.name, schema.encoding) if schema is not None else ("(none)", "")
    if got != (spec.schema, SCHEMA_ENCODING) or channel.message_encoding != MESSAGE_ENCODING:
        raise ClipError(
            source,
            f"channel {spec.topic} has schema {got[0]!r} ({got[1] or 'no'} encoding) and "
            f"{channel.message_encoding!r} messages, want {spec.schema!r} ({SCHEMA_ENCODING}) "
            f"and {MESSAGE_ENCODING!r}",
            SCHEMA,
        )
    return channel.id


def _parse(
    path: str | os.PathLike[str], *, salvage: bool, max_bytes: int, max_inflate: int
) -> _Parsed:
    source = str(path)
    data = _read_bytes(path, source, max_bytes)
    scan = scan_mcap(data, source=source, max_uncompressed=inflate_budget(len(data), max_inflate))
    try:
        return _check(scan, source, salvage)
    except ClipError as e:
        if scan.complete or salvage or e.kind in (TRUNCATED, CORRUPTED, SALVAGE):
            raise
        # Content that looks wrong in a damaged file: the damage is the reason to report.
        raise ClipError(
            source,
            f"{scan.problem_kind}: {scan.problem} (and then: {e.reason})",
            scan.problem_kind or INVALID,
        ) from None


def _check(scan: McapScan, source: str, salvage: bool) -> _Parsed:
    version = _check_version(scan, source, salvage)
    scene_id = _domain_channel(scan, SCENE, salvage, source)
    frame_id = _domain_channel(scan, FRAME, salvage, source)
    scene, metadata = _check_scene(scan, scene_id, source, salvage)
    frames = _check_frames(scan, frame_id, scene, metadata, source)
    salvaged = _check_count(scan, scene, metadata, len(frames), source, salvage)
    summary = _summary(scan, source, version, scene, metadata, frames, salvaged)
    return _Parsed(scene=scene, frames=frames, summary=summary)


def _check_version(scan: McapScan, source: str, salvage: bool) -> str:
    """Step 3, before anything whose layout the version decides."""
    meta = scan.metadata_named(METADATA_NAME)
    if meta is None:
        if not scan.complete:
            raise _damage(scan, salvage, source, f"the {METADATA_NAME!r} metadata record")
        raise ClipError(source, f"no {METADATA_NAME!r} metadata record: not a DTCCL clip", INVALID)
    version = meta.get("format_version", "")
    if version != CLIP_FORMAT_VERSION:
        raise ClipError(
            source,
            f"clip format version {version!r}; this reader reads {CLIP_FORMAT_VERSION!r}",
            VERSION,
        )
    return version


def _check_scene(
    scan: McapScan, channel_id: int, source: str, salvage: bool
) -> tuple[dict[str, Any], ClipMetadata]:
    """Step 5, the scene: one message, its schema, its metadata and time."""
    msgs = [m for m in scan.messages if m.channel_id == channel_id]
    if not msgs:
        if not scan.complete:
            raise _damage(scan, salvage, source, "the scene message")
        raise ClipError(source, f"no scene message on {SCENE.topic}", INVALID)
    if len(msgs) > 1:
        raise ClipError(source, f"{len(msgs)} scene messages, want 1", INVALID)
    scene = _json(msgs[0], "the scene message", source)
    if isinstance(scene, dict) and scene.get("format_version") != CLIP_FORMAT_VERSION:
        raise ClipError(
            source,
            f"scene message has format version {scene.get('format_version')!r}; this reader "
            f"reads {CLIP_FORMAT_VERSION!r}",
            VERSION,
        )
    problem = schema_error(scene, SCENE.schema)
    if problem:
        raise ClipError(source, f"scene message: {problem}", INVALID)
    metadata = metadata_from_dict(scene["metadata"])
    try:
        check_ids(metadata)
    except ValueError as e:
        raise ClipError(source, f"scene message: {e}", INVALID) from None
    record_meta = scan.metadata_named(METADATA_NAME) or {}
    in_scene = metadata_strings(metadata)
    if in_scene != record_meta:
        keys = set(record_meta) | set(in_scene)
        differ = sorted(k for k in keys if record_meta.get(k) != in_scene.get(k))
        raise ClipError(
            source,
            f"the {METADATA_NAME!r} metadata record and the scene message disagree on "
            f"{', '.join(differ)}",
            INVALID,
        )
    if msgs[0].log_time != metadata.start_time_ns:
        raise ClipError(
            source,
            f"scene message at log time {msgs[0].log_time}, want start_time_ns "
            f"{metadata.start_time_ns}",
            INVALID,
        )
    return scene, metadata


def _check_frames(
    scan: McapScan, channel_id: int, scene: dict[str, Any], metadata: ClipMetadata, source: str
) -> list[dict[str, Any]]:
    """Step 5, the frames: schema, contiguous indices, log times on the 10 Hz grid."""
    t0, dt_ns = metadata.start_time_ns, round(float(scene["dt"]) * 1e9)
    declared = int(scene["num_frames"])
    frames: list[dict[str, Any]] = []
    for i, msg in enumerate(m for m in scan.messages if m.channel_id == channel_id):
        if i >= declared:
            raise ClipError(source, f"more frame messages than the {declared} declared", INVALID)
        doc = _json(msg, f"frame message {i}", source)
        problem = schema_error(doc, FRAME.schema)
        if problem:
            raise ClipError(source, f"frame message {i}: {problem}", INVALID)
        if doc["index"] != i:
            raise ClipError(
                source,
                f"frame message {i} has index {doc['index']}: frames must run 0, 1, 2, ... "
                "without gaps",
                INVALID,
            )
        if msg.log_time != t0 + i * dt_ns:
            raise ClipError(
                source,
                f"frame {i} at log time {msg.log_time}, want {t0 + i * dt_ns} "
                f"(start_time_ns + {i} x {dt_ns} ns)",
                INVALID,
            )
        frames.append(doc)
    return frames


def _check_count(
    scan: McapScan,
    scene: dict[str, Any],
    metadata: ClipMetadata,
    n: int,
    source: str,
    salvage: bool,
) -> bool:
    """Declared vs present frames; for a damaged file, refuse or salvage. True if salvaged."""
    declared = int(scene["num_frames"])
    if scan.complete:
        if n != declared:
            raise ClipError(
                source, f"the scene declares {declared} frames, the file holds {n}", INVALID
            )
        return False
    if not salvage:
        last = f"after frame {n - 1}" if n else "before the first frame"
        hint = "complete chunks" if scan.problem_kind == TRUNCATED else "frames before it"
        raise ClipError(
            source,
            f"{scan.problem_kind} {last} of {declared} (use salvage=True to keep the "
            f"{hint}): {scan.problem}",
            scan.problem_kind or INVALID,
        )
    # The takeover frame must survive, and enough frames for a scenario (history + 2).
    k = metadata.takeover_frame
    need = max(k + 1, int(scene["history_steps"]) + 2)
    if n < need:
        raise ClipError(
            source,
            f"nothing to salvage: only {n} of {declared} frames survive, the takeover "
            f"frame {k} needs {need} ({scan.problem})",
            SALVAGE,
        )
    return True


def _summary(
    scan: McapScan,
    source: str,
    version: str,
    scene: dict[str, Any],
    metadata: ClipMetadata,
    frames: list[dict[str, Any]],
    salvaged: bool,
) -> ClipSummary:
    status = Counter(STATUS_NAMES[f["status"]] for f in frames)
    bits = 0
    for f in frames:
        bits |= f["trigger"]
    counts = Counter(m.channel_id for m in scan.messages)
    order = {c.topic: j for j, c in enumerate(CHANNELS)}  # ours first, in writing order
    channels = []
    for ch in sorted(scan.channels.values(), key=lambda c: (order.get(c.topic, 99), c.id)):
        schema = scan.schemas.get(ch.schema_id)
        channels.append(
            ChannelInfo(
                topic=ch.topic,
                schema=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                message_encoding=ch.message_encoding,
                messages=counts.get(ch.id, 0),
            )
        )
    return ClipSummary(
        path=source,
        file_bytes=scan.size,
        format_version=version,
        metadata=metadata,
        frames=len(frames),
        declared_frames=int(scene["num_frames"]),
        dt=float(scene["dt"]),
        history_steps=int(scene["history_steps"]),
        status_counts={name: status.get(name, 0) for name in STATUS_NAMES},
        triggers=trigger_names(bits),
        channels=tuple(channels),
        chunks=len(scan.chunks),
        library=scan.library,
        salvaged=salvaged,
        problem=scan.problem,
    )
