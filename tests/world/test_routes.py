"""The route catalogue, the route reference and the route renderer."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from dtccl.vehicle import BUS, footprint_corners
from dtccl.world.catalogue import references as route_references
from dtccl.world.catalogue import routes as catalogue_routes
from dtccl.world.catalogue.references import route_reference
from dtccl.world.catalogue.routes import UnknownRouteError, get_route, list_routes
from dtccl.world.catalogue.survey import SPECS, survey
from dtccl.world.map import cache as map_cache
from dtccl.world.render import render_route
from dtccl.world.routes.geometry import RouteError, check_route, route_bus_stops, route_length
from dtccl.world.routes.reference import (
    BUS_MIN_RADIUS,
    CLEARANCE_CAP,
    MIN_LANE_WIDTH,
    PLACE_AFTER,
    PLACE_BEFORE,
    BusFeasibilityError,
    build_route_reference,
    check_bus_feasible,
    path_radius,
    route_min_radius,
)
from dtccl.world.routes.types import HOTSPOT_KINDS, SLOW_LEAD_GUARDRAIL

ROUTE_NAMES = [r.name for r in list_routes()]
REAL = [r for r in list_routes() if r.network != "corridor"]


@pytest.fixture(scope="module")
def references(networks):
    return {name: route_reference(name) for name in ROUTE_NAMES}


def test_catalogue():
    assert len(REAL) >= 3 and "corridor-main" in ROUTE_NAMES
    assert {r.network for r in REAL} >= {"adlershof", "braunschweig"}
    assert len(set(ROUTE_NAMES)) == len(ROUTE_NAMES)
    with pytest.raises(UnknownRouteError, match="corridor-main") as err:
        get_route("line-99")
    assert isinstance(err.value, ValueError) and "'line-99'" in str(err.value)


@pytest.mark.parametrize("name", ROUTE_NAMES)
def test_route_is_connected_and_serves_its_stops(networks, name):
    route = get_route(name)
    m = networks[route.network]
    check_route(m, route.lane_ids)
    for a, b in itertools.pairwise(route.lane_ids):
        assert b in m.lanes[a].successors
        assert m.lanes[a].is_connector != m.lanes[b].is_connector
    assert all(m.lanes[lid].allows_bus for lid in route.lane_ids)
    assert route.stop_ids and route.stop_ids == tuple(
        s.id for s, _, _ in route_bus_stops(m, route.lane_ids)
    )
    if route.network == "adlershof":
        assert route_length(m, route) >= 1000.0


def test_real_routes_are_long_enough_and_hold_every_kind(networks):
    total = sum(route_length(networks[r.network], r) for r in REAL)
    assert total >= 2000.0
    assert {p.kind for r in REAL for p in r.places} == set(HOTSPOT_KINDS)
    assert {p.kind for p in get_route("corridor-main").places} == set(HOTSPOT_KINDS)


@pytest.mark.parametrize("name", ROUTE_NAMES)
def test_reference_is_consistent(networks, references, name):
    route, ref = get_route(name), references[name]
    m = networks[route.network]
    ref.validate()
    assert ref.route == name and ref.lane_ids == route.lane_ids
    assert ref.length == pytest.approx(route_length(m, route), abs=1e-6)
    assert np.allclose(np.diff(ref.s), ref.step, atol=0.05)
    assert np.all((ref.left_clearance > 0) & (ref.left_clearance <= CLEARANCE_CAP))
    assert np.all((ref.right_clearance > 0) & (ref.right_clearance <= CLEARANCE_CAP))
    assert np.all(np.abs(ref.yaw) <= np.pi)
    assert np.all(np.diff(ref.lane_index) >= 0) and ref.lane_index[-1] == len(route.lane_ids) - 1
    chord = np.linalg.norm(np.diff(ref.xy, axis=0), axis=1)  # smoothed: <= step at corners
    assert np.all((chord > 0.5 * ref.step) & (chord <= ref.step + 1e-6))
    assert m.in_drivable_area(ref.xy, tolerance=1e-6).all()
    for s, light in zip(ref.stop_s, ref.stop_light_lane, strict=True):
        assert 0 < s < ref.length
        if light:
            assert m.lanes[light].is_connector and m.lanes[light].traffic_light is not None
            assert light in route.lane_ids
    for arr in (ref.crosswalk_s, ref.bus_stop_s):
        assert np.all(arr[:, 0] <= arr[:, 1]) and np.all((arr >= 0) & (arr <= ref.length))
    assert len(ref.bus_stop_s) == len(route.stop_ids)


@pytest.mark.parametrize("name", ROUTE_NAMES)
def test_places_fit_the_route(references, name):
    route, ref = get_route(name), references[name]
    assert route.places
    assert len({p.name for p in route.places}) == len(route.places)
    for p in route.places:
        assert PLACE_BEFORE <= p.s <= ref.length - PLACE_AFTER, p
        if p.kind == SLOW_LEAD_GUARDRAIL:  # the declared guardrail is the right-hand limit
            window = (ref.s >= p.s + 1.0) & (ref.s <= p.s + 100.0)
            assert ref.guardrail_right[window].all(), p
        if p.kind == "red_light":
            assert np.min(np.abs(ref.stop_s - p.s)) < 0.01  # s is frozen to 1 cm
            k = int(np.argmin(np.abs(ref.stop_s - p.s)))
            assert ref.stop_light_lane[k] == p.lane_ids[0]
        if p.kind == "dense_crossing":
            assert np.min(np.abs(ref.crosswalk_s[:, 0] - p.s)) < 0.01  # s is frozen to 1 cm
        if p.kind == "bus_stop_departure":
            assert np.min(np.abs(ref.bus_stop_s[:, 0] - p.s)) < 0.01  # s is frozen to 1 cm
        if p.kind in ("cut_in", "unprotected_left"):
            assert p.lane_ids


def test_guardrail_only_where_declared(references):
    for r in list_routes():
        ref = references[r.name]
        has = any(p.kind == SLOW_LEAD_GUARDRAIL for p in r.places)
        assert bool(ref.guardrail_right.any()) == has, r.name


@pytest.mark.parametrize("name", ["corridor-main", "braunschweig-east-south"])
def test_frozen_catalogue_matches_a_fresh_survey(networks, name):
    from dataclasses import replace

    from dtccl.world.catalogue.networks import load_base_network
    from dtccl.world.catalogue.survey import ANNOTATED_STOPS

    spec = next(s for s in SPECS if s.name == name)
    base = load_base_network(spec.network)
    base = replace(base, bus_stops=(*base.bus_stops, *ANNOTATED_STOPS.get(spec.network, ())))
    entry = survey(base, spec)
    route = get_route(name)
    assert tuple(entry["lane_ids"]) == route.lane_ids
    assert [(p["kind"], p["s"]) for p in entry["places"]] == [(p.kind, p.s) for p in route.places]


@pytest.mark.parametrize("name", ROUTE_NAMES)
def test_bus_sweeps_inside_the_drivable_area(networks, references, name):
    """The acceptance test of bus feasibility: the 12 m bus with its rear axle on the reference
    every 1 m, heading along it, has every footprint corner within 0.3 m of the drivable area
    (the first and last 15 m, where it overhangs the network's fringe, left out)."""
    route, ref = get_route(name), references[name]
    m = networks[route.network]
    s = np.arange(15.0, ref.length - 15.0, 1.0)
    yaw = np.interp(s, ref.s, np.unwrap(ref.yaw))
    states = np.stack(
        [np.interp(s, ref.s, ref.xy[:, 0]), np.interp(s, ref.s, ref.xy[:, 1]), yaw], 1
    )
    outside = m.distance_outside_drivable(footprint_corners(states, BUS)).max(axis=1)
    k = int(np.argmax(outside))
    assert outside[k] <= 0.3, f"{name}: {outside[k]:.2f} m outside at s={s[k]:.0f} m"


@pytest.mark.parametrize("name", ROUTE_NAMES)
def test_route_bends_wide_enough_on_wide_lanes(networks, references, name):
    route, ref = get_route(name), references[name]
    m = networks[route.network]
    assert route_min_radius(ref) >= BUS_MIN_RADIUS >= 10.0
    assert min(m.lanes[lid].width for lid in route.lane_ids) >= MIN_LANE_WIDTH
    assert pytest.approx(BUS.width + 2 * 0.3) == MIN_LANE_WIDTH
    f = check_bus_feasible(m, route, ref=ref)
    entry = next(
        r
        for r in json.loads(catalogue_routes.ROUTES_FILE.read_text())["routes"]
        if r["name"] == name
    )
    assert entry["min_radius_m"] == pytest.approx(f.min_radius, abs=0.051)
    assert entry["max_sweep_excursion_m"] == pytest.approx(f.max_excursion, abs=0.006)


def test_path_radius():
    for r in (5.0, 12.0, 40.0):
        t = np.arange(0.0, np.pi, 0.5 / r)
        xy = r * np.stack([np.cos(t), np.sin(t)], 1)
        radius = path_radius(xy, t + np.pi / 2)
        assert np.allclose(radius, r, rtol=0.01)
    x = np.arange(0.0, 50.0, 0.5)
    line = np.stack([x, 0.1 * x], 1)
    assert np.isinf(path_radius(line, np.full(len(x), np.arctan(0.1)))).all()
    # a 20 degree kink drawn as one vertex reads as the bend it is over the 3.5 m window
    yaw = np.where(x < 25.0, 0.0, np.radians(20.0))
    kinked = np.stack([x, np.where(x < 25.0, 0.0, (x - 25.0) * np.tan(np.radians(20.0)))], 1)
    assert path_radius(kinked, yaw).min() == pytest.approx(3.5 / np.radians(20.0), rel=0.02)


def test_infeasible_routes_are_rejected(networks, monkeypatch):
    ad = networks["adlershof"]
    # Rudower Chaussee, then SUMO's right-turn connector at HU (radius ~4.7 m)
    tight = ("670062907#4_1", ":671564363_0_0", "-143308493#3_1")
    with pytest.raises(BusFeasibilityError, match=r"bends at radius [3-5]\.\d m < 10\.0 m"):
        check_bus_feasible(ad, tight)
    bs = networks["braunschweig"]
    narrow = ("7_2",)  # the bus-only lane of the south arm, 3.0 m wide
    with pytest.raises(BusFeasibilityError, match=r"lane '7_2' is 3\.00 m < 3\.15 m wide"):
        check_bus_feasible(bs, narrow)
    assert isinstance(BusFeasibilityError("x"), RouteError)
    # the corridor's J1 with square corners: turning left, the front overhang sweeps the kerb
    from dtccl.world.map import procedural

    monkeypatch.setattr(procedural, "J1_KERB_RADIUS", 0.0)
    with pytest.raises(BusFeasibilityError, match="swept footprint leaves the drivable area"):
        check_bus_feasible(procedural.procedural_corridor(0), get_route("corridor-main"))


def test_broken_route_is_rejected(networks):
    m = networks["corridor"]
    with pytest.raises(RouteError, match="does not follow"):
        check_route(m, ("W2E_0", "N1N_0"))
    with pytest.raises(RouteError, match="no lane"):
        build_route_reference(m, ("W2E_0", "nope"))


def test_reference_cache(tmp_path, monkeypatch, networks):
    monkeypatch.setenv(map_cache.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(route_references, "_REFERENCES", {})
    ref = route_reference("corridor-main", step=1.0)
    (entry,) = (tmp_path / "refs").glob("corridor-corridor-main-*.pkl")
    monkeypatch.setattr(route_references, "_REFERENCES", {})
    monkeypatch.setattr(route_references, "build_route_reference", None)  # must come from the cache
    again = route_reference("corridor-main", step=1.0)
    np.testing.assert_array_equal(again.xy, ref.xy)
    assert again.stop_light_lane == ref.stop_light_lane and entry.stat().st_size > 0


def test_render_route(tmp_path, networks):
    route = get_route("corridor-main")
    out = render_route(networks["corridor"], route, tmp_path / "r" / "corridor.png")
    assert out.exists() and out.stat().st_size > 10_000
    m = networks["braunschweig"]
    out = render_route(m, get_route("braunschweig-east-south"), tmp_path / "bs.png", title="t")
    assert out.stat().st_size > 10_000


def test_draw_map_clips_to_bounds(networks):
    from matplotlib.figure import Figure

    from dtccl.world.render import draw_map

    m = networks["adlershof"]
    ax = Figure(figsize=(6, 6)).add_subplot()
    draw_map(ax, m, (1800.0, 800.0, 1920.0, 920.0))
    drawn = sum(len(c.get_paths()) for c in ax.collections)
    assert 0 < drawn < len(m.lanes) / 5
    assert ax.get_xlim() == (1800.0, 1920.0)
