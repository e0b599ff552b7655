"""Policies as the pipeline sees them: a registry model version <-> a checkpoint directory.

A version's artifact is its checkpoint packed by ``dtccl.protocol.artifact.pack_checkpoint``
(deterministic bytes) and stored under their sha256; ``materialize`` unpacks it once per
process host into ``<data_dir>/policies/<sha256>``. The base policy becomes version 1 and the
first ``champion`` (``ensure_champion``). A clip names the policy that drove it as the bus
reports it, ``<dir name>@<weights sha256[:12]>`` (``dtccl.fleet.fleet.policy_version``): the
directory name differs from bus to bus, so only the hash part identifies it.
"""

from __future__ import annotations

import logging
from pathlib import Path

from services.pipeline.config import PipelineSettings
from services.registry import CHAMPION, ModelVersionEntry, NotFoundError, Registry
from services.store.objects import FilesystemObjectStore

log = logging.getLogger(__name__)

BOOTSTRAP_ACTOR = "pipeline-bootstrap"


def checkpoint_hash(policy_dir: str | Path) -> str:
    from dtccl.planners.learned.checkpoint import checkpoint_sha256

    return checkpoint_sha256(policy_dir)


class PolicyResolver:
    """Checkpoint directories for registry versions and for clips' ``policy_version``."""

    def __init__(
        self, registry: Registry, store: FilesystemObjectStore, settings: PipelineSettings
    ) -> None:
        self.registry, self.store, self.settings = registry, store, settings
        self._base_hash: str | None = None

    @property
    def base_dir(self) -> Path:
        return self.settings.resolved_base_policy_dir()

    def base_hash(self) -> str:
        if self._base_hash is None:
            self._base_hash = checkpoint_hash(self.base_dir)
        return self._base_hash

    def materialize(self, version: ModelVersionEntry) -> Path:
        """The checkpoint directory of ``version`` (unpacked from the store on first use)."""
        from dtccl.protocol.artifact import unpack_artifact

        target = self.settings.policy_cache_dir() / version.artifact_sha256
        if target.is_dir():
            return target
        data = self.store.get_bytes(version.artifact_sha256)  # verified against its key
        try:
            return unpack_artifact(data, target)
        except (FileExistsError, OSError):
            if target.is_dir():  # another worker on this host unpacked it meanwhile
                return target
            raise

    def for_policy_version(self, policy_version: str) -> Path | None:
        """The checkpoint that a clip's ``policy_version`` names; None when it is unknown.

        ``<name>@<hex>``: a registered version whose weights hash starts with ``hex``, or the
        base policy; ``<model name>@<N>``: version N of the model; one of
        ``DTCCL_BASE_POLICY_VERSIONS``: the base policy."""
        if policy_version in self.settings.base_policy_versions:
            return self.base_dir
        _, _, tail = policy_version.rpartition("@")
        if len(tail) >= 8 and all(c in "0123456789abcdef" for c in tail):
            for v in self.registry.list_model_versions(
                model_name=self.settings.model_name, limit=500
            ).items:
                if str(v.config.get("checkpoint_sha256", "")).startswith(tail):
                    return self.materialize(v)
            if self.base_hash().startswith(tail):
                return self.base_dir
        head, _, number = policy_version.rpartition("@")
        if head == self.settings.model_name and number.isdigit():
            try:
                return self.materialize(self.registry.get_model_version(head, int(number)))
            except NotFoundError:
                return None
        return None


def ensure_champion(
    registry: Registry, store: FilesystemObjectStore, settings: PipelineSettings
) -> ModelVersionEntry:
    """The champion; registers the base policy as the first version and champion when the
    model has none (idempotent: an existing version with the same artifact is reused)."""
    name = settings.model_name
    try:
        return registry.get_alias(name, CHAMPION)
    except NotFoundError:
        pass
    from dtccl.protocol.artifact import pack_checkpoint

    base = settings.resolved_base_policy_dir()
    key = store.put_bytes(pack_checkpoint(base))
    same = [
        v
        for v in registry.list_model_versions(model_name=name, limit=500).items
        if v.artifact_sha256 == key
    ]
    version = same[-1] if same else None
    if version is None:
        version = registry.register_model_version(
            model_name=name,
            artifact_sha256=key,
            config={"source": "base", "checkpoint_sha256": checkpoint_hash(base)},
            metrics={},
            description=f"base policy ({base.name})",
        )
    registry.set_alias(
        name, CHAMPION, version.version, actor=BOOTSTRAP_ACTOR, reason="the base policy"
    )
    log.info("registered the base policy as %s v%d (champion)", name, version.version)
    return registry.get_alias(name, CHAMPION)


__all__ = ["BOOTSTRAP_ACTOR", "PolicyResolver", "checkpoint_hash", "ensure_champion"]
