"""The "Augment" step: replay filtering and disengagement-triggered augmentation (pure functions;
the Celery tasks come with the platform)."""
