"""The model manifest, its canonical bytes, ed25519 keys, signing and verifying.

A release is a ``Manifest`` (what the artifact is: model, version, sha256, length, the sha256
of each ``chunk_bytes`` piece, created, expires, release counter, vehicle class) signed by a
release key. The chunk digests let a bus judge every reply on its own as it arrives (a bad
reply is that replier's fault, not the release's, and costs at most one chunk of memory),
and the artifact's keys on the link are derived from the signed fields, so nobody can point
a bus at other bytes. The signature covers
``canonical_bytes(manifest)``: JSON with sorted keys, no whitespace, ASCII only, so any
implementation that builds the same object signs the same bytes. A bus pins the public keys it
trusts (``key_id`` = the first 16 hex digits of the sha256 of the raw public key) and
checks the signature before it reads anything else of the manifest.

Keys on disk are PEM: ``NAME.key`` (PKCS8, unencrypted, mode 0600) and ``NAME.pub``
(SubjectPublicKeyInfo).
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import hashlib
import json
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from dtccl.errors import DtcclError

MANIFEST_FORMAT = "dtccl.model-manifest/2"
# The artifact travels in pieces of at most this many bytes (one query each); a bus refuses
# any larger message on its link (``link.BUS_MAX_MESSAGE_BYTES``), so a reply cannot cost it
# more memory than one piece whatever its sender claims.
CHUNK_BYTES = 1 << 20
MIN_CHUNK_BYTES = 4096
_SHA256 = r"^[0-9a-f]{64}$"
_VERSION = re.compile(r"\d{1,9}(\.\d{1,9}){0,3}")


class KeyFileError(DtcclError, ValueError):
    """A key file is missing, unreadable or not an ed25519 key."""


class SignatureError(DtcclError, ValueError):
    """A signature is made by an unknown key or does not verify; ``reason`` is the code."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def parse_version(version: str) -> tuple[int, ...]:
    """``"1.2.0"`` -> ``(1, 2, 0)``; compared as numbers with trailing zeros ignored, so
    ``1.2 == 1.2.0 < 1.10``."""
    if not isinstance(version, str) or not _VERSION.fullmatch(version):
        raise ValueError(f"version {version!r} is not N[.N[.N[.N]]] (digits only)")
    parts = [int(p) for p in version.split(".")]
    while len(parts) > 1 and parts[-1] == 0:
        parts.pop()
    return tuple(parts)


def utc_seconds(value: datetime, what: str = "timestamps") -> datetime:
    """``value`` in UTC, whole seconds (what every signed statement keeps); ``ValueError``
    naming ``what`` for a naive time."""
    if value.tzinfo is None:
        raise ValueError(f"{what} must carry a time zone (UTC)")
    return value.astimezone(UTC).replace(microsecond=0)


class Manifest(BaseModel):
    """What a release artifact is. Times are whole seconds, UTC."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    format: str = MANIFEST_FORMAT
    model: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
    version: str
    sha256: str = Field(pattern=_SHA256)
    length: int = Field(ge=1)
    chunk_bytes: int = Field(ge=MIN_CHUNK_BYTES, le=CHUNK_BYTES)
    chunks: tuple[Annotated[str, Field(pattern=_SHA256)], ...]
    created: datetime
    expires: datetime
    release_counter: int = Field(ge=1)
    vehicle_class: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")

    @field_validator("format")
    @classmethod
    def _format(cls, v: str) -> str:
        if v != MANIFEST_FORMAT:
            raise ValueError(f"manifest format {v!r} is not supported ({MANIFEST_FORMAT})")
        return v

    @field_validator("version")
    @classmethod
    def _version(cls, v: str) -> str:
        parse_version(v)
        return v

    @field_validator("created", "expires")
    @classmethod
    def _times(cls, v: datetime) -> datetime:
        return utc_seconds(v)

    @model_validator(mode="after")
    def _lifetime(self) -> Manifest:
        if self.expires <= self.created:
            raise ValueError(f"manifest expires ({self.expires}) before it is created")
        n = chunk_count(self.length, self.chunk_bytes)
        if len(self.chunks) != n:
            raise ValueError(
                f"{self.length} bytes in chunks of {self.chunk_bytes} are {n} chunks, "
                f"the manifest lists {len(self.chunks)} digests"
            )
        return self

    def chunk_length(self, index: int) -> int:
        """The exact length of piece ``index`` (the last one may be short)."""
        if not 0 <= index < len(self.chunks):
            raise IndexError(f"chunk {index} of {len(self.chunks)}")
        return min(self.chunk_bytes, self.length - index * self.chunk_bytes)


def chunk_count(length: int, chunk_bytes: int) -> int:
    return -(-length // chunk_bytes)


@dataclass(frozen=True)
class ArtifactDigest:
    """What a manifest says about the bytes: ``sha256``, ``length``, ``chunk_bytes`` and the
    sha256 of each piece (``chunks``), as ``Manifest(**digest.fields(), ...)`` takes them."""

    sha256: str
    length: int
    chunk_bytes: int
    chunks: tuple[str, ...]

    def fields(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def digest_artifact(pieces: Iterable[bytes], chunk_bytes: int = CHUNK_BYTES) -> ArtifactDigest:
    """The digest of the bytes ``pieces`` concatenate to (read in any piece sizes: a file is
    digested as it is read, never whole in memory)."""
    whole, chunks, length = hashlib.sha256(), [], 0
    current, filled = hashlib.sha256(), 0
    for piece in pieces:
        view = memoryview(piece)
        whole.update(view)
        length += len(view)
        while len(view):
            take = min(chunk_bytes - filled, len(view))
            current.update(view[:take])
            filled, view = filled + take, view[take:]
            if filled == chunk_bytes:
                chunks.append(current.hexdigest())
                current, filled = hashlib.sha256(), 0
    if filled:
        chunks.append(current.hexdigest())
    return ArtifactDigest(whole.hexdigest(), length, chunk_bytes, tuple(chunks))


def digest_file(path: str | os.PathLike[str], chunk_bytes: int = CHUNK_BYTES) -> ArtifactDigest:
    with open(path, "rb") as f:
        return digest_artifact(iter(lambda: f.read(chunk_bytes), b""), chunk_bytes)


def canonical_json(statement: BaseModel, times: Iterable[str]) -> bytes:
    """The bytes a signature over ``statement`` covers (the manifest, the "latest" statement,
    the key list): sorted keys, no whitespace, ASCII, the ``times`` fields as
    ``YYYY-MM-DDTHH:MM:SSZ``, so any implementation that builds the same object signs the
    same bytes."""
    doc = statement.model_dump(mode="json")
    for k in times:
        doc[k] = getattr(statement, k).strftime("%Y-%m-%dT%H:%M:%SZ")
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


def canonical_bytes(manifest: Manifest) -> bytes:
    """The bytes a manifest's signature covers (``canonical_json``)."""
    return canonical_json(manifest, ("created", "expires"))


class SignedManifest(BaseModel):
    """A manifest with one signature (base64 of the 64-byte ed25519 signature)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    manifest: Manifest
    key_id: Annotated[str, Field(pattern=r"^[0-9a-f]{16}$")]
    signature: str


def raw_public_key(public_key: Ed25519PublicKey) -> bytes:
    """The key's 32 raw bytes."""
    return public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def key_id(public_key: Ed25519PublicKey) -> str:
    return hashlib.sha256(raw_public_key(public_key)).hexdigest()[:16]


def sign_detached(message: bytes, private_key: Ed25519PrivateKey) -> tuple[str, str]:
    """``(key_id, base64 signature)`` of ``message``: what ``verify_detached`` checks."""
    signature = base64.b64encode(private_key.sign(message)).decode()
    return key_id(private_key.public_key()), signature


def sign_manifest(manifest: Manifest, private_key: Ed25519PrivateKey) -> SignedManifest:
    kid, signature = sign_detached(canonical_bytes(manifest), private_key)
    return SignedManifest(manifest=manifest, key_id=kid, signature=signature)


def verify_signature(signed: SignedManifest, trusted: Mapping[str, Ed25519PublicKey]) -> Manifest:
    """The manifest if ``signed`` verifies against a pinned key; ``SignatureError`` with
    ``unknown_key`` or ``bad_signature`` otherwise."""
    verify_detached(canonical_bytes(signed.manifest), signed.key_id, signed.signature, trusted)
    return signed.manifest


def verify_detached(
    message: bytes, key: str, signature: str, trusted: Mapping[str, Ed25519PublicKey]
) -> None:
    """``signature`` (base64) of ``message`` by the pinned key ``key``, or ``SignatureError``
    (``unknown_key`` / ``bad_signature``): every signed statement of the link checks here."""
    public = trusted.get(key)
    if public is None:
        raise SignatureError("unknown_key", f"signed by key {key}, not one of the pinned keys")
    try:
        public.verify(base64.b64decode(signature, validate=True), message)
    except (InvalidSignature, binascii.Error, ValueError):
        raise SignatureError(
            "bad_signature", f"the signature does not verify with key {key}"
        ) from None


# --- keys on disk ------------------------------------------------------------------------------


def generate_keypair(directory: str | os.PathLike[str], name: str) -> tuple[Path, Path]:
    """Write ``NAME.key`` (0600) and ``NAME.pub`` into ``directory``; never overwrites."""
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    private_path, public_path = folder / f"{name}.key", folder / f"{name}.pub"
    for p in (private_path, public_path):
        if p.exists():
            raise FileExistsError(f"{p}: exists; refusing to overwrite a key")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(private_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    public_path.write_bytes(
        key.public_key().public_bytes(
            serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
        )
    )
    return private_path, public_path


def load_private_key(path: str | os.PathLike[str]) -> Ed25519PrivateKey:
    p = Path(path)
    try:
        key = serialization.load_pem_private_key(p.read_bytes(), password=None)
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read private key: {exc.strerror or exc}") from None
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"{p}: not an unencrypted PEM private key: {exc}") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"{p}: not an ed25519 key ({type(key).__name__})")
    return key


def load_public_key(path: str | os.PathLike[str]) -> Ed25519PublicKey:
    p = Path(path)
    try:
        key = serialization.load_pem_public_key(p.read_bytes())
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read public key: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise KeyFileError(f"{p}: not a PEM public key: {exc}") from None
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"{p}: not an ed25519 key ({type(key).__name__})")
    return key


def load_trusted_keys(paths: Iterable[str | os.PathLike[str]]) -> dict[str, Ed25519PublicKey]:
    """Pinned keys by ``key_id`` from public key files (a folder: its ``*.pub`` files)."""
    keys: dict[str, Ed25519PublicKey] = {}
    for path in paths:
        p = Path(path)
        files = sorted(p.glob("*.pub")) if p.is_dir() else [p]
        for f in files:
            public = load_public_key(f)
            keys[key_id(public)] = public
    return keys


def utc_now() -> datetime:
    return datetime.now(UTC).replace(microsecond=0)


__all__ = [
    "CHUNK_BYTES",
    "MANIFEST_FORMAT",
    "ArtifactDigest",
    "KeyFileError",
    "Manifest",
    "SignatureError",
    "SignedManifest",
    "canonical_bytes",
    "canonical_json",
    "chunk_count",
    "digest_artifact",
    "digest_file",
    "generate_keypair",
    "key_id",
    "load_private_key",
    "load_public_key",
    "load_trusted_keys",
    "parse_version",
    "raw_public_key",
    "sign_detached",
    "sign_manifest",
    "utc_now",
    "utc_seconds",
    "verify_detached",
    "verify_signature",
]
