"""The signed "latest" statement: how a bus tells a frozen update channel from a quiet one.

A signed manifest lives for weeks, so a replayed old release still verifies: someone who can
only answer a bus's queries with yesterday's (valid) announcement freezes it on the old model,
and the bus cannot tell. TUF's timestamp role closes that gap. With every announcement and
every ``latest`` reply the cloud signs a short-lived ``Timestamp``: "for vehicle class C the
latest release is counter N, manifest digest D, as of ISSUED, good until EXPIRES" (minutes,
not weeks). A bus accepts a statement only if it is signed by a pinned release key, for its
class, not expired, not older than one it accepted before, and names the manifest it came
with (``check_timestamp``). ``Freshness`` then says whether the bus has heard a valid one
within its lifetime: ``fresh``, ``stale`` (it had one and it lapsed: frozen, or cut off) or
``unknown`` (never had one). The bus reports that in its status (``BusStatus.updates``).

The signature covers ``timestamp_bytes``: sorted-key compact ASCII JSON, times as
``YYYY-MM-DDTHH:MM:SSZ``, like the manifest's canonical bytes.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Annotated, Literal

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from dtccl.errors import DtcclError
from dtccl.protocol.manifest import (
    Manifest,
    SignatureError,
    canonical_bytes,
    canonical_json,
    sign_detached,
    utc_seconds,
    verify_detached,
)

TIMESTAMP_FORMAT: Literal["dtccl.timestamp/1"] = "dtccl.timestamp/1"
# Long enough to span a few of a bus's 60 s "latest" queries and some clock skew, short
# enough that a freeze shows within minutes.
DEFAULT_LIFETIME = timedelta(minutes=10)

Freshness = Literal["fresh", "stale", "unknown"]


class TimestampRejected(DtcclError, ValueError):
    """A statement the bus does not accept; ``reason`` is the code (as ``release.Reason``)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


class Timestamp(BaseModel):
    """The latest release of a vehicle class as of ``issued`` (whole seconds, UTC)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    format: Literal["dtccl.timestamp/1"] = TIMESTAMP_FORMAT
    vehicle_class: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
    release_counter: int = Field(ge=1)
    manifest_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    issued: datetime
    expires: datetime

    @field_validator("issued", "expires")
    @classmethod
    def _times(cls, v: datetime) -> datetime:
        return utc_seconds(v)

    @model_validator(mode="after")
    def _lifetime(self) -> Timestamp:
        if self.expires <= self.issued:
            raise ValueError(f"timestamp expires ({self.expires}) before it is issued")
        return self


class SignedTimestamp(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    timestamp: Timestamp
    key_id: Annotated[str, Field(pattern=r"^[0-9a-f]{16}$")]
    signature: str


def manifest_digest(manifest: Manifest) -> str:
    """The sha256 of the manifest's canonical bytes: what a timestamp names."""
    return hashlib.sha256(canonical_bytes(manifest)).hexdigest()


def timestamp_bytes(ts: Timestamp) -> bytes:
    return canonical_json(ts, ("issued", "expires"))


def sign_timestamp(
    manifest: Manifest,
    private_key: Ed25519PrivateKey,
    *,
    now: datetime,
    lifetime: timedelta = DEFAULT_LIFETIME,
) -> SignedTimestamp:
    """A statement that ``manifest`` is its class's latest release as of ``now``."""
    ts = Timestamp(
        vehicle_class=manifest.vehicle_class,
        release_counter=manifest.release_counter,
        manifest_sha256=manifest_digest(manifest),
        issued=now,
        expires=now + lifetime,
    )
    kid, signature = sign_detached(timestamp_bytes(ts), private_key)
    return SignedTimestamp(timestamp=ts, key_id=kid, signature=signature)


def check_timestamp(
    signed: SignedTimestamp,
    *,
    trusted_keys: Mapping[str, Ed25519PublicKey],
    vehicle_class: str,
    manifest: Manifest,
    now: datetime,
    last_issued: datetime | None,
) -> Timestamp:
    """The statement if a bus of ``vehicle_class`` may take it as fresh news about
    ``manifest`` (the release it came with); ``TimestampRejected`` otherwise:
    ``unknown_key`` / ``bad_signature``, ``wrong_vehicle_class``, ``expired``,
    ``timestamp_rollback`` (issued before one accepted earlier: a replay) and
    ``timestamp_mismatch`` (it names another release than the one it came with)."""
    try:
        verify_detached(timestamp_bytes(signed.timestamp), signed.key_id, signed.signature,
                        trusted_keys)  # fmt: skip
    except SignatureError as exc:
        raise TimestampRejected(exc.reason, str(exc)) from None
    ts = signed.timestamp
    if ts.vehicle_class != vehicle_class:
        raise TimestampRejected(
            "wrong_vehicle_class",
            f"timestamp is for vehicle class {ts.vehicle_class!r}, this bus is {vehicle_class!r}",
        )
    if now >= ts.expires:
        raise TimestampRejected("expired", f"timestamp expired at {ts.expires.isoformat()}")
    if last_issued is not None and ts.issued < last_issued:
        raise TimestampRejected(
            "timestamp_rollback",
            f"timestamp issued {ts.issued.isoformat()}, before the one accepted "
            f"({last_issued.isoformat()})",
        )
    if (ts.release_counter, ts.manifest_sha256) != (
        manifest.release_counter,
        manifest_digest(manifest),
    ):
        raise TimestampRejected(
            "timestamp_mismatch",
            f"timestamp names release {ts.release_counter} ({ts.manifest_sha256[:12]}…), "
            f"it came with release {manifest.release_counter}",
        )
    return ts


@dataclass
class FreshnessClock:
    """What a bus knows about its update channel: the newest accepted statement's times."""

    last_issued: datetime | None = None
    fresh_until: datetime | None = None

    def accept(self, ts: Timestamp) -> None:
        self.last_issued = ts.issued
        self.fresh_until = (
            ts.expires if self.fresh_until is None else max(self.fresh_until, ts.expires)
        )

    def state(self, now: datetime) -> Freshness:
        if self.fresh_until is None:
            return "unknown"
        return "fresh" if now < self.fresh_until else "stale"


__all__ = [
    "DEFAULT_LIFETIME",
    "TIMESTAMP_FORMAT",
    "Freshness",
    "FreshnessClock",
    "SignedTimestamp",
    "Timestamp",
    "TimestampRejected",
    "check_timestamp",
    "manifest_digest",
    "sign_timestamp",
    "timestamp_bytes",
]
