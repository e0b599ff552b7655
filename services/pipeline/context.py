"""What every stage works with: the registry, the object store, the settings, the policy
resolver and the publish hook. One per worker process, built lazily in the process that runs
the tasks (after a prefork fork, not before: engines and sessions do not survive ``fork``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.gate.eval_cache import EvaluationCache
from services.pipeline.config import PipelineSettings
from services.pipeline.policies import PolicyResolver
from services.pipeline.publish import Publisher, publisher_from_settings
from services.registry import Registry
from services.store.objects import FilesystemObjectStore


@dataclass
class Context:
    settings: PipelineSettings
    registry: Registry
    store: FilesystemObjectStore
    publisher: Publisher
    resolver: PolicyResolver = field(init=False)
    # The gate's split evaluations in this process (None: settings.gate_cache_entries == 0)
    evaluations: EvaluationCache | None = field(init=False)

    def __post_init__(self) -> None:
        self.resolver = PolicyResolver(self.registry, self.store, self.settings)
        n = self.settings.gate_cache_entries
        self.evaluations = EvaluationCache(n) if n else None

    @classmethod
    def from_settings(
        cls, settings: PipelineSettings, *, publisher: Publisher | None = None
    ) -> Context:
        url = settings.resolved_database_url()
        if url.startswith("sqlite:///") and settings.database_url is None:
            settings.data_dir.mkdir(parents=True, exist_ok=True)
        if settings.migrate_on_start:
            from services.registry import upgrade_database

            upgrade_database(url)
        if settings.torch_threads:
            import torch

            torch.set_num_threads(settings.torch_threads)
        return cls(
            settings=settings,
            registry=Registry(url),
            store=FilesystemObjectStore(settings.resolved_store_dir()),
            publisher=publisher or publisher_from_settings(settings),
        )


__all__ = ["Context"]
