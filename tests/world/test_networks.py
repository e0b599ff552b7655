"""Network registry and the on-disk map cache."""

from __future__ import annotations

import pickle
import time

import numpy as np
import pytest

from dtccl.world.catalogue import networks
from dtccl.world.catalogue.networks import (
    OSM_ATTRIBUTION,
    UnknownNetworkError,
    list_networks,
    load_base_network,
    load_network,
)
from dtccl.world.catalogue.routes import guardrail_overlays
from dtccl.world.map import cache as map_cache
from dtccl.world.map import sumo_import
from dtccl.world.map.types import RoadMap


@pytest.fixture
def tmp_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(map_cache.CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_registry():
    assert list_networks() == ["adlershof", "braunschweig", "ingolstadt", "corridor"]
    with pytest.raises(UnknownNetworkError, match="adlershof, braunschweig") as err:
        load_network("atlantis")
    assert isinstance(err.value, ValueError) and "'atlantis'" in str(err.value)


def test_attribution_and_overlays(networks):
    for name in ("adlershof", "braunschweig", "ingolstadt"):
        assert networks[name].attribution == OSM_ATTRIBUTION
    assert networks["corridor"].attribution == ""
    guard = {e.id for e in networks["adlershof"].road_edges if e.kind == "guardrail"}
    assert guard == {g.id for g in guardrail_overlays("adlershof")} and guard
    assert {s.id for s in networks["braunschweig"].bus_stops} == {"bs-south-arm"}  # annotation
    assert "ad-wagner-regeny" in {s.id for s in networks["adlershof"].bus_stops}  # annotation
    assert load_network("adlershof") is networks["adlershof"]  # memoised


def test_cache_round_trip_and_corrupt_rebuild(tmp_cache, monkeypatch):
    t0 = time.perf_counter()
    first = load_base_network("ingolstadt")
    t1 = time.perf_counter()
    (entry,) = (tmp_cache / "maps").glob("ingolstadt-*.pkl")
    assert not list((tmp_cache / "maps").glob(".*.tmp"))  # the temp file was renamed

    def no_import(*args, **kwargs):
        raise AssertionError("the cached map should have been used")

    monkeypatch.setattr(sumo_import, "import_sumo_network", no_import)
    second = load_base_network("ingolstadt")
    t2 = time.perf_counter()
    print(f"ingolstadt: import {t1 - t0:.3f} s, cached load {t2 - t1:.3f} s")
    assert second is not first and list(second.lanes) == list(first.lanes)
    for lid in first.lanes:
        np.testing.assert_array_equal(second.lanes[lid].centerline, first.lanes[lid].centerline)
    assert second.lights == first.lights and len(second.road_edges) == len(first.road_edges)

    monkeypatch.undo()
    monkeypatch.setenv(map_cache.CACHE_ENV, str(tmp_cache))
    entry.write_bytes(b"\x80\x05 not a pickle at all")
    rebuilt = load_base_network("ingolstadt")
    assert list(rebuilt.lanes) == list(first.lanes)
    with open(entry, "rb") as f:
        assert isinstance(pickle.load(f), RoadMap)  # the corrupt entry was overwritten


def test_cache_key_follows_the_importer_version(tmp_cache, monkeypatch):
    key = networks.network_key("braunschweig")
    monkeypatch.setattr(sumo_import, "IMPORTER_VERSION", sumo_import.IMPORTER_VERSION + 100)
    assert networks.network_key("braunschweig") != key


def test_unwritable_cache_still_returns_the_map(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(map_cache.CACHE_ENV, str(blocker / "cache"))
    assert load_base_network("braunschweig").lanes


def test_cached_entry_of_wrong_type_is_rebuilt(tmp_cache):
    path = map_cache.cache_path("maps", "x", "k")
    map_cache.store_entry(path, {"not": "a map"})
    built = map_cache.cached("maps", "x", "k", lambda: 42, int)
    assert built == 42 and map_cache.load_entry(path, int) == 42


def test_adlershof_loads_from_cache_fast(networks):
    t0 = time.perf_counter()
    m = load_base_network("adlershof")
    print(f"adlershof cached load {time.perf_counter() - t0:.3f} s, {len(m.lanes)} lanes")
    assert len(m.lanes) == len(load_base_network("adlershof").lanes)


def test_storing_an_entry_prunes_stale_keys(tmp_cache):
    stale = map_cache.cache_path("maps", "net", "0" * 24)
    other = map_cache.cache_path("maps", "net-b", "1" * 24)
    for p in (stale, other):
        map_cache.store_entry(p, 1)
    assert map_cache.cached("maps", "net", "2" * 24, lambda: 2, int) == 2
    assert not stale.exists() and other.exists()
    assert map_cache.cache_path("maps", "net", "2" * 24).exists()
