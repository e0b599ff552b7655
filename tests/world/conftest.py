"""Fixtures for the road-network and route tests: maps loaded once per session.

The real networks come from the installed eclipse-sumo wheel through the regular map cache
(``$DTCCL_CACHE_DIR`` or ``~/.cache/dtccl``; entries are keyed by content hashes, so a stale
entry is never hit): the first run imports Berlin-Adlershof (a few seconds), later runs
unpickle it. Tests of the cache itself use their own temporary cache folder.
"""

from __future__ import annotations

import pytest

from dtccl.world.map.types import RoadMap

REAL_NETWORKS = ("adlershof", "braunschweig", "ingolstadt")


@pytest.fixture(scope="session")
def networks() -> dict[str, RoadMap]:
    """Every registered network, with the route catalogue's overlays."""
    from dtccl.world.catalogue.networks import list_networks, load_network

    return {name: load_network(name) for name in list_networks()}


@pytest.fixture(scope="session")
def base_networks() -> dict[str, RoadMap]:
    """The real networks as imported (no overlays)."""
    from dtccl.world.catalogue.networks import load_base_network

    return {name: load_base_network(name) for name in REAL_NETWORKS}
