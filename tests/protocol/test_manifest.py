"""The manifest's own parts: versions, times, the artifact digest, the canonical bytes a
signature covers, detached signatures and key files (mutation testing: docs/TESTING.md)."""

from __future__ import annotations

import hashlib
import itertools
import os
import time
from datetime import UTC, date, datetime, timedelta, timezone

import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from link_testing import make_release
from pydantic import BaseModel

from dtccl.protocol.manifest import (
    KeyFileError,
    SignatureError,
    canonical_json,
    digest_artifact,
    digest_file,
    generate_keypair,
    key_id,
    load_private_key,
    load_public_key,
    parse_version,
    sign_detached,
    utc_now,
    utc_seconds,
    verify_detached,
)


@pytest.mark.parametrize(
    ("version", "parts"),
    [
        ("0", (0,)),
        ("0.0", (0,)),
        ("1.0", (1,)),
        ("1.0.0", (1,)),
        ("1.2.0", (1, 2)),
        ("0.1", (0, 1)),
    ],
)
def test_trailing_zeros_go_but_one_part_stays(version: str, parts: tuple[int, ...]) -> None:
    assert parse_version(version) == parts


def test_a_time_is_made_utc_whole_seconds_and_a_naive_one_is_refused(monkeypatch) -> None:
    with pytest.raises(ValueError, match=r"^created must carry a time zone"):
        utc_seconds(datetime(2026, 1, 1, 12), "created")
    with pytest.raises(ValueError, match=r"^timestamps must carry a time zone \(UTC\)$"):
        utc_seconds(datetime(2026, 1, 1, 12))
    # The process's own zone must not leak in: set one far from UTC.
    monkeypatch.setenv("TZ", "Asia/Tokyo")
    time.tzset()
    try:
        t = utc_seconds(
            datetime(2026, 1, 1, 12, 0, 5, 999_999, tzinfo=timezone(timedelta(hours=2)))
        )
    finally:
        monkeypatch.undo()
        time.tzset()
    assert t == datetime(2026, 1, 1, 10, 0, 5, tzinfo=UTC) and t.utcoffset() == timedelta(0)


def test_a_piece_out_of_range_is_named() -> None:
    manifest = make_release("1.1", 11)[0].manifest
    n = len(manifest.chunks)
    with pytest.raises(IndexError, match=f"^chunk {n} of {n}$"):
        manifest.chunk_length(n)


DATA = bytes(range(256)) * 9 + b"tail"  # 2,308 bytes: two whole pieces of 1,000 and a short one


def _expected(data: bytes, chunk: int) -> tuple[str, int, tuple[str, ...]]:
    pieces = [data[i : i + chunk] for i in range(0, len(data), chunk)]
    return (
        hashlib.sha256(data).hexdigest(),
        len(data),
        tuple(hashlib.sha256(p).hexdigest() for p in pieces),
    )


@pytest.mark.parametrize("cuts", [(), (7,), (999, 1000, 1001), (1, 2, 3, 1500, 2307)])
def test_the_digest_is_the_same_however_the_bytes_arrive(cuts: tuple[int, ...]) -> None:
    edges = (0, *cuts, len(DATA))
    pieces = [DATA[a:b] for a, b in itertools.pairwise(edges)]
    d = digest_artifact(pieces, 1000)
    assert (d.sha256, d.length, d.chunks) == _expected(DATA, 1000) and d.chunk_bytes == 1000


def test_a_file_is_digested_as_its_bytes(tmp_path) -> None:
    path = tmp_path / "artifact.bin"
    path.write_bytes(DATA)
    d = digest_file(path, 1000)
    assert (d.sha256, d.length, d.chunks) == _expected(DATA, 1000)
    assert digest_file(path, 4096).chunks == (hashlib.sha256(DATA).hexdigest(),)


class _Statement(BaseModel):
    text: str
    day: date
    when: datetime


def test_the_canonical_bytes_are_json_ascii_with_the_times_by_hand() -> None:
    s = _Statement(text="Grüße", day=date(2026, 12, 25), when=datetime(2026, 12, 25, 8, tzinfo=UTC))
    assert canonical_json(s, ("when",)) == (
        b'{"day":"2026-12-25","text":"Gr\\u00fc\\u00dfe","when":"2026-12-25T08:00:00Z"}'
    )


def test_a_detached_signature_must_be_strict_base64() -> None:
    private = Ed25519PrivateKey.generate()
    kid, signature = sign_detached(b"message", private)
    trusted = {kid: private.public_key()}
    verify_detached(b"message", kid, signature, trusted)
    for bad in (signature[:8] + "!" + signature[8:], signature + "\n", " " + signature):
        with pytest.raises(
            SignatureError, match=f"^the signature does not verify with key {kid}$"
        ) as info:
            verify_detached(b"message", kid, bad, trusted)
        assert info.value.reason == "bad_signature"


def test_a_keypair_goes_into_a_new_nested_folder(tmp_path) -> None:
    private, public = generate_keypair(tmp_path / "a" / "b", "release")
    assert private.parent == tmp_path / "a" / "b" and public.exists()
    assert key_id(load_private_key(private).public_key()) == key_id(load_public_key(public))


def _ec_key_files(tmp_path):
    key = ec.generate_private_key(ec.SECP256R1())
    priv = tmp_path / "ec.key"
    priv.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    pub = tmp_path / "ec.pub"
    pub.write_bytes(
        key.public_key().public_bytes(
            serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
        )
    )
    return priv, pub


def test_each_key_file_refusal_names_the_file_and_why(tmp_path) -> None:
    missing = tmp_path / "missing.key"
    reason = os.strerror(2)  # ENOENT: the OS's sentence, not the exception's whole repr
    with pytest.raises(KeyFileError) as info:
        load_private_key(missing)
    assert str(info.value) == f"{missing}: cannot read private key: {reason}"
    with pytest.raises(KeyFileError) as info:
        load_public_key(tmp_path / "missing.pub")
    assert str(info.value) == f"{tmp_path / 'missing.pub'}: cannot read public key: {reason}"
    junk = tmp_path / "junk.key"
    junk.write_text("not a key")
    with pytest.raises(KeyFileError, match=r"junk\.key: not an unencrypted PEM private key: "):
        load_private_key(junk)
    priv, pub = _ec_key_files(tmp_path)
    with pytest.raises(
        KeyFileError, match=r"ec\.key: not an ed25519 key \(\w*(EllipticCurve|EC)PrivateKey\)$"
    ):
        load_private_key(priv)
    with pytest.raises(
        KeyFileError, match=r"ec\.pub: not an ed25519 key \(\w*(EllipticCurve|EC)PublicKey\)$"
    ):
        load_public_key(pub)


def test_now_is_utc_in_whole_seconds() -> None:
    before = datetime.now(UTC).replace(microsecond=0)
    now = utc_now()
    assert now.tzinfo is UTC and now.microsecond == 0
    assert before <= now <= datetime.now(UTC)
