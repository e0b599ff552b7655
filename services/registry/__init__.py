"""The registry: buses, clips and their verdicts, augmented sets, training runs, model
versions with lineage, aliases and the append-only promotion log (docs/REGISTRY.md).

- ``models``: SQLAlchemy tables; ``migrations/``: the Alembic history that builds them
- ``migrate.upgrade_database(url)``: run the migrations (the only way the schema is made)
- ``repository.Registry``: one method per operation, one transaction each, frozen records
  out; composed of ``buses``, ``clips`` (and verdicts), ``lineage`` (augmented sets,
  training runs, model versions) and ``aliases`` (and the promotion log)
- ``api.registry_router``: read-only REST routes (models, promotions, fleet)
- ``config.RegistrySettings``: ``DTCCL_DATABASE_URL`` (default: SQLite under ``DTCCL_DATA_DIR``)
"""

from __future__ import annotations

from services.registry.config import RegistrySettings
from services.registry.errors import AuthError, ConflictError, NotFoundError, RegistryError
from services.registry.migrate import upgrade_database
from services.registry.records import (
    AddClipResult,
    AliasEntry,
    AugmentedSetEntry,
    BusEntry,
    ClipEntry,
    ModelVersionEntry,
    NewClip,
    Page,
    PromotionEntry,
    TrainingRunEntry,
    VerdictEntry,
)
from services.registry.repository import CANDIDATE, CHAMPION, PENDING, Registry

__all__ = [
    "CANDIDATE",
    "CHAMPION",
    "PENDING",
    "AddClipResult",
    "AliasEntry",
    "AugmentedSetEntry",
    "AuthError",
    "BusEntry",
    "ClipEntry",
    "ConflictError",
    "ModelVersionEntry",
    "NewClip",
    "NotFoundError",
    "Page",
    "PromotionEntry",
    "Registry",
    "RegistryError",
    "RegistrySettings",
    "TrainingRunEntry",
    "VerdictEntry",
    "upgrade_database",
]
