"""The demo's held-out set, kept across runs in the user's cache dir.

The held-out set is a pure function of the base policy's weights, its spec (passes, seed,
kind, routes, replay runs) and the code that drives, mines and replays the passes; building
it is most of the demo's preparation (minutes on a busy machine). ``heldout_key`` digests
exactly those inputs — the weights' sha256, the spec, and the bytes of every Python source
under ``dtccl/`` and ``services/{augment,trainer}/`` (any code change is a new key, never a
stale set) — and ``cached_heldout`` reuses ``$DTCCL_CACHE_DIR/demo-heldout/<key>/`` (default
``~/.cache/dtccl``) or builds it there once. An entry is built in a temp folder beside it and
renamed into place when complete, so a crashed or concurrent build never leaves a half entry.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
CODE_DIRS = ("dtccl", "services/augment", "services/trainer")
SPEC_FIELDS = ("passes", "seed", "kind", "routes", "replay_runs")


def code_digest(root: Path = REPO, dirs: tuple[str, ...] = CODE_DIRS) -> str:
    """sha256 over the relative paths and bytes of the ``.py`` files under ``dirs``."""
    h = hashlib.sha256()
    for d in dirs:
        for path in sorted((root / d).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0")
            h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def heldout_key(policy_sha256: str, spec: dict[str, Any], code: str) -> str:
    """The cache key of a held-out set (hex sha256 of its inputs)."""
    doc = {"policy": policy_sha256, "spec": {k: spec[k] for k in SPEC_FIELDS}, "code": code}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def cached_heldout(
    key: str,
    target: Path,
    build: Callable[[Path], dict[str, Any]],
    cache_root: Path | None = None,
) -> dict[str, Any]:
    """The held-out set's document, its clip files copied into ``target``: from the cache
    entry ``key`` if complete, else ``build(folder)`` (writes the clips into ``folder`` and
    returns the document listing them under ``files``) into a new entry. The document says
    ``cached: true`` when it was reused."""
    from dtccl.world.map.cache import cache_dir

    root = (cache_root or cache_dir()) / "demo-heldout"
    entry = root / key
    cached = (entry / "doc.json").is_file()
    if not cached:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key[:16]}-", dir=root))
        try:
            (tmp / "clips").mkdir()
            doc = build(tmp / "clips")
            (tmp / "doc.json").write_text(json.dumps(doc, indent=2))
            # Another run may have put the same entry in place first: keep theirs.
            with contextlib.suppress(OSError):
                os.rename(tmp, entry)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    doc = json.loads((entry / "doc.json").read_text())
    target.mkdir(parents=True, exist_ok=True)
    for name in doc["files"]:
        shutil.copyfile(entry / "clips" / name, target / name)
    return {**doc, "cached": cached, "key": key}


__all__ = ["cached_heldout", "code_digest", "heldout_key"]
