"""The publish hook the gate calls after a promotion.

``Publisher.publish(version, artifact_path)`` is called at least once per promoted version
(again when a gate task is redelivered after promoting), so an implementation must be
idempotent per version. Two here:

- ``NullPublisher``: logs only (no release key configured);
- ``SignedReleasePublisher``: signs a ``dtccl.protocol.manifest.Manifest`` for the artifact
  with the ed25519 release key (``DTCCL_RELEASE_KEY``) and writes
  ``<release_dir>/<model>/<version>/{artifact.tar,manifest.json}``, what a Zenoh
  ``dtccl.protocol.publisher.ModelPublisher`` serves and announces to the fleet. Announcing
  over Zenoh itself is not wired here (it needs a live session; see docs/PIPELINE.md).
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from datetime import timedelta
from pathlib import Path
from typing import Protocol

from services.pipeline.config import PipelineSettings
from services.registry import ModelVersionEntry

log = logging.getLogger(__name__)

MANIFEST_FILE = "manifest.json"
ARTIFACT_FILE = "artifact.tar"


class Publisher(Protocol):
    # What it returns is the publisher's own (an announcement, a path, nothing); unused here.
    def publish(self, version: ModelVersionEntry, artifact_path: Path) -> object: ...


class NullPublisher:
    def publish(self, version: ModelVersionEntry, artifact_path: Path) -> None:
        log.info(
            "promoted %s v%d (%s); no release key, nothing signed",
            version.model_name,
            version.version,
            artifact_path,
        )


class SignedReleasePublisher:
    """Signed releases in ``release_dir`` (atomic per version: a folder appears by rename)."""

    def __init__(
        self, key_path: Path, release_dir: Path, *, vehicle_class: str, lifetime_days: int
    ) -> None:
        from dtccl.protocol.manifest import load_private_key

        self.key = load_private_key(key_path)
        self.release_dir = Path(release_dir)
        self.vehicle_class, self.lifetime = vehicle_class, timedelta(days=lifetime_days)

    def target(self, version: ModelVersionEntry) -> Path:
        return self.release_dir / version.model_name / str(version.version)

    def publish(self, version: ModelVersionEntry, artifact_path: Path) -> None:
        from dtccl.protocol.manifest import Manifest, digest_file, sign_manifest, utc_now

        target = self.target(version)
        if (target / MANIFEST_FILE).is_file():
            return  # published before (a redelivered gate task)
        digest = digest_file(artifact_path)  # read in pieces: never whole in memory
        if digest.sha256 != version.artifact_sha256:
            raise ValueError(
                f"{artifact_path}: sha256 {digest.sha256} is not the registered "
                f"{version.artifact_sha256} of {version.model_name} v{version.version}"
            )
        now = utc_now()
        manifest = Manifest(
            model=version.model_name,
            version=str(version.version),
            **digest.fields(),
            created=now,
            expires=now + self.lifetime,
            release_counter=version.version,
            vehicle_class=self.vehicle_class,
        )
        signed = sign_manifest(manifest, self.key)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        try:
            shutil.copyfile(artifact_path, tmp / ARTIFACT_FILE)
            (tmp / MANIFEST_FILE).write_text(signed.model_dump_json())
            os.rename(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            if not (target / MANIFEST_FILE).is_file():
                raise
        log.info("signed release %s v%d -> %s", version.model_name, version.version, target)


def publisher_from_settings(settings: PipelineSettings) -> Publisher:
    if settings.release_key is None:
        return NullPublisher()
    if settings.release_announce:
        # Signs, keeps the release on disk, announces and serves it; opens its Zenoh session
        # at the first promotion, in the worker process (sessions do not survive fork).
        from services.gate.publish import ReleaseSettings, ZenohReleasePublisher

        return ZenohReleasePublisher(ReleaseSettings())
    return SignedReleasePublisher(
        settings.release_key,
        settings.resolved_release_dir(),
        vehicle_class=settings.vehicle_class,
        lifetime_days=settings.release_lifetime_days,
    )


__all__ = ["NullPublisher", "Publisher", "SignedReleasePublisher", "publisher_from_settings"]
