"""Write a ``ClipRecord`` as one MCAP file, atomically and deterministically.

File layout (docs/CLIPS.md): the MCAP header; the metadata record ``dtccl.clip``; chunk 0
with the schemas, the channels and the ``/map`` picture; chunk 1 with the Scene message alone;
then one chunk per ``frames_per_chunk`` frames, each holding those frames' messages on every
per-frame channel; then the summary (schemas, channels, statistics, chunk and metadata
indexes) and the footer.

Chunks are zstd-compressed and closed by ``Writer.flush()`` at those boundaries, not by size.
A file cut short keeps every chunk that ends before the cut and loses the one being written:

- chunk 0 is small (1-6 % of a fleet clip): past it, every later chunk can be read;
- chunk 1, the scene, is the bulk of the head (6-25 % of a fleet clip: every agent's path);
  a cut inside it loses the domain record, which needs the scene whole;
- past chunk 1 a cut loses at most the frames of the chunk being written.

The metadata record lies before every chunk. One frame per chunk (default) keeps a cut's loss
to one frame (0.1 s); it costs file size, measured on the 131-frame test clip: 556 kB, against
410 kB with 5 frames per chunk and 374 kB with all frames in one chunk (zstd no longer sees
the next frame's similar bytes, and each chunk adds ~350 B of headers and indexes).
Disengagements are rare events, so a fraction of a megabyte per clip buys a clip that
survives a cut almost whole.

No wall-clock time enters the file (log times come from ``metadata.start_time_ns``; the
writer's library string names fixed versions), so the same record gives the same bytes.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, IndexType, Writer

from dtccl import __version__
from dtccl.atomic import atomic_file
from dtccl.clips import foxglove
from dtccl.clips.domain import check_writable, frame_message, metadata_strings, scene_message
from dtccl.clips.record import ClipRecord
from dtccl.clips.schemas import (
    CHANNELS,
    FRAME,
    HUMAN_PLAN,
    MAP,
    MESSAGE_ENCODING,
    METADATA_NAME,
    OBJECTS,
    PLANNER_PLAN,
    SCENE,
    SCHEMA_ENCODING,
    TF,
    ChannelSpec,
    schema_bytes,
    schema_error,
)
from dtccl.world.map.types import RoadMap

FRAMES_PER_CHUNK = 1
# Only ``flush()`` closes chunks; the size limit is a backstop far above one frame (~25 kB).
_CHUNK_SIZE_BACKSTOP = 8 << 20


def _library() -> str:
    from importlib.metadata import version

    return f"dtccl {__version__}; mcap-python {version('mcap')}"


def _json(doc: Any) -> bytes:
    # Strict JSON (no NaN tokens) with a fixed layout: the bytes depend on the record only.
    return json.dumps(doc, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode()


def _default_map(record: ClipRecord) -> RoadMap | None:
    from dtccl.world.catalogue.networks import UnknownNetworkError, load_network

    try:
        return load_network(record.scenario.network)
    except UnknownNetworkError:  # a network this install lacks: the route-only picture
        return None


def write_clip(
    record: ClipRecord,
    path: str | os.PathLike[str],
    *,
    road_map: RoadMap | None = None,
    frames_per_chunk: int = FRAMES_PER_CHUNK,
) -> Path:
    """Validate ``record`` and write it to ``path`` as a ``dtccl.clip/1`` MCAP file.

    - ``road_map``: the map drawn on ``/map`` (default: the record's network loaded by name;
      the route alone if that network is unknown here). It never affects the domain channels.
    - ``frames_per_chunk``: frames per zstd chunk (1: a truncated file loses at most 1 frame)

    The file appears complete or not at all: it is written to a temp file in the same folder,
    fsynced, renamed over ``path`` and the folder fsynced; on any error the temp file is
    removed and an existing file at ``path`` is left as it was. Returns ``path``.
    """
    if frames_per_chunk < 1:
        raise ValueError(f"frames_per_chunk must be >= 1, got {frames_per_chunk}")
    record.validate()
    check_writable(record)
    # Whatever the reader would refuse (e.g. an empty clip id) is refused here, before a byte.
    scene = scene_message(record)
    problem = schema_error(scene, SCENE.schema)
    if problem:
        raise ValueError(f"clip cannot be written: scene message: {problem}")
    if road_map is None:
        road_map = _default_map(record)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as f:
        _write(f, record, scene, road_map, frames_per_chunk)
    _fsync_dir(path.parent)
    return path


def _fsync_dir(folder: Path) -> None:
    """Make the rename durable (a bus loses power); not possible on every platform."""
    with contextlib.suppress(OSError):
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def _write(
    f, record: ClipRecord, scene: dict[str, Any], road_map: RoadMap | None, frames_per_chunk: int
) -> None:
    writer = Writer(
        f,
        chunk_size=_CHUNK_SIZE_BACKSTOP,
        compression=CompressionType.ZSTD,
        index_types=IndexType.ALL,
        use_statistics=True,
        enable_crcs=True,
        enable_data_crcs=True,  # DataEnd's CRC covers every byte before it, not just chunks
    )
    writer.start(profile="", library=_library())
    # Before any chunk: it survives any truncation after the first few hundred bytes.
    writer.add_metadata(METADATA_NAME, metadata_strings(record.metadata))
    schema_ids = {
        name: writer.register_schema(name, SCHEMA_ENCODING, schema_bytes(name))
        for name in dict.fromkeys(c.schema for c in CHANNELS)
    }
    channel_ids = {
        c.topic: writer.register_channel(
            c.topic, MESSAGE_ENCODING, schema_ids[c.schema], {"description": c.description}
        )
        for c in CHANNELS
    }
    sequence = dict.fromkeys(channel_ids, 0)

    def put(channel: ChannelSpec, t_ns: int, doc: Any) -> None:
        writer.add_message(
            channel_ids[channel.topic],
            log_time=t_ns,
            data=_json(doc),
            publish_time=t_ns,
            sequence=sequence[channel.topic],
        )
        sequence[channel.topic] += 1

    t0 = record.metadata.start_time_ns
    dt_ns = round(record.scenario.dt * 1e9)
    # Chunk 0 is small and holds what makes every later chunk readable: the schemas and
    # channels, with the /map picture as the message that closes it (the mcap writer writes
    # no chunk without a message). The scene, the bulk of the head (its agents' paths), gets
    # a chunk of its own: a cut inside it costs the domain record, not the channels.
    put(MAP, t0, foxglove.map_update(record, road_map, t0))
    writer.flush()  # chunk 0: schemas, channels, /map
    put(SCENE, t0, scene)
    writer.flush()  # chunk 1: the scene
    for i in range(record.num_frames):
        t = t0 + i * dt_ns
        put(FRAME, t, frame_message(record, i))
        put(TF, t, foxglove.bus_transform(record.scenario.ego_log[i], t))
        put(OBJECTS, t, foxglove.objects_update(record, i, t))
        put(PLANNER_PLAN, t, foxglove.plan_poses(record.planner_plans[i], t))
        put(HUMAN_PLAN, t, foxglove.plan_poses(record.human_plans[i], t))
        if (i + 1) % frames_per_chunk == 0:
            writer.flush()
    writer.finish()
