"""Fleet-protocol fixtures: a started in-process router per test (real Zenoh on 127.0.0.1)."""

from __future__ import annotations

import pytest


@pytest.fixture
def router():
    from dtccl.protocol.router import InProcessRouter

    with InProcessRouter() as r:
        yield r
