"""The messages on the wire: pydantic schemas, JSON-encoded, each with a ``protocol`` version.

A clip travels as its MCAP bytes (the payload, encoding ``CLIP_ENCODING``) with a
``ClipHeader`` as the sample's attachment, so the megabytes are never copied into JSON. Every
other message is one JSON object (encoding ``JSON_ENCODING``). ``decode`` turns bytes into a
message or raises ``MessageError`` naming the schema and what is wrong: the daemons log and
count it and go on (a malformed message never crashes them).

Unknown fields are refused (``extra="forbid"``): a field the receiver would silently ignore is
a version mismatch, and the ``protocol`` field says so first. Numbers are finite (``NaN`` and
``Infinity``, which Python's JSON reader accepts, are refused when decoding and by the float
fields themselves). ``json_schemas()`` gives the JSON Schemas of the messages a third party
writes or reads (published as docs/schemas/*.schema.json, a test keeps them equal).
"""

from __future__ import annotations

import json
from typing import Annotated, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from dtccl.errors import DtcclError
from dtccl.ids import ID_PATTERN
from dtccl.protocol import PROTOCOL_VERSION
from dtccl.protocol.keyring import SignedKeyList
from dtccl.protocol.keys import KeyExprError, check_id
from dtccl.protocol.manifest import SignedManifest, parse_version
from dtccl.protocol.timestamp import SignedTimestamp

CLIP_ENCODING = "application/mcap;dtccl.clip/1"
JSON_ENCODING = "application/json"
ARTIFACT_ENCODING = "application/x-tar;dtccl.model/1"

Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
# An id chunk (keys.check_id): the validators below give the readable error, the pattern
# is for the published JSON Schema.
Id = Annotated[str, Field(json_schema_extra={"pattern": f"^{ID_PATTERN}$"})]


class MessageError(DtcclError, ValueError):
    """Bytes that are not a valid message of the expected schema."""


class Message(BaseModel):
    """Base of every message: frozen, strict about unknown fields, versioned."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    protocol: int = Field(default=PROTOCOL_VERSION, json_schema_extra={"const": PROTOCOL_VERSION})

    @field_validator("protocol")
    @classmethod
    def _supported(cls, v: int) -> int:
        if v != PROTOCOL_VERSION:
            raise ValueError(f"protocol version {v} is not supported ({PROTOCOL_VERSION} is)")
        return v


def _id(what: str):
    def check(v: str) -> str:
        try:
            return check_id(v, what)
        except KeyExprError as exc:
            raise ValueError(str(exc)) from None

    return check


class ClipHeader(Message):
    """The attachment of a clip put: who sent it and what the payload must hash to."""

    bus_id: Id
    clip_id: Id
    sha256: Sha256
    length: int = Field(ge=1)
    policy_version: str = ""
    attempt: int = Field(default=1, ge=1)  # 1 = first send; resends count up

    _bus = field_validator("bus_id")(_id("bus id"))
    _clip = field_validator("clip_id")(_id("clip id"))


AckStatus = Literal["stored", "duplicate", "rejected"]


class ClipAck(Message):
    """The cloud's answer to a clip. ``stored`` and ``duplicate`` let the bus delete its copy;
    ``rejected`` with ``retry`` (the bytes were damaged on the way) asks for a resend, without
    ``retry`` (the clip itself is invalid) the bus drops it and counts it.

    ``sha256`` echoes the header's: a bus acts on an ack only if it names the sha256 of the
    clip the bus sent under that id (an ack without one, or with another, is counted and
    ignored: the clip stays spooled). It is absent only where the cloud could not read the
    header at all; such an ack informs (its ``reason`` is logged), it never deletes."""

    bus_id: Id
    clip_id: Id
    status: AckStatus
    sha256: Sha256 | None = None
    retry: bool = False
    reason: str = ""

    _bus = field_validator("bus_id")(_id("bus id"))
    _clip = field_validator("clip_id")(_id("clip id"))


Finite = Field(ge=0, allow_inf_nan=False)
# What a bus reports it runs, ``<dir>@<sha256[:12]>`` (dtccl.fleet.policy_version): id
# characters and ``@`` only (no markup, no control characters reach the dashboard).
_POLICY_VERSION = r"^[A-Za-z0-9._@-]{0,160}$"


class BusStatus(Message):
    """A bus's periodic status (its liveliness token says whether it is up at all).

    Every figure is finite and non-negative; ``model`` is an id and ``model_version`` a
    release version (``N[.N[.N[.N]]]``, ``0`` the shipped base): anything else is refused
    when decoding, before the fleet monitor or the registry sees it."""

    bus_id: str
    route: str = Field(max_length=128)
    time_ns: int = Field(ge=0)
    uptime_s: float = Finite
    policy_version: str = Field(pattern=_POLICY_VERSION)
    model: str
    model_version: str
    release_counter: int = Field(ge=0)
    km: float = Finite
    takeovers: int = Field(ge=0)
    events: int = Field(ge=0)
    spool_depth: int = Field(ge=0)
    spool_bytes: int = Field(ge=0)
    clips_acked: int = Field(ge=0)
    clips_dropped: int = Field(ge=0)
    malformed: int = Field(ge=0)
    # The update channel (``timestamp.Freshness``): ``stale`` = no valid signed "latest"
    # statement within its lifetime (frozen or cut off), ``unknown`` = never had one.
    updates: Literal["fresh", "stale", "unknown"] = "unknown"

    _bus = field_validator("bus_id")(_id("bus id"))
    _model = field_validator("model")(_id("model"))

    @field_validator("model_version")
    @classmethod
    def _version(cls, v: str) -> str:
        parse_version(v)  # ValueError naming the version
        return v


class ModelAnnouncement(Message):
    """A new release for a vehicle class: the signed manifest. Where its artifact is follows
    from the manifest's own signed fields (``keys.artifact_key``), so an announcement cannot
    send a bus to other bytes. ``timestamp``: the cloud's short-lived signed statement that
    this is the class's latest release (``dtccl.protocol.timestamp``), fresh in every
    announcement and ``latest`` reply; a bus that stops getting valid ones reports its update
    channel ``stale`` (frozen) in its status. ``release_keys``: the fleet's current release
    keys signed by the root key (``dtccl.protocol.keyring``), checked by a bus before the
    manifest and the statement: how it learns of a rotated or revoked release key."""

    release: SignedManifest
    timestamp: SignedTimestamp | None = None
    # Left out when absent, so an announcement without one is what a bus built before the
    # field reads (an unknown field, even null, is refused).
    release_keys: SignedKeyList | None = Field(default=None, exclude_if=lambda v: v is None)


UpdateOutcome = Literal["installed", "rejected", "rolled_back"]


class UpdateReport(Message):
    """What a bus did with an announced release; ``reason`` is a ``release.Reason`` code."""

    bus_id: str
    model: str
    version: str
    release_counter: int
    outcome: UpdateOutcome
    reason: str = ""
    detail: str = ""
    time_ns: int

    _bus = field_validator("bus_id")(_id("bus id"))


M = TypeVar("M", bound=BaseModel)


def encode(message: BaseModel) -> bytes:
    """Compact JSON of ``message`` (strict: no NaN)."""
    return json.dumps(
        message.model_dump(mode="json"), separators=(",", ":"), allow_nan=False
    ).encode()


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number (only finite numbers are)")


# The messages with a published JSON Schema (docs/schemas/<file>): the ones a third-party
# sender or receiver of clips must write or read.
PUBLISHED_SCHEMAS: dict[str, type[Message]] = {
    "clip-header.schema.json": ClipHeader,
    "clip-ack.schema.json": ClipAck,
}


def json_schemas() -> dict[str, dict]:
    """File name -> the JSON Schema (2020-12) of each published message, as pydantic
    generates it from the model (validation mode: what a receiver accepts)."""
    out = {}
    for name, model in PUBLISHED_SCHEMAS.items():
        schema = model.model_json_schema(mode="validation")
        out[name] = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"urn:dtccl:schema:{name.removesuffix('.schema.json')}:{PROTOCOL_VERSION}",
            **schema,
        }
    return out


def decode(schema: type[M], data: bytes | None) -> M:
    """``schema`` parsed from JSON ``data``; ``MessageError`` naming the schema and the first
    problems if it is not one."""
    name = schema.__name__
    if data is None:
        raise MessageError(f"{name}: no bytes (missing payload or attachment)")
    try:
        doc = json.loads(data, parse_constant=_no_constant)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MessageError(f"{name}: not JSON: {exc}") from None
    except ValueError as exc:  # NaN / Infinity
        raise MessageError(f"{name}: {exc}") from None
    if not isinstance(doc, dict):
        raise MessageError(f"{name}: expected a JSON object, got {type(doc).__name__}")
    try:
        return schema.model_validate(doc)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(root)'}: {e['msg']}"
            for e in exc.errors()[:3]
        )
        raise MessageError(f"{name}: {problems}") from None


__all__ = [
    "ARTIFACT_ENCODING",
    "CLIP_ENCODING",
    "JSON_ENCODING",
    "PUBLISHED_SCHEMAS",
    "BusStatus",
    "ClipAck",
    "ClipHeader",
    "Message",
    "MessageError",
    "ModelAnnouncement",
    "UpdateReport",
    "decode",
    "encode",
    "json_schemas",
]
