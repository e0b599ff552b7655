"""The release keys under a pinned root key: rotation and revocation (TUF's root role).

A bus pins only the public half of an offline **root** key (``DTCCL_ROOT_KEYS``). The release
keys that may sign manifests and "latest" statements come in a ``KeyList`` signed by that
root: "as of list VERSION, the release keys are K1, K2, ...". The gate attaches its current
signed list to every announcement and ``latest`` reply; a bus takes one only if a pinned root
key signed it and its ``version`` is strictly above the one it holds (``check_key_list``),
then trusts exactly its keys (``trusted_release_keys``), keeps it on disk and refuses an
older list from then on, also after a restart. A release key absent from the newest list is
revoked: a release signed by it is refused ``unknown_key`` like any stranger's.

Choices:

- **Fleet-wide**, not per vehicle class: a release key is the signing identity of the
  release process, not of a class (each manifest and statement already binds its class), and
  a revocation must reach every bus a stolen key could sign for; one list, one counter.
- **No expiry**: the root stays offline; an expiring list would stop every update of the
  fleet the day an operator forgets to re-sign it, while replays and rollbacks are already
  refused by the version, and a freeze of the update channel shows through the short-lived
  "latest" statement (``timestamp.py``). ``issued`` is informational (logs, operators).

The signature covers ``key_list_bytes``: sorted-key compact ASCII JSON, times as
``YYYY-MM-DDTHH:MM:SSZ``, like the manifest's canonical bytes.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Iterable, Mapping
from datetime import datetime
from typing import Annotated, Literal

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from dtccl.errors import DtcclError
from dtccl.protocol.manifest import (
    SignatureError,
    canonical_json,
    key_id,
    raw_public_key,
    sign_detached,
    utc_seconds,
    verify_detached,
)

KEY_LIST_FORMAT: Literal["dtccl.release-keys/1"] = "dtccl.release-keys/1"
# At most this many release keys in one list (a few in rotation; bounds a message's size).
MAX_KEYS = 32

KeyId = Annotated[str, Field(pattern=r"^[0-9a-f]{16}$")]


class KeyListRejected(DtcclError, ValueError):
    """A key list the bus does not take; ``reason`` is one of:

    - ``unknown_root_key``: not signed by a pinned root key
    - ``bad_signature``: the signature does not verify with the root key it names
    - ``key_list_not_newer``: its version is not above the one held (a replay, a rollback,
      or another list under the same version)
    - ``malformed``: it cannot be parsed
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


class ReleaseKey(BaseModel):
    """One release public key: ``key_id`` (as ``manifest.key_id``) and the 32 raw bytes,
    base64. The id must be the key's own."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    key_id: KeyId
    public_key: str

    @model_validator(mode="after")
    def _consistent(self) -> ReleaseKey:
        if key_id(self.public()) != self.key_id:
            raise ValueError(f"key_id {self.key_id} is not the id of its public key")
        return self

    def raw(self) -> bytes:
        try:
            raw = base64.b64decode(self.public_key, validate=True)
        except (binascii.Error, ValueError):
            raise ValueError("public_key is not base64") from None
        if len(raw) != 32:
            raise ValueError(f"public_key has {len(raw)} bytes, an ed25519 key has 32")
        return raw

    def public(self) -> Ed25519PublicKey:
        return Ed25519PublicKey.from_public_bytes(self.raw())

    @classmethod
    def of(cls, public_key: Ed25519PublicKey) -> ReleaseKey:
        raw = raw_public_key(public_key)
        return cls(key_id=key_id(public_key), public_key=base64.b64encode(raw).decode())


class KeyList(BaseModel):
    """The release keys of the fleet as of list ``version`` (>= 1, strictly growing)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    format: Literal["dtccl.release-keys/1"] = KEY_LIST_FORMAT
    version: int = Field(ge=1)
    issued: datetime
    keys: tuple[ReleaseKey, ...] = Field(min_length=1, max_length=MAX_KEYS)

    @field_validator("issued")
    @classmethod
    def _time(cls, v: datetime) -> datetime:
        return utc_seconds(v, "issued")

    @field_validator("keys")
    @classmethod
    def _unique(cls, v: tuple[ReleaseKey, ...]) -> tuple[ReleaseKey, ...]:
        ids = [k.key_id for k in v]
        if len(set(ids)) != len(ids):
            raise ValueError("a release key is listed twice")
        return v

    def key_ids(self) -> tuple[str, ...]:
        return tuple(k.key_id for k in self.keys)


class SignedKeyList(BaseModel):
    """A key list with one root signature (base64 of the 64-byte ed25519 signature)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    key_list: KeyList
    key_id: KeyId
    signature: str


def key_list_bytes(key_list: KeyList) -> bytes:
    """The bytes a root signature covers: sorted keys, no whitespace, ASCII, ``Z`` time."""
    return canonical_json(key_list, ("issued",))


def sign_key_list(
    release_keys: Iterable[Ed25519PublicKey],
    root_key: Ed25519PrivateKey,
    *,
    version: int,
    now: datetime,
) -> SignedKeyList:
    """Sign "the release keys are ``release_keys``" as list ``version`` (keys sorted by id,
    so the same keys give the same bytes)."""
    keys = sorted((ReleaseKey.of(k) for k in release_keys), key=lambda k: k.key_id)
    kl = KeyList(version=version, issued=now, keys=tuple(keys))
    kid, signature = sign_detached(key_list_bytes(kl), root_key)
    return SignedKeyList(key_list=kl, key_id=kid, signature=signature)


def verify_key_list(signed: SignedKeyList, root_keys: Mapping[str, Ed25519PublicKey]) -> KeyList:
    """The list if a pinned root key signed it; ``KeyListRejected`` (``unknown_root_key`` /
    ``bad_signature``) otherwise. No version check: see ``check_key_list``."""
    try:
        verify_detached(key_list_bytes(signed.key_list), signed.key_id, signed.signature,
                        root_keys)  # fmt: skip
    except SignatureError as exc:
        reason = "unknown_root_key" if exc.reason == "unknown_key" else exc.reason
        detail = (
            f"key list signed by key {signed.key_id}, not a pinned root key"
            if reason == "unknown_root_key"
            else str(exc)
        )
        raise KeyListRejected(reason, detail) from None
    return signed.key_list


def check_key_list(
    signed: SignedKeyList,
    *,
    root_keys: Mapping[str, Ed25519PublicKey],
    installed_version: int,
) -> KeyList:
    """The list if a bus holding list ``installed_version`` (0: none yet) may take it:
    signed by a pinned root key, and strictly newer (``key_list_not_newer`` otherwise: a
    replayed or rolled-back list, or a second list under the same version)."""
    kl = verify_key_list(signed, root_keys)
    if kl.version <= installed_version:
        raise KeyListRejected(
            "key_list_not_newer",
            f"key list version {kl.version} is not above the held {installed_version}",
        )
    return kl


def parse_key_list(data: bytes | str) -> SignedKeyList:
    """A signed key list from its JSON; ``KeyListRejected("malformed", ...)`` if it is not."""
    try:
        return SignedKeyList.model_validate_json(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(root)"
        raise KeyListRejected(
            "malformed", f"not a signed key list: {where}: {first['msg']}"
        ) from None


def trusted_release_keys(key_list: KeyList) -> dict[str, Ed25519PublicKey]:
    """The release keys by ``key_id``: the ``trusted_keys`` the release checks use."""
    return {k.key_id: k.public() for k in key_list.keys}


__all__ = [
    "KEY_LIST_FORMAT",
    "MAX_KEYS",
    "KeyList",
    "KeyListRejected",
    "ReleaseKey",
    "SignedKeyList",
    "check_key_list",
    "key_list_bytes",
    "parse_key_list",
    "sign_key_list",
    "trusted_release_keys",
    "verify_key_list",
]
