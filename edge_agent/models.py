"""The bus's model store: installed releases, the current and the previous one, on disk.

``<dir>/releases/<model>-<version>/`` holds each unpacked release (a checkpoint directory);
``<dir>/state.json`` names the current release and the previous one (for rollback) and the
release counters refused after a failed smoke check, written atomically (temp file + rename),
so a power cut leaves either the old or the new state. With no state the bus runs its base
policy (version ``"0"``, release counter 0). ``<dir>/release-keys.json`` is the newest
root-signed release-key list the bus took (``dtccl.protocol.keyring``), written the same way,
so a restart keeps the rotated keys and still refuses an older list.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dtccl.atomic import atomic_file
from dtccl.protocol.artifact import unpack_artifact
from dtccl.protocol.keyring import SignedKeyList, parse_key_list
from dtccl.protocol.manifest import Manifest
from dtccl.protocol.release import Installed


@dataclass(frozen=True)
class InstalledModel:
    release: Installed
    path: str


@dataclass(frozen=True)
class StoreState:
    current: InstalledModel
    previous: InstalledModel | None = None
    failed_counters: tuple[int, ...] = field(default=())


def _model(doc: dict | None) -> InstalledModel | None:
    if doc is None:
        return None
    return InstalledModel(Installed(**doc["release"]), doc["path"])


class ModelStore:
    def __init__(self, root: str | os.PathLike[str], model: str, base_policy: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.model = model
        self.base = InstalledModel(Installed(model), str(base_policy))
        self.state = self._load()

    @property
    def _state_path(self) -> Path:
        return self.root / "state.json"

    def _load(self) -> StoreState:
        if not self._state_path.is_file():
            return StoreState(self.base)
        doc = json.loads(self._state_path.read_text())
        return StoreState(
            _model(doc["current"]) or self.base,  # none recorded: the shipped base policy
            _model(doc.get("previous")),
            tuple(doc.get("failed", ())),
        )

    def _save(self, state: StoreState) -> None:
        doc = {
            "current": asdict(state.current),
            "previous": None if state.previous is None else asdict(state.previous),
            "failed": list(state.failed_counters),
        }
        with atomic_file(self._state_path, "w", permissions=None) as f:  # 0600, private
            json.dump(doc, f, indent=1)
        self.state = state

    @property
    def _keys_path(self) -> Path:
        return self.root / "release-keys.json"

    def load_release_keys(self) -> SignedKeyList | None:
        """The key list kept by ``save_release_keys``, unchecked (the caller verifies it);
        ``None`` if there is none; ``KeyListRejected("malformed")`` if it is damaged."""
        if not self._keys_path.is_file():
            return None
        return parse_key_list(self._keys_path.read_bytes())

    def save_release_keys(self, signed: SignedKeyList) -> None:
        with atomic_file(self._keys_path, "w", encoding="utf-8") as f:
            f.write(signed.model_dump_json())

    def unpack(self, manifest: Manifest, artifact: bytes) -> Path:
        """Unpack a verified artifact into ``releases/`` (a leftover of a crash is replaced)."""
        target = self.root / "releases" / f"{manifest.model}-{manifest.version}"
        if target.exists():
            shutil.rmtree(target)
        return unpack_artifact(artifact, target)

    def commit(self, manifest: Manifest, path: Path) -> None:
        """The new release is current, the old one previous (the one before is deleted)."""
        new = InstalledModel(
            Installed(manifest.model, manifest.version, manifest.release_counter), str(path)
        )
        older, current = self.state.previous, self.state.current
        self._save(StoreState(new, current, self.state.failed_counters))
        if older is not None and older.path not in (new.path, current.path):
            self._discard(older)  # two back: no longer needed for a rollback

    def rollback(self) -> InstalledModel:
        """Back to the previous release; the refused one's counter is remembered."""
        bad, previous = self.state.current, self.state.previous
        if previous is None:
            raise RuntimeError("no previous model to roll back to")
        failed = (*self.state.failed_counters, bad.release.release_counter)
        self._save(StoreState(previous, None, failed))
        self._discard(bad)
        return previous

    def discard_unpacked(self, path: Path) -> None:
        """Delete an unpacked release that will never be installed (staged, then refused):
        only under ``releases/``, never the current or previous one."""
        kept = {self.state.current.path} | (
            {self.state.previous.path} if self.state.previous is not None else set()
        )
        if str(path) not in kept:
            self._discard_path(Path(path))

    def _discard(self, model: InstalledModel) -> None:
        self._discard_path(Path(model.path))

    def _discard_path(self, p: Path) -> None:
        if p.is_relative_to(self.root / "releases"):  # never the shipped base policy
            shutil.rmtree(p, ignore_errors=True)


__all__ = ["InstalledModel", "ModelStore", "StoreState"]
