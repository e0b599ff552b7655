"""The distributed continual-learning pipeline (Celery), docs/PIPELINE.md.

Queues and tasks: ``replay`` (replay_filter(clip_id)), ``augment`` (augment(clip_id)),
``train`` (train(request_id)), ``gate`` (gate(version)); the same domain functions as the
offline loop (``services.trainer.round.run_update``), one stage per task.

- ``config.PipelineSettings``: typed settings (``DTCCL_*``)
- ``celery_app.create_celery``: the app (broker, results, queues, acks_late, retries)
- ``stages``: the stage functions (idempotent by id, bad input -> recorded outcome)
- ``tasks``: thin Celery tasks over the stages; ``worker``: the app for ``celery -A``
- ``enqueue.CeleryEnqueue``: the ingest hook; ``publish``: the promotion hook
- ``policies``: registry versions <-> checkpoint dirs, the base policy as first champion
- ``queries``: read-only registry questions; ``dashboard``: the read-only gate app
"""
