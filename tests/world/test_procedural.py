"""The procedural test corridor: deterministic, and it holds every hotspot ingredient."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from dtccl.world.catalogue.routes import get_route
from dtccl.world.map.procedural import procedural_corridor
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW
from dtccl.world.routes.geometry import check_route, route_length
from dtccl.world.routes.reference import (
    build_route_reference,
    check_bus_feasible,
    find_route_places,
)
from dtccl.world.routes.types import HOTSPOT_KINDS


def _same_map(a, b) -> bool:
    if list(a.lanes) != list(b.lanes) or len(a.road_edges) != len(b.road_edges):
        return False
    for lid in a.lanes:
        la, lb = a.lanes[lid], b.lanes[lid]
        if la.width != lb.width or not np.array_equal(la.centerline, lb.centerline):
            return False
        if la.successors != lb.successors or la.traffic_light != lb.traffic_light:
            return False
    return all(
        np.array_equal(x.points, y.points) for x, y in zip(a.road_edges, b.road_edges, strict=True)
    )


def test_same_seed_same_map_other_seed_other_geometry():
    a, b = procedural_corridor(3), procedural_corridor(3)
    assert _same_map(a, b)
    c = procedural_corridor(4)
    assert list(c.lanes) == list(a.lanes)  # lane ids do not depend on the seed
    assert not _same_map(a, c)
    assert _same_map(procedural_corridor(), procedural_corridor(0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_corridor_structure(seed):
    m = procedural_corridor(seed)
    for ln in m.lanes.values():
        assert 3.25 <= ln.width <= 3.5
        assert ln.speed_limit == pytest.approx(13.9)
        for nxt in ln.successors:
            assert np.linalg.norm(ln.centerline[-1] - m.lanes[nxt].centerline[0]) < 1e-9
            assert ln.id in m.lanes[nxt].predecessors
    assert m.lanes["W2E_0"].left_neighbor == "W2E_1"  # two lanes per direction
    j1 = [ln for ln in m.lanes.values() if ln.junction_id == "J1"]
    assert len(j1) == 12 and all(ln.traffic_light is not None for ln in j1)
    assert {ln.turn for ln in j1} == {"straight", "left", "right"}
    # permissive left: the eastbound left turn is 'g' while oncoming straight is 'G'
    group = m.lights["J1"]
    left, oncoming = m.lanes[":J1_1_0"].traffic_light.index, m.lanes[":J1_3_0"].traffic_light
    assert any(s[left] == "g" and s[oncoming.index] == "G" for s in group.phase_states)
    assert sorted(set(group.phase_durations)) == [2.0, 3.0, 25.0]
    states = group.link_states(np.arange(0.0, group.cycle, 0.5), left)
    assert {LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED} == set(states.tolist())
    assert m.lights["J2"].offset == 10.0
    (cw,) = m.crosswalks
    assert set(cw.lane_ids) == {":J2_0_0", ":J2_1_0"}
    guard = [e for e in m.road_edges if e.kind == "guardrail"]
    assert len(guard) == 1 and np.ptp(guard[0].points[:, 1]) >= 150.0
    assert {s.lane_id for s in m.bus_stops} == {"W2E_0", "N2N_0"}
    assert {j.id for j in m.junctions} == {"JM", "J1", "J2"}
    assert all(shapely.polygons(j.polygon).is_valid for j in m.junctions)
    # drivable on the lanes, not 20 m beside the road
    mids = np.array([ln.centerline[len(ln.centerline) // 2] for ln in m.lanes.values()])
    assert m.in_drivable_area(mids, tolerance=1e-6).all()
    xc = m.lanes["N1N_0"].centerline[0, 0]
    off = np.array([[100.0, 30.0], [100.0, -30.0], [xc + 25.0, 150.0], [xc - 25.0, 150.0]])
    assert not m.in_drivable_area(off).any()


@pytest.mark.parametrize("seed", [0, 5])
def test_corridor_route_has_every_hotspot(seed):
    m = procedural_corridor(seed)
    route = get_route("corridor-main")
    check_route(m, route.lane_ids)
    assert 600.0 <= route_length(m, route) <= 900.0
    ref = build_route_reference(m, route)
    ref.validate()
    places = find_route_places(m, route.lane_ids, ref=ref)
    assert {p.kind for p in places} == set(HOTSPOT_KINDS)
    check_bus_feasible(m, route, ref=ref)  # J1's kerb radius leaves room for the bus to turn
    # the guardrail is the right limit along 180 m, 0.15 m beyond the lane edge
    assert ref.guardrail_right.sum() * ref.step == pytest.approx(180.0, abs=2.0)
    assert not ref.guardrail_left.any()
    half = m.lanes["N1N_0"].width / 2
    assert np.allclose(ref.right_clearance[ref.guardrail_right], half, atol=0.01)
