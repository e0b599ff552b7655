"""A bounded, fail-soft scan of an MCAP file's records (the container layer of the reader).

Why not ``mcap.reader``: its seeking reader needs the summary at the end of the file (gone
when the file is truncated), and its stream reader trusts length prefixes (a short read
returns fewer bytes silently) and decompresses whatever size a chunk claims. Clips arrive
over a radio link from buses that lose power; the reader must tell *what* is wrong and keep
what is right. This scan parses the records itself with every length checked against the
bytes that exist, caps decompression, checks every CRC the writer sets (chunk contents, the
data section, the summary), and never raises on a damaged file: it stops at the first bad
record and reports the complete messages before it plus ``problem`` (why it stopped). Only
input that is not MCAP at all (too short, wrong magic) raises.

Messages are kept whole-chunk-at-a-time: a chunk contributes all of its messages or none.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from dtccl.clips.errors import CORRUPTED, NOT_MCAP, SIZE, TRUNCATED, ClipError
from dtccl.errors import DtcclError

MAGIC = b"\x89MCAP0\r\n"

# Record opcodes (MCAP specification) of the records the scan reads; others are skipped.
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_STATISTICS, OP_METADATA, OP_DATA_END = 0x06, 0x0B, 0x0C, 0x0F
_FOOTER_PREFIX = 1 + 8 + 8 + 8  # opcode, length, summary_start, summary_offset_start


class _Malformed(DtcclError, ValueError):
    """A record whose fields do not fit its bytes."""


@dataclass(frozen=True)
class SchemaRecord:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class MessageRecord:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class ChunkRecord:
    """Where a chunk lies in the file (``offset`` of its record) and how many messages it had."""

    offset: int
    length: int
    messages: int


@dataclass(frozen=True)
class Statistics:
    message_count: int
    chunk_count: int
    channel_message_counts: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class McapScan:
    """What a scan found. ``complete``: every record through the footer and the closing magic
    parsed and every CRC matched; else ``problem`` says where and why it stopped and
    ``problem_kind`` is ``TRUNCATED`` or ``CORRUPTED`` (``messages`` still holds the complete
    chunks before that point)."""

    size: int
    profile: str
    library: str
    metadata: tuple[tuple[str, tuple[tuple[str, str], ...]], ...]
    schemas: dict[int, SchemaRecord]
    channels: dict[int, ChannelRecord]
    messages: tuple[MessageRecord, ...]
    chunks: tuple[ChunkRecord, ...]
    statistics: Statistics | None
    complete: bool
    problem: str | None = None
    problem_kind: str | None = None

    def metadata_named(self, name: str) -> dict[str, str] | None:
        """The first metadata record called ``name``, or ``None``."""
        return next((dict(kv) for n, kv in self.metadata if n == name), None)


class _Cursor:
    """Reads little-endian fields from ``buf``; ``_Malformed`` instead of a short read."""

    def __init__(self, buf: memoryview) -> None:
        self.buf, self.pos = buf, 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.buf):
            raise _Malformed(f"a field of {n} bytes runs past the record's end")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def _int(self, fmt: str, size: int) -> int:
        return struct.unpack(fmt, self.take(size))[0]

    def u16(self) -> int:
        return self._int("<H", 2)

    def u32(self) -> int:
        return self._int("<I", 4)

    def u64(self) -> int:
        return self._int("<Q", 8)

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode("utf-8")

    def string_map(self) -> tuple[tuple[str, str], ...]:
        length = self.u32()
        end = self.pos + length
        pairs = []
        while self.pos < end:
            pairs.append((self.string(), self.string()))
        if self.pos != end:
            raise _Malformed("a string map runs past its declared length")
        return tuple(pairs)

    def rest(self) -> bytes:
        return bytes(self.take(len(self.buf) - self.pos))


class _State:
    """What the scan has accepted so far (only whole records / whole chunks get in)."""

    def __init__(self) -> None:
        self.schemas: dict[int, SchemaRecord] = {}
        self.channels: dict[int, ChannelRecord] = {}
        self.messages: list[MessageRecord] = []
        self.chunks: list[ChunkRecord] = []
        self.metadata: list[tuple[str, tuple[tuple[str, str], ...]]] = []
        self.statistics: Statistics | None = None
        self.profile = self.library = ""

    def add_schema(self, rec: SchemaRecord) -> None:
        old = self.schemas.setdefault(rec.id, rec)
        if old != rec:
            raise _Malformed(f"schema id {rec.id} is defined twice, differently")

    def add_channel(self, rec: ChannelRecord) -> None:
        old = self.channels.setdefault(rec.id, rec)
        if old != rec:
            raise _Malformed(f"channel id {rec.id} is defined twice, differently")


def _schema(c: _Cursor) -> SchemaRecord:
    sid, name, enc = c.u16(), c.string(), c.string()
    return SchemaRecord(sid, name, enc, bytes(c.take(c.u32())))


def _channel(c: _Cursor) -> ChannelRecord:
    cid, sid = c.u16(), c.u16()
    return ChannelRecord(cid, sid, c.string(), c.string(), c.string_map())


def _message(c: _Cursor) -> MessageRecord:
    cid, seq, log_time, pub = c.u16(), c.u32(), c.u64(), c.u64()
    return MessageRecord(cid, seq, log_time, pub, c.rest())


_INFLATE_STEP = 1 << 20  # inflate 1 MiB at a time, so a budget is checked as bytes appear


class _OverBudget(DtcclError):
    """A chunk inflates past what the scan may still decompress."""


def _decompress(compression: str, payload: memoryview, size: int, budget: int) -> bytes | bytearray:
    """The chunk's ``size`` bytes. Inflated step by step and refused (``_OverBudget``) as soon
    as the output passes ``budget``, whatever the headers claim: a lying frame header or chunk
    size costs at most ``min(size, budget)`` + one step of memory."""
    out: bytes | bytearray
    if compression == "":
        out = bytes(payload)
    elif compression == "zstd":
        import zstandard

        try:
            # A frame header may declare its size: refuse a lie before allocating for it.
            declared = zstandard.frame_content_size(bytes(payload[:18]))
            if declared not in (-1, size):
                raise _Malformed(f"zstd frame declares {declared} bytes, the chunk {size}")
            limit = min(size, budget)
            # A frame may also claim a huge window (allocated up front): allow no more than
            # the power of two above what this chunk may inflate to.
            window = 1 << max(20, limit.bit_length())
            inflater = zstandard.ZstdDecompressor(max_window_size=window)
            buf = bytearray(limit + 1)  # one buffer, filled in steps: no second copy to join
            view, got = memoryview(buf), 0
            with inflater.stream_reader(bytes(payload)) as reader:
                while got <= limit:
                    n = reader.readinto(view[got : min(got + _INFLATE_STEP, limit + 1)])
                    if not n:
                        break
                    got += n
            view.release()
            if got > budget:
                raise _OverBudget
            if got > size:  # stopped there: it would have gone on
                raise _Malformed(f"chunk decompresses to more than its header's {size} bytes")
            del buf[got:]
            out = buf
        except zstandard.ZstdError as e:
            raise _Malformed(f"zstd data does not decompress ({e})") from None
    else:
        raise _Malformed(f"unsupported chunk compression {compression!r}")
    if len(out) != size:
        raise _Malformed(f"chunk decompresses to {len(out)} bytes, its header says {size}")
    return out


def _chunk_records(data: bytes | bytearray, state: _State) -> int:
    """Parse a chunk's records into a scratch list; commit them only if all parse."""
    schemas, channels, messages = [], [], []
    buf, pos = memoryview(data), 0
    while pos < len(buf):
        if pos + 9 > len(buf):
            raise _Malformed("chunk ends inside a record header")
        op, length = struct.unpack_from("<BQ", buf, pos)
        end = pos + 9 + length
        if end > len(buf):
            raise _Malformed("a record inside the chunk runs past the chunk's end")
        c = _Cursor(buf[pos + 9 : end])
        if op == OP_SCHEMA:
            schemas.append(_schema(c))
        elif op == OP_CHANNEL:
            channels.append(_channel(c))
        elif op == OP_MESSAGE:
            messages.append(_message(c))
        pos = end
    for s in schemas:
        state.add_schema(s)
    for ch in channels:
        state.add_channel(ch)
    state.messages.extend(messages)
    return len(messages)


def scan_mcap(data: bytes, *, source: str, max_uncompressed: int) -> McapScan:
    """Scan the bytes of an MCAP file (see the module docstring).

    ``max_uncompressed`` caps the total size chunks may decompress to (a ``ClipError`` of kind
    ``size`` beyond it: a small file must not expand into gigabytes). Raises ``ClipError``
    (kind ``not_mcap``) for input that is not MCAP."""
    n = len(data)
    if n == 0:
        raise ClipError(source, "empty file, not an MCAP clip", NOT_MCAP)
    if n < len(MAGIC) or data[: len(MAGIC)] != MAGIC:
        got = data[: len(MAGIC)]
        raise ClipError(source, f"not an MCAP file (starts with {got!r})", NOT_MCAP)
    state = _State()
    budget = max_uncompressed
    pos, seen_header, data_end, summary_start = len(MAGIC), False, None, None
    problem = kind = None
    complete = False
    while True:
        if pos + 9 > n:
            where = "at the end of a record" if pos == n else "inside a record header"
            problem, kind = f"file ends at byte {n} {where}, before the MCAP footer", TRUNCATED
            break
        op, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > n:
            if data[-len(MAGIC) :] == MAGIC:  # the file ends as a whole one does: a bad length
                problem = (
                    f"corrupted record at byte {pos} (opcode {op:#04x}): it claims {length} "
                    f"bytes, past the end of the file ({n})"
                )
                kind = CORRUPTED
            else:
                problem = (
                    f"record at byte {pos} (opcode {op:#04x}, {length} bytes) is cut off at {n}"
                )
                kind = TRUNCATED
            break
        c = _Cursor(memoryview(data)[pos + 9 : end])
        try:
            if not seen_header:
                if op != OP_HEADER:
                    raise _Malformed("the first record is not an MCAP header")
                state.profile, state.library = c.string(), c.string()
                seen_header = True
            elif op == OP_CHUNK:
                if data_end is not None:
                    raise _Malformed("a chunk after the data section's end")
                _t0, _t1, size, crc = c.u64(), c.u64(), c.u64(), c.u32()
                compression = c.string()
                payload = c.take(c.u64())
                try:
                    if size > budget:
                        raise _OverBudget
                    raw = _decompress(compression, payload, size, budget)
                except _OverBudget:
                    raise ClipError(
                        source,
                        f"chunks decompress to more than {max_uncompressed} bytes, the "
                        f"decompression budget of this {n}-byte file (a zip bomb?)",
                        SIZE,
                    ) from None
                budget -= size
                if crc and zlib.crc32(raw) != crc:
                    raise _Malformed("chunk CRC mismatch")
                count = _chunk_records(raw, state)
                state.chunks.append(ChunkRecord(pos, end - pos, count))
            elif op == OP_SCHEMA:
                state.add_schema(_schema(c))
            elif op == OP_CHANNEL:
                state.add_channel(_channel(c))
            elif op == OP_MESSAGE and data_end is None:
                state.messages.append(_message(c))
            elif op == OP_METADATA and data_end is None:
                state.metadata.append((c.string(), c.string_map()))
            elif op == OP_DATA_END:
                crc = c.u32()
                if crc and zlib.crc32(data[:pos]) != crc:
                    raise _Malformed("data section CRC mismatch")
                data_end = pos
            elif op == OP_STATISTICS:
                msgs, _schemas, _channels, _att, _meta = c.u64(), c.u16(), c.u32(), c.u32(), c.u32()
                chunks = c.u32()
                c.u64(), c.u64()
                counts = bytes(c.take(c.u32()))
                if len(counts) % 10:
                    raise _Malformed("statistics: channel counts of odd length")
                pairs = tuple(struct.iter_unpack("<HQ", counts))
                state.statistics = Statistics(msgs, chunks, pairs)
            elif op == OP_FOOTER:
                summary_start, _offsets, crc = c.u64(), c.u64(), c.u32()
                first = summary_start if summary_start else pos
                if crc and zlib.crc32(data[first : pos + _FOOTER_PREFIX]) != crc:
                    raise _Malformed("summary CRC mismatch")
                tail = data[end:]
                if tail != MAGIC:
                    if MAGIC.startswith(tail):
                        problem, kind = "file ends inside the closing MCAP magic", TRUNCATED
                        break
                    raise _Malformed("the footer is not followed by the MCAP magic")
                if data_end is None:
                    raise _Malformed("no DataEnd record before the footer")
                complete = True
                break
            # Other records (indexes, attachments, summary offsets) carry nothing we need.
        except (_Malformed, UnicodeDecodeError, struct.error) as e:
            problem, kind = f"corrupted record at byte {pos} (opcode {op:#04x}): {e}", CORRUPTED
            break
        pos = end
    if complete and state.statistics is not None:
        stats = state.statistics
        if stats.message_count != len(state.messages) or stats.chunk_count != len(state.chunks):
            complete = False
            problem, kind = (
                f"the summary counts {stats.message_count} messages in {stats.chunk_count} "
                f"chunks, the file holds {len(state.messages)} in {len(state.chunks)}",
                CORRUPTED,
            )
    return McapScan(
        size=n,
        profile=state.profile,
        library=state.library,
        metadata=tuple(state.metadata),
        schemas=state.schemas,
        channels=state.channels,
        messages=tuple(state.messages),
        chunks=tuple(state.chunks),
        statistics=state.statistics,
        complete=complete,
        problem=problem,
        problem_kind=kind,
    )
