"""``dtccl keys`` and ``dtccl release``: the signing side of releases (docs/PROTOCOL.md).

- ``dtccl keys generate --out DIR [--name NAME]``: an ed25519 key pair (a release key, or
  with ``--name root`` the offline root key whose public half the buses pin)
- ``dtccl keys rotate --root ROOT.key [--list CURRENT.json] --add NEW.pub --revoke KEY_ID
  --out NEW.json``: the next root-signed release-key list (``dtccl.protocol.keyring``)
- ``dtccl release sign MODEL_DIR --version V --key KEY [...]``: pack the checkpoint into
  ``OUT/<model>-<version>.tar`` and write the signed manifest
  ``OUT/<model>-<version>.manifest.json``
- ``dtccl release verify MANIFEST --vehicle-class C --artifact FILE --trusted PUB [...]``
  (or ``--root ROOT.pub --keys LIST.json``: the release keys a root-signed list names): what
  a bus of class C checks (the artifact's length before a byte of it is read);
  exit 0 if accepted, 1 with the reason if refused, 2 on a user error

A release counter must grow with every release of a vehicle class; by default it is the
signing time in Unix seconds (strictly increasing as long as no two releases are signed
within one second).
"""

from __future__ import annotations

import argparse
from datetime import timedelta
from pathlib import Path
from typing import Any

from dtccl_cli.common import UserError, emit

DEFAULT_VEHICLE_CLASS = "ebus-12m"


def cmd_keys_generate(args: argparse.Namespace) -> int:
    from dtccl.protocol.manifest import generate_keypair, key_id, load_public_key

    try:
        private, public = generate_keypair(args.out, args.name)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    kid = key_id(load_public_key(public))
    doc = {"private_key": str(private), "public_key": str(public), "key_id": kid}
    emit(args, doc, f"wrote {private} (keep secret) and {public}; key id {kid}")
    return 0


def cmd_keys_rotate(args: argparse.Namespace) -> int:
    """The next signed release-key list: ``--list``'s keys (it must be this root's), less
    ``--revoke``, plus ``--add``, as version + 1 (without ``--list``: version 1)."""
    from dtccl.atomic import atomic_file
    from dtccl.protocol.keyring import (
        KeyListRejected,
        parse_key_list,
        sign_key_list,
        verify_key_list,
    )
    from dtccl.protocol.manifest import (
        KeyFileError,
        key_id,
        load_private_key,
        load_public_key,
        utc_now,
    )

    try:
        root = load_private_key(args.root)
        added = [(path, load_public_key(path)) for path in args.add]
    except KeyFileError as exc:
        raise UserError(str(exc)) from None
    root_id = key_id(root.public_key())
    keys: dict[str, Any] = {}
    version = 1
    if args.list:
        try:
            signed = parse_key_list(Path(args.list).read_bytes())
            current = verify_key_list(signed, {root_id: root.public_key()})
        except OSError as exc:
            raise UserError(f"{args.list}: cannot read: {exc.strerror}") from None
        except KeyListRejected as exc:
            if exc.reason == "unknown_root_key":
                raise UserError(
                    f"{args.list}: signed by root key {signed.key_id}, not by {args.root} "
                    f"({root_id})"
                ) from None
            raise UserError(f"{args.list}: {exc.detail}") from None
        keys = {k.key_id: k.public() for k in current.keys}
        version = current.version + 1
    elif args.revoke:
        raise UserError("--revoke needs --list (the list to revoke from)")
    for kid in args.revoke:
        if kid not in keys:
            raise UserError(f"--revoke {kid}: not in list {version - 1} (it has {', '.join(keys)})")
        del keys[kid]
    for path, public in added:
        kid = key_id(public)
        if kid == root_id:
            raise UserError(f"--add {path}: that is the root key; a release key must differ")
        if kid in keys:
            raise UserError(f"--add {path}: key {kid} is already in the list")
        keys[kid] = public
    if not keys:
        raise UserError("the new list would be empty: every release would be refused (--add a key)")
    new = sign_key_list(keys.values(), root, version=version, now=utc_now())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out, "w", encoding="utf-8") as f:
        f.write(new.model_dump_json(indent=2) + "\n")
    ids = list(new.key_list.key_ids())
    doc = {
        "out": str(out),
        "version": version,
        "keys": ids,
        "added": [key_id(p) for _, p in added],
        "revoked": list(args.revoke),
        "root_key_id": root_id,
    }
    emit(args, doc, f"wrote {out}: release-key list {version}, keys {', '.join(ids)}")
    return 0


def _verify_trusted(args: argparse.Namespace) -> dict[str, Any]:
    """``release verify``'s release keys: ``--trusted``, or those of the ``--keys`` list
    once a ``--root`` key is found to have signed it."""
    from dtccl.protocol.keyring import (
        KeyListRejected,
        parse_key_list,
        trusted_release_keys,
        verify_key_list,
    )
    from dtccl.protocol.manifest import KeyFileError, load_trusted_keys

    if bool(args.trusted) == bool(args.keys):
        raise UserError("give --trusted PUB, or --keys LIST.json with --root ROOT.pub")
    if args.keys and not args.root:
        raise UserError("--keys needs --root (the root public key that signed the list)")
    try:
        if args.trusted:
            trusted = load_trusted_keys(args.trusted)
            if not trusted:
                raise UserError("no public key found in --trusted")
            return trusted
        root = load_trusted_keys(args.root)
        signed = parse_key_list(Path(args.keys).read_bytes())
        return trusted_release_keys(verify_key_list(signed, root))
    except KeyFileError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"{args.keys}: cannot read: {exc.strerror}") from None
    except KeyListRejected as exc:
        raise UserError(f"{args.keys}: refused: {exc}") from None


def cmd_release_sign(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from dtccl.protocol.artifact import ArtifactError, pack_checkpoint
    from dtccl.protocol.manifest import (
        KeyFileError,
        Manifest,
        digest_artifact,
        load_private_key,
        sign_manifest,
        utc_now,
    )
    from dtccl.protocol.release import check_artifact

    model_dir = Path(args.model)
    name = args.name or model_dir.name
    try:
        key = load_private_key(args.key)
        artifact = pack_checkpoint(model_dir)
    except (KeyFileError, ArtifactError) as exc:
        raise UserError(str(exc)) from None
    if args.expires_days <= 0:
        raise UserError(f"--expires-days must be > 0, got {args.expires_days}")
    created = utc_now()
    try:
        manifest = Manifest(
            model=name,
            version=args.version,
            **digest_artifact([artifact]).fields(),
            created=created,
            expires=created + timedelta(days=args.expires_days),
            release_counter=args.counter or int(created.timestamp()),
            vehicle_class=args.vehicle_class,
        )
    except ValidationError as exc:
        first = exc.errors()[0]
        raise UserError(f"manifest {'.'.join(map(str, first['loc']))}: {first['msg']}") from None
    check_artifact(artifact, manifest)
    signed = sign_manifest(manifest, key)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    artifact_path = out / f"{name}-{args.version}.tar"
    manifest_path = out / f"{name}-{args.version}.manifest.json"
    artifact_path.write_bytes(artifact)
    manifest_path.write_text(signed.model_dump_json(indent=2) + "\n")
    doc = {
        "artifact": str(artifact_path),
        "manifest": str(manifest_path),
        **signed.manifest.model_dump(mode="json"),
        "key_id": signed.key_id,
    }
    emit(
        args,
        doc,
        f"wrote {artifact_path} ({len(artifact)} B) and {manifest_path}: {name} {args.version}, "
        f"release {manifest.release_counter}, key {signed.key_id}",
    )
    return 0


def cmd_release_verify(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from dtccl.protocol.manifest import SignedManifest, utc_now
    from dtccl.protocol.release import (
        Installed,
        Reason,
        ReleaseRejected,
        check_artifact,
        check_manifest,
    )

    try:
        signed = SignedManifest.model_validate_json(Path(args.manifest).read_bytes())
    except ValidationError as exc:
        problem = exc.errors()[0]["msg"]
        raise UserError(f"{args.manifest}: not a signed manifest: {problem}") from None
    trusted = _verify_trusted(args)
    m = signed.manifest
    installed = Installed(m.model, args.installed_version, args.installed_counter)
    doc: dict[str, Any] = {"manifest": args.manifest, "model": m.model, "version": m.version}
    try:
        check_manifest(
            signed,
            trusted_keys=trusted,
            installed=installed,
            vehicle_class=args.vehicle_class,  # the bus's, never the manifest's own
            now=utc_now(),
            max_bytes=args.max_bytes,
        )
        if args.artifact:
            size = Path(args.artifact).stat().st_size
            if size != m.length:  # before a byte is read: a huge file costs nothing
                raise ReleaseRejected(
                    Reason.WRONG_LENGTH,
                    f"artifact file has {size} bytes, manifest says {m.length} (not read)",
                )
            check_artifact(Path(args.artifact).read_bytes(), m)
    except ReleaseRejected as exc:
        doc.update(accepted=False, reason=exc.reason.value, detail=exc.detail)
        emit(args, doc, f"refused: {exc}")
        return 1
    doc.update(accepted=True, artifact_checked=bool(args.artifact), key_id=signed.key_id)
    emit(args, doc, f"accepted: {m.model} {m.version} (release {m.release_counter})")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``keys generate | rotate`` and ``release sign | verify``."""
    p = sub.add_parser("keys", help="release signing keys")
    ks = p.add_subparsers(dest="keys_cmd", required=True)
    g = ks.add_parser("generate", help="write an ed25519 key pair NAME.key / NAME.pub")
    g.add_argument("--out", default="keys", help="folder (default: keys)")
    g.add_argument("--name", default="release", help="file name stem (default: release)")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_keys_generate)
    r = ks.add_parser("rotate", help="write the next root-signed release-key list")
    r.add_argument("--root", required=True, help="the root private key (dtccl keys generate)")
    r.add_argument("--list", default=None, help="the current list (omit: start at version 1)")
    r.add_argument("--add", action="append", default=[], help="a release .pub to add")
    r.add_argument("--revoke", action="append", default=[], help="a KEY_ID to remove")
    r.add_argument("--out", required=True, help="the new list's file")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_keys_rotate)

    p = sub.add_parser("release", help="sign and verify model releases")
    rs = p.add_subparsers(dest="release_cmd", required=True)
    s = rs.add_parser("sign", help="pack a checkpoint directory and sign its manifest")
    s.add_argument("model", help="checkpoint directory (model.safetensors + config.json)")
    s.add_argument("--version", required=True, help="N[.N[.N]]: must grow with each release")
    s.add_argument("--key", required=True, help="private key file (dtccl keys generate)")
    s.add_argument("--name", default=None, help="model name (default: the directory's name)")
    s.add_argument("--counter", type=int, default=None, help="release counter (default: now, s)")
    s.add_argument("--vehicle-class", default=DEFAULT_VEHICLE_CLASS)
    s.add_argument("--expires-days", type=float, default=30.0)
    s.add_argument("--out", default="releases", help="folder for the .tar and manifest")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_release_sign)
    v = rs.add_parser("verify", help="check a release as a bus would")
    v.add_argument("manifest", help="MODEL-VERSION.manifest.json")
    v.add_argument("--artifact", default=None, help="the .tar: also check length and sha256")
    v.add_argument("--trusted", nargs="+", default=None, help="public key files or folders")
    v.add_argument("--root", nargs="+", default=None, help="root .pub files or folders")
    v.add_argument("--keys", default=None, help="a release-key list signed by --root")
    v.add_argument("--vehicle-class", required=True, help="the bus's vehicle class (required)")
    v.add_argument("--installed-version", default="0")
    v.add_argument("--installed-counter", type=int, default=0)
    v.add_argument("--max-bytes", type=int, default=256 << 20)
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=cmd_release_verify)
