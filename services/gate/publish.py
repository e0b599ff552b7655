"""Publishing a promoted version to the fleet: pack, sign, keep, announce, serve.

``ReleasePublisher.publish(version, artifact_path)`` is the pipeline's publish hook
(``services.pipeline.publish.Publisher``): for a promoted ``ModelVersionEntry`` it takes the
artifact (a packed checkpoint file, as the pipeline stores it, or a checkpoint directory,
packed here with ``dtccl.protocol.artifact.pack_checkpoint``), checks that its sha256 is the
version's ``artifact_sha256``, signs a ``Manifest`` with the release key and hands both to a
``dtccl.protocol.publisher.ModelPublisher``, which serves the artifact on its queryable and
announces it. The bus checks everything again (signature, version, length, hash).

- Idempotent per version: the gate calls the hook again when its task is redelivered; a
  version published before is announced again with the same signed manifest (a bus that
  judged it already ignores it) and never re-signed.
- Kept on disk as ``<release_dir>/<model>/<version>/{artifact.tar,manifest.json}`` (the
  pipeline's ``SignedReleasePublisher`` layout), so a restarted gate serves the latest
  release again (``restore``) to buses that ask for it on start.
- The release counter is the registry's version number: it only grows, as buses require.
- No key, no publisher: ``DTCCL_RELEASE_KEY`` has no default (``ReleaseSettings``).
- ``DTCCL_RELEASE_KEYS`` (optional): the root-signed release-key list
  (``dtccl keys rotate``) attached to every announcement and ``latest`` reply, how buses
  that pin the root learn of a rotated or revoked release key. It must list the release
  key (checked at start): buses that hold it would refuse every release otherwise.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import threading
from datetime import timedelta
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, PositiveInt, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from dtccl.errors import DtcclError
from dtccl.protocol.keyring import KeyListRejected, SignedKeyList, parse_key_list
from dtccl.protocol.keys import check_id
from dtccl.protocol.link import Link
from dtccl.protocol.manifest import (
    Manifest,
    SignedManifest,
    digest_artifact,
    key_id,
    load_private_key,
    parse_version,
    sign_manifest,
    utc_now,
)
from dtccl.protocol.messages import ModelAnnouncement
from dtccl.protocol.publisher import ModelPublisher
from dtccl.protocol.settings_util import split_csv
from dtccl.protocol.timestamp import DEFAULT_LIFETIME as DEFAULT_TIMESTAMP_LIFETIME
from dtccl.protocol.timestamp import SignedTimestamp, sign_timestamp
from services.registry.records import ModelVersionEntry

log = logging.getLogger(__name__)

MANIFEST_FILE = "manifest.json"
ARTIFACT_FILE = "artifact.tar"

CommaList = Annotated[list[str], NoDecode]


class ReleaseSettings(BaseSettings):
    """``DTCCL_RELEASE_KEY`` (PEM ed25519 private key; required to publish, no default),
    ``DTCCL_RELEASE_DIR`` (default ``<DTCCL_DATA_DIR>/releases``), ``DTCCL_VEHICLE_CLASS``,
    ``DTCCL_RELEASE_LIFETIME_DAYS``, ``DTCCL_TIMESTAMP_LIFETIME_S`` (the signed "latest"
    statement's lifetime, default 600) and ``DTCCL_RELEASE_MODEL`` (the model name the buses
    run, when it differs from the registry's model name; empty: the registry's),
    ``DTCCL_RELEASE_KEYS`` (optional: the root-signed release-key list every announcement
    carries, ``dtccl keys rotate``; it must list the release key), and
    ``DTCCL_ZENOH_CONNECT`` for ``ZenohReleasePublisher`` (comma-separated routers)."""

    model_config = SettingsConfigDict(env_prefix="DTCCL_", extra="ignore")

    data_dir: Path = Path(".dtccl")
    release_key: Path | None = None
    release_keys: Path | None = None  # the signed release-key list (dtccl keys rotate)
    release_dir: Path | None = None
    vehicle_class: str = Field(default="ebus-12m", pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
    release_lifetime_days: PositiveInt = 90
    # The signed "latest" statement's lifetime: a bus that hears no fresh one for this long
    # reports its update channel stale (frozen); a few of its 60 s queries plus clock skew.
    timestamp_lifetime_s: float = Field(default=600.0, ge=60.0)
    release_model: str = ""
    zenoh_connect: CommaList = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    # The folder of this party's TLS identity (dtccl fleet enroll): <name>.pem, <name>.key,
    # ca.pem; required with tls/ endpoints (docs/SECURITY.md)
    zenoh_tls_dir: Path | None = None
    zenoh_connect_timeout_s: float = Field(default=10.0, gt=0)

    @field_validator("zenoh_connect", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_csv(v)  # comma-separated in the environment

    def resolved_release_dir(self) -> Path:
        return self.release_dir or self.data_dir / "releases"


def require_key(settings: ReleaseSettings) -> Path:
    """The release key's path; ``ValueError`` if none is configured (there is no default)."""
    if settings.release_key is None:
        raise ValueError(
            "DTCCL_RELEASE_KEY is not set: publishing needs the release signing key "
            "(dtccl keys generate writes one)"
        )
    return settings.release_key


class PublishError(DtcclError, RuntimeError):
    """The artifact is not the version's (sha256 differs) or cannot be read."""


def load_key_list(settings: ReleaseSettings, private_key: Any) -> SignedKeyList | None:
    """The configured release-key list (``None`` if none is); ``ValueError`` naming the
    file if it cannot be read or parsed, or does not list the release key."""
    path = settings.release_keys
    if path is None:
        return None
    try:
        signed = parse_key_list(Path(path).read_bytes())
    except OSError as exc:
        raise ValueError(f"DTCCL_RELEASE_KEYS {path}: cannot read: {exc.strerror}") from None
    except KeyListRejected as exc:
        raise ValueError(f"DTCCL_RELEASE_KEYS {path}: {exc.detail}") from None
    mine = key_id(private_key.public_key())
    if mine not in signed.key_list.key_ids():
        raise ValueError(
            f"DTCCL_RELEASE_KEYS {path}: list {signed.key_list.version} does not list the "
            f"release key {mine} (buses holding it would refuse every release)"
        )
    return signed


def read_artifact(artifact_path: str | os.PathLike[str]) -> bytes:
    """The artifact bytes: a packed file as is, a checkpoint directory packed."""
    from dtccl.protocol.artifact import ArtifactError, pack_checkpoint

    path = Path(artifact_path)
    try:
        return pack_checkpoint(path) if path.is_dir() else path.read_bytes()
    except (OSError, ArtifactError) as exc:
        raise PublishError(f"cannot read the artifact {path}: {exc}") from None


def _write_release(target: Path, signed: SignedManifest, data: bytes) -> None:
    """``target`` appears whole, by rename (a crash leaves a hidden temp folder only)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        (tmp / ARTIFACT_FILE).write_bytes(data)
        (tmp / MANIFEST_FILE).write_text(signed.model_dump_json())
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if not (target / MANIFEST_FILE).is_file():  # lost a race to an equal copy: fine
            raise


class ReleasePublisher:
    """Signs and publishes promoted versions on ``link`` for one vehicle class."""

    def __init__(
        self,
        link: Link,
        private_key: Any,
        release_dir: str | os.PathLike[str],
        *,
        vehicle_class: str,
        lifetime: timedelta = timedelta(days=90),
        model: str = "",
        timestamp_lifetime: timedelta = DEFAULT_TIMESTAMP_LIFETIME,
        key_list: SignedKeyList | None = None,
    ) -> None:
        """``key_list``: the root-signed release-key list every announcement carries."""
        self.key, self.release_dir = private_key, Path(release_dir)
        self.vehicle_class = check_id(vehicle_class, "vehicle class")
        self.lifetime, self.model = lifetime, model
        self.timestamp_lifetime = timestamp_lifetime
        self.models = ModelPublisher(
            link, self.vehicle_class, timestamper=self._timestamp, key_list=key_list
        )
        self.published: list[ModelAnnouncement] = []
        self._lock = threading.Lock()

    @classmethod
    def from_settings(cls, settings: ReleaseSettings, link: Link) -> ReleasePublisher:
        key = load_private_key(require_key(settings))
        publisher = cls(
            link,
            key,
            settings.resolved_release_dir(),
            vehicle_class=settings.vehicle_class,
            lifetime=timedelta(days=settings.release_lifetime_days),
            model=settings.release_model,
            timestamp_lifetime=timedelta(seconds=settings.timestamp_lifetime_s),
            key_list=load_key_list(settings, key),
        )
        publisher.restore()
        return publisher

    def _timestamp(self, manifest: Manifest) -> SignedTimestamp:
        """A fresh signed "latest" statement for ``manifest`` (each announcement and reply)."""
        return sign_timestamp(manifest, self.key, now=utc_now(), lifetime=self.timestamp_lifetime)

    def target(self, model: str, version: int | str) -> Path:
        return self.release_dir / model / str(version)

    def publish(self, version: ModelVersionEntry, artifact_path: Path) -> ModelAnnouncement:
        """Publish the promoted ``version`` (the pipeline's hook; idempotent per version)."""
        model = self.model or version.model_name
        target = self.target(model, version.version)
        with self._lock:
            if (target / MANIFEST_FILE).is_file():
                signed, data = self._load(target)
            else:
                data = read_artifact(artifact_path)
                digest = digest_artifact([data])
                if digest.sha256 != version.artifact_sha256:
                    raise PublishError(
                        f"{version.model_name} v{version.version}: artifact sha256 "
                        f"{digest.sha256} is not the registered {version.artifact_sha256}"
                    )
                now = utc_now()
                manifest = Manifest(
                    model=model,
                    version=str(version.version),
                    **digest.fields(),
                    created=now,
                    expires=now + self.lifetime,
                    release_counter=version.version,
                    vehicle_class=self.vehicle_class,
                )
                signed = sign_manifest(manifest, self.key)
                _write_release(target, signed, data)
            latest = self.models.latest
            if latest and latest.release.manifest.release_counter > version.version:
                # an older version again (a gate task redelivered after a newer promotion):
                # serve its artifact, but "latest" and the fleet keep the newer one
                announcement = self.models.publish(signed, data, announce=False)
                self.models.latest = latest
            else:
                announcement = self.models.publish(signed, data)
            self.published.append(announcement)
        log.info("published %s %s (release %d)", model, version.version, version.version)
        return announcement

    @staticmethod
    def _load(target: Path) -> tuple[SignedManifest, bytes]:
        signed = SignedManifest.model_validate_json((target / MANIFEST_FILE).read_text())
        return signed, (target / ARTIFACT_FILE).read_bytes()

    def restore(self) -> ModelAnnouncement | None:
        """Serve the newest release on disk again (not announced: buses ask ``latest`` on
        start and every minute). Returns it, or ``None`` if there is none."""
        found: list[tuple[tuple[int, ...], Path]] = []
        for manifest in self.release_dir.glob(f"*/*/{MANIFEST_FILE}"):
            with contextlib.suppress(ValueError):
                found.append((parse_version(manifest.parent.name), manifest.parent))
        for _, target in sorted(found, reverse=True):
            try:
                signed, data = self._load(target)
            except (OSError, ValueError) as exc:
                log.warning("release %s unreadable, skipped: %s", target, exc)
                continue
            if signed.manifest.vehicle_class != self.vehicle_class:
                continue
            return self.models.publish(signed, data, announce=False)
        return None

    def close(self) -> None:
        self.models.close()


class ZenohReleasePublisher:
    """The publish hook for a worker process: opens its own Zenoh client session on the first
    ``publish`` (a session does not survive ``fork()``, so a Celery prefork parent must not
    open it) and keeps it, with the queryables serving the artifacts, until ``close()``.
    The key is loaded at construction, so a missing or bad key fails at start, not at the
    first promotion."""

    def __init__(self, settings: ReleaseSettings | None = None) -> None:
        self.settings = settings or ReleaseSettings()
        key = load_private_key(require_key(self.settings))
        load_key_list(self.settings, key)  # both fail now, not at the first promotion
        self._inner: ReleasePublisher | None = None
        self._link: Any = None
        self._lock = threading.Lock()

    def _publisher(self) -> ReleasePublisher:
        from dtccl.protocol.identity import link_identity
        from dtccl.protocol.link import ZenohLink

        with self._lock:
            if self._inner is None:
                s = self.settings
                tls = link_identity(s.zenoh_connect, s.zenoh_tls_dir, "gate")
                link = ZenohLink.connect(s.zenoh_connect, tls=tls)
                if not link.wait_connected(self.settings.zenoh_connect_timeout_s):
                    link.close()
                    raise PublishError(
                        f"no Zenoh router at {', '.join(self.settings.zenoh_connect)}"
                    )
                self._link, self._inner = link, ReleasePublisher.from_settings(self.settings, link)
            return self._inner

    def publish(self, version: ModelVersionEntry, artifact_path: Path) -> ModelAnnouncement:
        return self._publisher().publish(version, artifact_path)

    def close(self) -> None:
        with self._lock:
            inner, link, self._inner, self._link = self._inner, self._link, None, None
        if inner is not None:
            inner.close()
        if link is not None:
            link.close()


__all__ = [
    "ARTIFACT_FILE",
    "MANIFEST_FILE",
    "PublishError",
    "ReleasePublisher",
    "ReleaseSettings",
    "ZenohReleasePublisher",
    "load_key_list",
    "read_artifact",
]
