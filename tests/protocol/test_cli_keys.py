"""``dtccl keys rotate``: the next root-signed release-key list, and ``dtccl release verify
--root --keys`` checking a release against it; every misuse refused with exit 2 and one line
naming what is wrong."""

from __future__ import annotations

import pytest
from cli_setup import run_cli
from link_testing import BASE_POLICY

from dtccl.protocol.keyring import check_key_list, parse_key_list
from dtccl.protocol.manifest import key_id, load_public_key, load_trusted_keys


@pytest.fixture
def keys(tmp_path, capsys):
    folder = tmp_path / "keys"
    for name in ("root", "old", "new", "other-root"):
        assert run_cli(capsys, "keys", "generate", "--out", str(folder), "--name", name)[0] == 0
    return folder


def _kid(path) -> str:
    return key_id(load_public_key(path))


def test_rotate_round_trip_and_verify_against_the_list(tmp_path, keys, capsys) -> None:
    root, v1, v2 = str(keys / "root.key"), tmp_path / "v1.json", tmp_path / "v2.json"
    code, doc, _ = run_cli(
        capsys, "keys", "rotate", "--root", root, "--add", str(keys / "old.pub"),
        "--out", str(v1), "--json",
    )  # fmt: skip
    assert code == 0 and doc["version"] == 1 and doc["keys"] == [_kid(keys / "old.pub")]
    code, doc, _ = run_cli(
        capsys, "keys", "rotate", "--root", root, "--list", str(v1),
        "--add", str(keys / "new.pub"), "--revoke", _kid(keys / "old.pub"),
        "--out", str(v2), "--json",
    )  # fmt: skip
    assert code == 0 and (doc["version"], doc["keys"]) == (2, [_kid(keys / "new.pub")])
    assert doc["revoked"] == [_kid(keys / "old.pub")] and doc["root_key_id"] == _kid(
        keys / "root.pub"
    )
    # what a bus pinning the root takes from the file
    roots = load_trusted_keys([keys / "root.pub"])
    kl = check_key_list(parse_key_list(v2.read_bytes()), root_keys=roots, installed_version=1)
    assert kl.key_ids() == (_kid(keys / "new.pub"),)

    # a release by the new key is accepted under list 2, one by the revoked key is not
    verify = ("--vehicle-class", "ebus-12m", "--root", str(keys / "root.pub"), "--keys", str(v2))
    for name, code_, reason in (("new", 0, None), ("old", 1, "unknown_key")):
        rel = tmp_path / f"rel-{name}"
        assert run_cli(capsys, "release", "sign", str(BASE_POLICY), "--version", "1.1",
                    "--key", str(keys / f"{name}.key"), "--out", str(rel))[0] == 0  # fmt: skip
        manifest = str(rel / "base-policy-1.1.manifest.json")
        code, doc, _ = run_cli(capsys, "release", "verify", manifest, *verify, "--json")
        assert (code, doc.get("reason")) == (code_, reason), name
    # a list the given root did not sign cannot vouch for anything
    other = ("--root", str(keys / "other-root.pub"), "--keys", str(v2))
    code, _, err = run_cli(capsys, "release", "verify", manifest, "--vehicle-class", "c", *other)
    assert code == 2 and "unknown_root_key" in err


def test_rotate_refusals(tmp_path, keys, capsys) -> None:
    root, v1 = str(keys / "root.key"), tmp_path / "v1.json"
    old = _kid(keys / "old.pub")
    base = ("keys", "rotate", "--root", root, "--out", str(tmp_path / "next.json"))
    assert run_cli(capsys, *base[:-1], str(v1), "--add", str(keys / "old.pub"))[0] == 0
    cases = [
        # the current list was signed by another root: this root cannot continue it
        (("--root", str(keys / "other-root.key"), "--list", str(v1), "--add",
          str(keys / "new.pub")), "not by"),
        (("--list", str(v1), "--revoke", "0123456789abcdef"), "--revoke 0123456789abcdef: not in"),
        (("--list", str(v1), "--revoke", old), "would be empty"),
        ((), "would be empty"),
        (("--revoke", old), "--revoke needs --list"),
        (("--list", str(v1), "--add", str(keys / "old.pub")), "already in the list"),
        (("--add", str(keys / "root.pub")), "that is the root key"),
        (("--list", str(tmp_path / "missing.json"), "--add", str(keys / "new.pub")), "cannot read"),
        (("--add", str(keys / "root.key")), "not a PEM public key"),
    ]  # fmt: skip
    for extra, message in cases:
        argv = [*base, *extra]
        if "--root" in extra:  # the case's own root instead of the base's
            argv = ["keys", "rotate", *extra, "--out", str(tmp_path / "next.json")]
        code, _, err = run_cli(capsys, *argv)
        assert code == 2, extra
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "next.json").exists()
    v1.write_text(v1.read_text().replace('"version": 1', '"version": 7'))  # tampered
    code, _, err = run_cli(capsys, *base, "--list", str(v1), "--add", str(keys / "new.pub"))
    assert code == 2 and "bad_signature" not in err and "does not verify" in err


def test_verify_needs_one_source_of_release_keys(tmp_path, keys, capsys) -> None:
    rel = tmp_path / "rel"
    assert run_cli(capsys, "release", "sign", str(BASE_POLICY), "--version", "1.1",
                "--key", str(keys / "new.key"), "--out", str(rel))[0] == 0  # fmt: skip
    verify = ("release", "verify", str(rel / "base-policy-1.1.manifest.json"))
    for extra, message in (
        ((), "give --trusted"),
        (("--trusted", str(keys), "--keys", "v.json"), "give --trusted"),  # not both
        (("--keys", "v.json"), "--keys needs --root"),
        (("--root", str(keys / "root.pub"), "--keys", str(tmp_path / "no.json")), "cannot read"),
    ):
        code, _, err = run_cli(capsys, *verify, "--vehicle-class", "c", *extra)
        assert code == 2 and message in err and err.count("\n") == 1, (extra, err)
