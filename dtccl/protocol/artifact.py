"""A checkpoint directory packed into one deterministic tar file, and unpacked safely.

The artifact of a release is the checkpoint directory (``model.safetensors``, ``config.json``
and whatever else lies flat in it) as an uncompressed ustar archive: members sorted by name,
mtime 0, owner 0/0, mode 0644, no directories. The same directory gives the same bytes, so
its sha256 is the release's identity. (No compression: safetensors weights barely shrink, and
a plain tar is trivially streamable.)

Unpacking accepts only regular files with plain names (no ``/``, no ``..``, no links or
devices), at most ``MAX_MEMBERS`` of them, into a fresh directory that appears by rename.
"""

from __future__ import annotations

import io
import os
import shutil
import tarfile
import tempfile
from pathlib import Path

from dtccl.errors import DtcclError

MAX_MEMBERS = 32


class ArtifactError(DtcclError, ValueError):
    """A directory that cannot be packed or bytes that are not a valid artifact."""


def pack_checkpoint(directory: str | os.PathLike[str]) -> bytes:
    root = Path(directory)
    if not root.is_dir():
        raise ArtifactError(f"{root}: not a directory")
    files = sorted(p for p in root.iterdir() if not p.name.startswith("."))
    if not files:
        raise ArtifactError(f"{root}: empty directory")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for p in files:
            if p.is_symlink() or not p.is_file():
                raise ArtifactError(f"{p}: only regular files can be packed (flat directory)")
            data = p.read_bytes()
            info = tarfile.TarInfo(p.name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def unpack_artifact(data: bytes, target: str | os.PathLike[str]) -> Path:
    """Unpack ``data`` into the new directory ``target`` (must not exist); returns it."""
    target = Path(target)
    if target.exists():
        raise FileExistsError(f"{target}: exists")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        try:
            tar = tarfile.open(fileobj=io.BytesIO(data), mode="r:")  # noqa: SIM115 (with below)
        except tarfile.TarError as exc:
            raise ArtifactError(f"artifact is not a tar archive: {exc}") from None
        with tar:
            _extract(tar, tmp)
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def _extract(tar: tarfile.TarFile, folder: Path) -> None:
    try:
        members = tar.getmembers()
        if not members or len(members) > MAX_MEMBERS:
            raise ArtifactError(f"artifact has {len(members)} members (1..{MAX_MEMBERS})")
        for m in members:
            if not m.isfile() or "/" in m.name or "\\" in m.name or m.name in ("", ".", ".."):
                raise ArtifactError(f"artifact member {m.name!r} is not a plain file name")
            src = tar.extractfile(m)
            assert src is not None  # a regular file always has a reader
            (folder / m.name).write_bytes(src.read())
    except (tarfile.TarError, EOFError) as exc:
        raise ArtifactError(f"artifact is a damaged tar archive: {exc}") from None


__all__ = ["ArtifactError", "pack_checkpoint", "unpack_artifact"]
