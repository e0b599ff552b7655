"""schemathesis on the gate app (dashboard, fleet, the registry's routes) over the fixture
registry: no 5xx, every answer conforms to the document (``schemathesis_setup``)."""

from __future__ import annotations

import pytest
from schemathesis_setup import check_app

from services.gate.app import create_app
from services.gate.config import GateAppSettings

pytestmark = pytest.mark.timeout(300)


def test_no_server_errors_and_answers_conform(world, tmp_path):
    app = create_app(GateAppSettings(data_dir=tmp_path), registry=world.registry,
                     monitor=world.monitor)  # fmt: skip
    seen = check_app(app, 15)
    assert {"GET /fleet", "GET /models", "GET /promotions"} <= set(seen), seen
