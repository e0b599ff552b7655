"""``celery -A services.pipeline.worker worker -Q replay,augment``: the app from the
environment (``DTCCL_*``). GPU trainers: ``-Q train --pool=solo`` (CUDA does not survive a
forked pool)."""

from __future__ import annotations

from services.pipeline.celery_app import create_celery
from services.pipeline.config import PipelineSettings

settings = PipelineSettings()
app = create_celery(settings)

__all__ = ["app", "settings"]
