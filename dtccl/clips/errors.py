"""``ClipError``: a clip file that cannot be read, with the file and the reason."""

from __future__ import annotations

from dtccl.errors import DtcclError

# Why a clip was refused (``ClipError.kind``), so that a caller (the ingest service) can map
# them to its own answers (e.g. 413 for ``size``) without parsing the message.
SIZE = "size"  # over the byte limit
NOT_MCAP = "not_mcap"  # empty, too short or wrong magic
TRUNCATED = "truncated"  # the file stops before the MCAP footer
CORRUPTED = "corrupted"  # a record that does not parse, a CRC or count that does not match
VERSION = "version"  # a clip format version this reader does not read
SCHEMA = "schema"  # a domain channel with the wrong schema name or encoding
INVALID = "invalid"  # well-formed MCAP whose clip content is wrong (frames, shapes, values)
SALVAGE = "salvage"  # salvage asked for, but too little survived (no scene / no takeover)
ERROR_KINDS = (SIZE, NOT_MCAP, TRUNCATED, CORRUPTED, VERSION, SCHEMA, INVALID, SALVAGE)


class ClipError(DtcclError, ValueError):
    """A clip that cannot be read. ``str(e)`` is ``"<file>: <reason>"``; ``source`` (the file),
    ``reason`` and ``kind`` (one of ``ERROR_KINDS``) are kept as attributes."""

    def __init__(self, source: str, reason: str, kind: str = INVALID) -> None:
        super().__init__(f"{source}: {reason}")
        self.source, self.reason, self.kind = source, reason, kind
