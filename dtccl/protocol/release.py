"""The OTA acceptance rules (TUF / Uptane's, shared/ANCHORS.md §5), as pure functions.

A bus accepts a release only if, in this order:

1. the manifest is signed by a pinned key (``unknown_key``) and the signature verifies
   (``bad_signature``)
2. it is for this bus's vehicle class (``wrong_vehicle_class``) and model (``wrong_model``)
3. it has not expired (``expired``)
4. its version is strictly newer than the installed one (``version_not_newer``: a replayed
   older release or the same one again), and so is its release counter
   (``release_counter_not_newer``)
5. its length is at most what the bus will download (``too_large``), checked before any byte
   is fetched; then each piece as it arrives has exactly its length (``wrong_length``) and
   the sha256 the manifest lists for it (``wrong_hash``), and the whole artifact the
   manifest's sha256 (``check_chunk``, ``check_artifact``)

A piece that fails is that reply's fault: the bus tries the next reply, then asks again later
(``RETRYABLE``), so a replier with junk cannot make a genuine release unreachable.

A refusal is a ``ReleaseRejected`` with one of the ``Reason`` codes and a sentence.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from dtccl.errors import DtcclError
from dtccl.protocol.manifest import (
    Manifest,
    SignatureError,
    SignedManifest,
    parse_version,
    verify_signature,
)


class Reason(StrEnum):
    UNKNOWN_KEY = "unknown_key"
    BAD_SIGNATURE = "bad_signature"
    WRONG_VEHICLE_CLASS = "wrong_vehicle_class"
    WRONG_MODEL = "wrong_model"
    EXPIRED = "expired"
    VERSION_NOT_NEWER = "version_not_newer"
    RELEASE_COUNTER_NOT_NEWER = "release_counter_not_newer"
    TOO_LARGE = "too_large"
    WRONG_LENGTH = "wrong_length"
    WRONG_HASH = "wrong_hash"
    MALFORMED = "malformed"  # the announcement or artifact cannot be parsed / unpacked
    FETCH_FAILED = "fetch_failed"  # no artifact came back (retried on the next announcement)
    SMOKE_FAILED = "smoke_failed"  # the model loaded but its output is not finite: rolled back


class ReleaseRejected(DtcclError):
    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason, self.detail = reason, detail


@dataclass(frozen=True)
class Installed:
    """What a bus runs now: ``version`` ``"0"`` / counter 0 for the shipped base policy."""

    model: str
    version: str = "0"
    release_counter: int = 0


def check_manifest(
    signed: SignedManifest,
    *,
    trusted_keys: Mapping[str, Ed25519PublicKey],
    installed: Installed,
    vehicle_class: str,
    now: datetime,
    max_bytes: int,
) -> Manifest:
    """The manifest if the release may be fetched; ``ReleaseRejected`` otherwise."""
    try:
        m = verify_signature(signed, trusted_keys)
    except SignatureError as exc:
        raise ReleaseRejected(Reason(exc.reason), str(exc)) from None
    if m.vehicle_class != vehicle_class:
        raise ReleaseRejected(
            Reason.WRONG_VEHICLE_CLASS,
            f"release is for vehicle class {m.vehicle_class!r}, this bus is {vehicle_class!r}",
        )
    if m.model != installed.model:
        raise ReleaseRejected(
            Reason.WRONG_MODEL, f"release is model {m.model!r}, this bus runs {installed.model!r}"
        )
    if now >= m.expires:
        raise ReleaseRejected(Reason.EXPIRED, f"manifest expired at {m.expires.isoformat()}")
    if parse_version(m.version) <= parse_version(installed.version):
        raise ReleaseRejected(
            Reason.VERSION_NOT_NEWER,
            f"version {m.version} is not newer than the installed {installed.version}",
        )
    if m.release_counter <= installed.release_counter:
        raise ReleaseRejected(
            Reason.RELEASE_COUNTER_NOT_NEWER,
            f"release counter {m.release_counter} is not above the installed "
            f"{installed.release_counter}",
        )
    if m.length > max_bytes:
        raise ReleaseRejected(
            Reason.TOO_LARGE, f"artifact of {m.length} bytes exceeds the limit of {max_bytes}"
        )
    return m


# Refusals of a reply, not of the release: the updater asks again.
RETRYABLE = frozenset({Reason.WRONG_LENGTH, Reason.WRONG_HASH, Reason.FETCH_FAILED})


def check_chunk(data: bytes, manifest: Manifest, index: int) -> None:
    """Piece ``index`` of the artifact: its exact length first, then its sha256."""
    want = manifest.chunk_length(index)
    if len(data) != want:
        raise ReleaseRejected(
            Reason.WRONG_LENGTH,
            f"chunk {index} has {len(data)} bytes, the manifest says {want}",
        )
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest.chunks[index]:
        raise ReleaseRejected(
            Reason.WRONG_HASH,
            f"chunk {index} sha256 {digest} is not the manifest's {manifest.chunks[index]}",
        )


def check_artifact(data: bytes, manifest: Manifest) -> None:
    """Length first (cheap, and it bounds the hashing), then sha256."""
    if len(data) != manifest.length:
        raise ReleaseRejected(
            Reason.WRONG_LENGTH, f"artifact has {len(data)} bytes, manifest says {manifest.length}"
        )
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest.sha256:
        raise ReleaseRejected(
            Reason.WRONG_HASH, f"artifact sha256 {digest} is not the manifest's {manifest.sha256}"
        )


__all__ = [
    "RETRYABLE",
    "Installed",
    "Reason",
    "ReleaseRejected",
    "check_artifact",
    "check_chunk",
    "check_manifest",
]
