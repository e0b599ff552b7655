"""Fleet fixtures: the quiet safety driver and one shared fleet drive on the corridor."""

from __future__ import annotations

from dataclasses import replace

import pytest
from fleet_setup import drive


@pytest.fixture(scope="session")
def quiet_driver():
    """The safety driver without discretionary takeovers (triggers only)."""
    from dtccl.fleet.safety_driver import SafetyDriverConfig

    return replace(SafetyDriverConfig(), discretionary_per_km=0.0)


@pytest.fixture(scope="session")
def fleet_run(tmp_path_factory, quiet_driver):
    out = tmp_path_factory.mktemp("fleet")
    return out, drive(out, safety=quiet_driver)
