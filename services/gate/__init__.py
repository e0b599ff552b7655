"""The gate (docs/GATE.md, docs/DASHBOARD.md).

- ``rules``: the promotion rule (``decide``); ``harness``: closed-loop evaluation and ``gate``
- ``publish``: ``ReleasePublisher`` (pack, sign, announce, serve a promoted version: the
  pipeline's publish hook) and ``ZenohReleasePublisher`` for worker processes
- ``service`` / ``page`` / ``app``: the dashboard web app (``python -m services.gate``)
"""
