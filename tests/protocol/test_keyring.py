"""The release keys under a pinned root (TUF's root role): a list is taken only if a pinned
root key signed it and it is newer than the one held; its keys are then the release keys,
and a key it leaves out is revoked."""

from __future__ import annotations

import base64
import json
from datetime import UTC, datetime

import pytest
from link_testing import ROOT, key_list, make_release, signing_key, trusted

from dtccl.protocol.keyring import (
    KeyListRejected,
    ReleaseKey,
    SignedKeyList,
    check_key_list,
    key_list_bytes,
    parse_key_list,
    trusted_release_keys,
)
from dtccl.protocol.release import Installed, ReleaseRejected, check_manifest

NOW = datetime(2026, 12, 24, 12, 0, 0, tzinfo=UTC)
ROOTS = trusted(ROOT)


def _reason(signed, held: int = 0, roots=ROOTS) -> str:
    with pytest.raises(KeyListRejected) as info:
        check_key_list(signed, root_keys=roots, installed_version=held)
    assert str(info.value) == f"{info.value.reason}: {info.value.detail}"
    return info.value.reason


def test_a_root_signed_newer_list_gives_its_keys() -> None:
    signed = key_list(2, 1, 0, issued=NOW)
    kl = check_key_list(signed, root_keys=ROOTS, installed_version=1)
    assert kl.version == 2 and set(trusted_release_keys(kl)) == set(trusted(0, 1))
    assert list(kl.key_ids()) == sorted(kl.key_ids())  # sorted: same keys, same bytes
    assert key_list_bytes(kl) == key_list_bytes(key_list(2, 0, 1, issued=NOW).key_list)
    doc = json.loads(key_list_bytes(kl))
    assert doc["format"] == "dtccl.release-keys/1" and doc["issued"] == "2026-12-24T12:00:00Z"
    assert parse_key_list(signed.model_dump_json()) == signed  # the wire round trip


def test_refusals() -> None:
    assert _reason(key_list(1, 0, root=7)) == "unknown_root_key"  # a release key is no root
    assert _reason(key_list(1, 0, root=0), roots=trusted(ROOT, 1)) == "unknown_root_key"
    signed = key_list(3, 0)
    assert _reason(signed, held=3) == "key_list_not_newer"  # the same version again
    assert _reason(key_list(2, 0, 1), held=3) == "key_list_not_newer"  # a replayed older one
    forged = signed.model_copy(
        update={"key_list": key_list(3, 0, 1).key_list}  # another key slipped in
    )
    assert _reason(forged) == "bad_signature"
    junk = signed.model_copy(update={"signature": "not base64!"})
    assert _reason(junk) == "bad_signature"
    with pytest.raises(KeyListRejected) as info:
        parse_key_list(b'{"key_list": {}}')
    assert info.value.reason == "malformed"


def test_malformed_lists_do_not_parse() -> None:
    doc = json.loads(key_list(1, 0).model_dump_json())
    other = ReleaseKey.of(signing_key(1).public_key())
    bad = [
        {**doc, "key_list": {**doc["key_list"], "version": 0}},
        {**doc, "key_list": {**doc["key_list"], "keys": []}},  # an empty list
        {**doc, "key_list": {**doc["key_list"], "keys": doc["key_list"]["keys"] * 2}},
        {**doc, "key_list": {**doc["key_list"], "format": "dtccl.release-keys/2"}},
        # an id that is not its key's
        {**doc, "key_list": {**doc["key_list"], "keys": [
            {"key_id": other.key_id, "public_key": doc["key_list"]["keys"][0]["public_key"]}]}},
        {**doc, "key_list": {**doc["key_list"], "keys": [
            {"key_id": other.key_id, "public_key": base64.b64encode(b"x" * 31).decode()}]}},
    ]  # fmt: skip
    for d in bad:
        with pytest.raises(KeyListRejected) as info:
            parse_key_list(json.dumps(d))
        assert info.value.reason == "malformed"
    assert isinstance(parse_key_list(json.dumps(doc)), SignedKeyList)


def test_a_key_left_out_of_the_newest_list_is_revoked() -> None:
    """Release keys 0 and 1 are in list 1; list 2 revokes 0: a release signed by 0 is then
    refused ``unknown_key``, one signed by 1 still checks."""
    held = check_key_list(key_list(1, 0, 1), root_keys=ROOTS, installed_version=0)
    newest = check_key_list(key_list(2, 1), root_keys=ROOTS, installed_version=held.version)

    def check(key: int, kl):
        signed, _ = make_release("1.1", 11, key=key)
        return check_manifest(
            signed, trusted_keys=trusted_release_keys(kl), installed=Installed("base-policy"),
            vehicle_class="ebus-12m", now=datetime.now(UTC), max_bytes=64 << 20,
        )  # fmt: skip

    assert check(0, held).version == check(1, newest).version == "1.1"
    with pytest.raises(ReleaseRejected) as info:
        check(0, newest)
    assert info.value.reason == "unknown_key"


def _detail(fn, *args, **kw) -> str:
    with pytest.raises(KeyListRejected) as info:
        fn(*args, **kw)
    return info.value.detail


def test_each_refusal_names_what_it_refused() -> None:
    # A bus's log line must say what was wrong, not just the code (found by mutation testing).
    stranger = key_list(1, 0, root=7)
    detail = _detail(check_key_list, stranger, root_keys=ROOTS, installed_version=0)
    assert stranger.key_id in detail and "not a pinned root key" in detail
    forged = key_list(3, 0).model_copy(update={"signature": "not base64!"})
    detail = _detail(check_key_list, forged, root_keys=ROOTS, installed_version=0)
    assert "does not verify" in detail and forged.key_id in detail
    detail = _detail(check_key_list, key_list(2, 0), root_keys=ROOTS, installed_version=3)
    assert "version 2" in detail and "held 3" in detail
    assert _detail(parse_key_list, b"[1]") == (
        "not a signed key list: (root): Input should be an object"
    )
    doc = json.loads(key_list(1, 0).model_dump_json())
    doc["key_list"]["version"] = 0
    assert _detail(parse_key_list, json.dumps(doc)).startswith(
        "not a signed key list: key_list.version: "
    )


def test_a_public_key_must_be_strict_base64_of_32_bytes() -> None:
    good = ReleaseKey.of(signing_key(0).public_key())
    with pytest.raises(ValueError, match="public_key is not base64"):
        ReleaseKey(key_id=good.key_id, public_key=good.public_key[:8] + "!" + good.public_key[8:])
    with pytest.raises(ValueError, match="public_key has 31 bytes, an ed25519 key has 32"):
        ReleaseKey(key_id=good.key_id, public_key=base64.b64encode(b"x" * 31).decode())
