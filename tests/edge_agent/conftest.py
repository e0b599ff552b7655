"""Edge-agent fixtures: the link-test helpers (tests/protocol/link_testing.py); the
router is the root conftest's."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "protocol"))


@pytest.fixture(scope="session")
def recorded(tmp_path_factory):
    """A recorded log of bus-001: 12 valid clip files."""
    from link_testing import write_clips

    folder = tmp_path_factory.mktemp("log")
    write_clips(folder, "bus-001", 12)
    return folder
