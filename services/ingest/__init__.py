"""Clip intake from the fleet (docs/INGEST.md).

- ``intake.intake_clip``: validate -> dedupe -> store -> registry row -> enqueue, shared by
  the REST service and the Zenoh bridge
- ``app.create_app``: the FastAPI service (``POST /clips``, ``GET /clips``, health, OpenAPI)
- ``bridge.ClipBridge``: the Zenoh bridge (clips in over ``dtccl/fleet/*/clips/*``, acks
  back), ``python -m services.ingest.bridge``
- ``fleet.FleetMonitor``: buses online (liveliness), their statuses, km / takeovers per version
- ``bench``: ``dtccl bench ingest``
- ``config.IngestSettings``: ``DTCCL_*`` settings
"""
