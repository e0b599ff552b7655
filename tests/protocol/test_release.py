"""Signed releases: canonical manifests, ed25519 signatures, the OTA rules, the artifact."""

from __future__ import annotations

import io
import tarfile
from datetime import UTC, datetime, timedelta

import pytest
from link_testing import BASE_POLICY, MODEL, VEHICLE_CLASS, make_release, sha, signing_key, trusted
from pydantic import ValidationError

from dtccl.protocol.artifact import ArtifactError, pack_checkpoint, unpack_artifact
from dtccl.protocol.manifest import (
    KeyFileError,
    Manifest,
    SignedManifest,
    canonical_bytes,
    generate_keypair,
    load_private_key,
    load_trusted_keys,
    parse_version,
    sign_manifest,
)
from dtccl.protocol.release import (
    Installed,
    Reason,
    ReleaseRejected,
    check_artifact,
    check_manifest,
)

NOW = datetime.now(UTC)


def _check(signed: SignedManifest, installed: Installed | None = None, **kw):
    args = {
        "trusted_keys": trusted(0),
        "installed": installed or Installed(MODEL, "1.0", 10),
        "vehicle_class": VEHICLE_CLASS,
        "now": NOW,
        "max_bytes": 64 << 20,
    }
    return check_manifest(signed, **(args | kw))


def _reason(signed: SignedManifest, **kw) -> Reason:
    with pytest.raises(ReleaseRejected) as info:
        _check(signed, **kw)
    return info.value.reason


def test_versions_compare_as_numbers() -> None:
    assert parse_version("1.10") > parse_version("1.9") > parse_version("1")
    assert parse_version("1.2") == parse_version("1.2.0")
    for bad in ("", "v1", "1.", "1..2", "1.2.3.4.5", "-1"):
        with pytest.raises(ValueError, match="is not"):
            parse_version(bad)


def test_the_canonical_bytes_are_sorted_compact_and_stable() -> None:
    signed, _ = make_release("1.1", 11, created=datetime(2026, 12, 1, 8, 0, 0, 999, tzinfo=UTC))
    text = canonical_bytes(signed.manifest).decode()
    assert text.startswith('{"chunk_bytes":1048576,"chunks":["')
    assert '],"created":"2026-12-01T08:00:00Z","expires":"2026-12-02T08:00:00Z"' in text
    assert " " not in text
    again = Manifest.model_validate_json(signed.manifest.model_dump_json())
    assert canonical_bytes(again) == canonical_bytes(signed.manifest)


def test_a_good_release_is_accepted() -> None:
    signed, data = make_release("1.1", 11)
    m = _check(signed)
    check_artifact(data, m)  # no exception


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"key": 1}, Reason.UNKNOWN_KEY),
        ({"version": "0.9", "counter": 12}, Reason.VERSION_NOT_NEWER),  # replayed older
        ({"version": "1.0", "counter": 12}, Reason.VERSION_NOT_NEWER),  # equal
        ({"version": "1.0.0", "counter": 12}, Reason.VERSION_NOT_NEWER),  # equal, spelled long
        ({"counter": 10}, Reason.RELEASE_COUNTER_NOT_NEWER),
        ({"created": NOW - timedelta(days=3)}, Reason.EXPIRED),
        ({"vehicle_class": "tram-30m"}, Reason.WRONG_VEHICLE_CLASS),
        ({"model": "other-policy"}, Reason.WRONG_MODEL),
        ({"length": 1 << 30}, Reason.TOO_LARGE),
    ],
)
def test_each_attack_on_the_manifest_is_refused(change: dict, reason: Reason) -> None:
    change = dict(change)  # the parameter is shared by every run of this case: not popped
    version, counter = change.pop("version", "1.1"), change.pop("counter", 11)
    signed, _ = make_release(version, counter, **change)
    assert _reason(signed) == reason


def test_a_tampered_manifest_or_signature_is_refused() -> None:
    signed, _ = make_release("1.1", 11)
    forged = signed.model_copy(
        update={"manifest": signed.manifest.model_copy(update={"version": "9.0"})}
    )
    assert _reason(forged) == Reason.BAD_SIGNATURE
    assert _reason(signed.model_copy(update={"signature": "!!not base64"})) == Reason.BAD_SIGNATURE
    other = sign_manifest(signed.manifest, signing_key(1))  # right manifest, wrong key id...
    assert _reason(other.model_copy(update={"key_id": signed.key_id})) == Reason.BAD_SIGNATURE


def test_wrong_bytes_are_refused_length_first() -> None:
    signed, data = make_release("1.1", 11)
    m = _check(signed)
    with pytest.raises(ReleaseRejected) as info:
        check_artifact(data + b"x", m)
    assert info.value.reason == Reason.WRONG_LENGTH
    flipped = bytes([data[0] ^ 1]) + data[1:]
    with pytest.raises(ReleaseRejected) as info:
        check_artifact(flipped, m)
    assert info.value.reason == Reason.WRONG_HASH


def test_a_manifest_that_expires_before_it_is_created_is_invalid() -> None:
    with pytest.raises(ValidationError, match="expires"):
        make_release("1.1", 11, lifetime=timedelta(seconds=-1))


def test_keys_on_disk(tmp_path) -> None:
    private, _ = generate_keypair(tmp_path, "release")
    assert private.stat().st_mode & 0o777 == 0o600
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        generate_keypair(tmp_path, "release")
    signed = sign_manifest(make_release("1.1", 11)[0].manifest, load_private_key(private))
    keys = load_trusted_keys([tmp_path])  # a folder: its *.pub
    assert list(keys) == [signed.key_id]
    assert _check(signed, trusted_keys=keys).version == "1.1"
    (tmp_path / "junk.pub").write_text("not a key")
    with pytest.raises(KeyFileError, match=r"junk\.pub: not a PEM public key"):
        load_trusted_keys([tmp_path / "junk.pub"])
    with pytest.raises(KeyFileError, match="cannot read"):
        load_private_key(tmp_path / "missing.key")


def test_the_artifact_is_deterministic_and_unpacks_to_the_same_files(tmp_path) -> None:
    a, b = pack_checkpoint(BASE_POLICY), pack_checkpoint(BASE_POLICY)
    assert a == b and sha(a) == sha(b)
    out = unpack_artifact(a, tmp_path / "rel")
    names = sorted(p.name for p in BASE_POLICY.iterdir())
    assert sorted(p.name for p in out.iterdir()) == names
    for n in names:
        assert (out / n).read_bytes() == (BASE_POLICY / n).read_bytes()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _tar(name: str, data: bytes = b"x", kind: bytes = tarfile.REGTYPE) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo(name)
        info.size, info.type = (len(data) if kind == tarfile.REGTYPE else 0), kind
        tar.addfile(info, io.BytesIO(data) if kind == tarfile.REGTYPE else None)
    return buf.getvalue()


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"not a tar at all" * 40, "not a tar archive"),
        (_tar("../evil"), "not a plain file name"),
        (_tar("sub/model.safetensors"), "not a plain file name"),
        (_tar("link", kind=tarfile.SYMTYPE), "not a plain file name"),
        (_tar("config.json")[:700], "damaged|not a tar"),
    ],
)
def test_a_bad_artifact_is_refused_and_leaves_nothing(tmp_path, data: bytes, match: str) -> None:
    with pytest.raises(ArtifactError, match=match):
        unpack_artifact(data, tmp_path / "rel")
    assert list(tmp_path.iterdir()) == []
