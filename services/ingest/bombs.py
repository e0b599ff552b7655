"""Decompression bombs: small MCAP files whose one zstd chunk inflates to far more than a clip
(the attack of issue 18: a 13 kB clip that inflates to 400 MiB). For the bench
(``bench/bench_bombs.py``) and the tests; nothing here is used by the service.

The file is well-formed MCAP up to the chunk (header, chunk, DataEnd, footer, magic), so a
reader reaches the chunk and has to decide whether to inflate it. The zstd frame is written
by a streaming compressor fed 1 MiB at a time, so making a bomb costs no memory either.
"""

from __future__ import annotations

import struct

from dtccl.clips.container import (
    MAGIC,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
)

BOMB_INFLATED = 400 << 20  # what the 13 kB bomb inflated to


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _string(s: str) -> bytes:
    raw = s.encode()
    return struct.pack("<I", len(raw)) + raw


def zstd_zeros(n: int, *, window_log: int = 0) -> bytes:
    """One zstd frame of ``n`` zero bytes, without a declared content size (``window_log``:
    the frame's window, 2**window_log bytes; 0: the level's)."""
    import io

    import zstandard

    params = zstandard.ZstdCompressionParameters.from_level(3, window_log=window_log)
    out = io.BytesIO()
    with zstandard.ZstdCompressor(compression_params=params).stream_writer(out, closefd=False) as w:
        step = bytes(1 << 20)
        for start in range(0, n, len(step)):
            w.write(step[: min(len(step), n - start)])
    return out.getvalue()


def zstd_bomb(
    inflated: int = BOMB_INFLATED, *, declared: int | None = None, window_log: int = 0
) -> bytes:
    """An MCAP file of one zstd chunk of ``inflated`` zero bytes. The chunk's header declares
    ``declared`` bytes (default: the truth); a smaller ``declared`` is a lying header, which
    only inflating can catch."""
    payload = zstd_zeros(inflated, window_log=window_log)
    return _one_chunk_file(payload, inflated if declared is None else declared, crc=0)


def _one_chunk_file(payload: bytes, size: int, *, crc: int) -> bytes:
    """Header, one zstd chunk (claiming ``size`` bytes, ``crc``; 0: none), DataEnd, footer."""
    chunk = (
        struct.pack("<QQQI", 0, 0, size, crc)  # start / end time, uncompressed size, CRC
        + _string("zstd")
        + struct.pack("<Q", len(payload))
        + payload
    )
    body = (
        MAGIC
        + _record(OP_HEADER, _string("dtccl.clip") + _string("bomb"))
        + _record(OP_CHUNK, chunk)
        + _record(OP_DATA_END, struct.pack("<I", 0))
    )
    return body + _record(OP_FOOTER, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def budget_bomb(max_inflate_bytes: int | None = None) -> bytes:
    """The costliest clip the decompression budget lets through the scan: one chunk that
    inflates to exactly its budget (``max_inflate_bytes``, the reader's default 16 MiB),
    padded with incompressible bytes until the relative bound allows that much. Its one
    record is a message the scan keeps (a second copy of those bytes, the worst case); the
    reader then refuses the file (no clip metadata)."""
    import os
    import zlib

    import zstandard

    from dtccl.clips.reader import INFLATE_RATIO, MAX_INFLATE_BYTES

    inflated = max_inflate_bytes or MAX_INFLATE_BYTES
    noise = os.urandom(inflated // INFLATE_RATIO + 4096)  # the file must be 1/20 of it
    head = struct.pack("<BQHIQQ", OP_MESSAGE, inflated - 9, 1, 0, 0, 0)  # channel 1, seq/times 0
    content = head + noise + bytes(inflated - len(head) - len(noise))
    payload = zstandard.ZstdCompressor(level=1).compress(content)
    return _one_chunk_file(payload, inflated, crc=zlib.crc32(content))


__all__ = ["BOMB_INFLATED", "budget_bomb", "zstd_bomb", "zstd_zeros"]
