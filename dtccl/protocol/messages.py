"""The messages on the wire: pydantic schemas, JSON-encoded, each with a ``protocol`` version.

A clip travels as its MCAP bytes (the payload, encoding ``CLIP_ENCODING``) with a
``ClipHeader`` as the sample's attachment, so the megabytes are never copied into JSON. Every
other message is one JSON object (encoding ``JSON_ENCODING``). ``decode`` turns bytes into a
message or raises ``MessageError`` naming the schema and what is wrong: the daemons log and
count it and go on (a malformed message never crashes them).

Unknown fields are refused (``extra="forbid"``): a field the receiver would silently ignore is
a version mismatch, and the ``protocol`` field says so first.
"""

from __future__ import annotations

import json
from typing import Annotated, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from dtccl.protocol import PROTOCOL_VERSION
from dtccl.protocol.keys import KeyExprError, check_id
from dtccl.protocol.manifest import SignedManifest

CLIP_ENCODING = "application/mcap;dtccl.clip/1"
JSON_ENCODING = "application/json"
ARTIFACT_ENCODING = "application/x-tar;dtccl.model/1"

Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


class MessageError(ValueError):
    """Bytes that are not a valid message of the expected schema."""


class Message(BaseModel):
    """Base of every message: frozen, strict about unknown fields, versioned."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    protocol: int = PROTOCOL_VERSION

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

    bus_id: str
    clip_id: str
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
    ``retry`` (the clip itself is invalid) the bus drops it and counts it."""

    bus_id: str
    clip_id: str
    status: AckStatus
    sha256: Sha256 | None = None
    retry: bool = False
    reason: str = ""

    _bus = field_validator("bus_id")(_id("bus id"))
    _clip = field_validator("clip_id")(_id("clip id"))


class BusStatus(Message):
    """A bus's periodic status (its liveliness token says whether it is up at all)."""

    bus_id: str
    route: str
    time_ns: int
    uptime_s: float = Field(ge=0)
    policy_version: str
    model: str
    model_version: str
    release_counter: int = Field(ge=0)
    km: float = Field(ge=0)
    takeovers: int = Field(ge=0)
    events: int = Field(ge=0)
    spool_depth: int = Field(ge=0)
    spool_bytes: int = Field(ge=0)
    clips_acked: int = Field(ge=0)
    clips_dropped: int = Field(ge=0)
    malformed: int = Field(ge=0)

    _bus = field_validator("bus_id")(_id("bus id"))


class ModelAnnouncement(Message):
    """A new release for a vehicle class: the signed manifest and where to fetch it."""

    release: SignedManifest
    artifact_key: str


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


def decode(schema: type[M], data: bytes | None) -> M:
    """``schema`` parsed from JSON ``data``; ``MessageError`` naming the schema and the first
    problems if it is not one."""
    name = schema.__name__
    if data is None:
        raise MessageError(f"{name}: no bytes (missing payload or attachment)")
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MessageError(f"{name}: not JSON: {exc}") from None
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
    "BusStatus",
    "ClipAck",
    "ClipHeader",
    "Message",
    "MessageError",
    "ModelAnnouncement",
    "UpdateReport",
    "decode",
    "encode",
]
