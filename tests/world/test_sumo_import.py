"""SUMO importer on the real networks of the eclipse-sumo wheel, and its failure modes."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
import shapely

from dtccl.world.catalogue.networks import network_files
from dtccl.world.map.sumo_import import NetworkImportError, import_sumo_network, read_bus_stops

REAL_NETWORKS = ("adlershof", "braunschweig", "ingolstadt")

# name: (min road lanes, min connectors, min lights, min crosswalks, bus stops)
EXPECTED = {
    "adlershof": (1000, 3000, 10, 400, 8),
    "braunschweig": (60, 80, 1, 4, 0),
    "ingolstadt": (40, 50, 2, 4, 0),
}


@pytest.mark.parametrize("name", REAL_NETWORKS)
def test_counts_are_plausible(base_networks, name):
    m = base_networks[name]
    lanes, conns, lights, crosswalks, stops = EXPECTED[name]
    road = [ln for ln in m.lanes.values() if not ln.is_connector]
    conn = [ln for ln in m.lanes.values() if ln.is_connector]
    assert len(road) >= lanes and len(conn) >= conns
    assert len(m.lights) >= lights
    assert len(m.crosswalks) >= crosswalks
    assert len(m.bus_stops) == stops
    assert m.stop_lines and m.junctions and m.road_edges
    assert sum(ln.traffic_light is not None for ln in conn) >= lights
    assert {ln.turn for ln in conn} >= {"straight", "left", "right"}
    assert all(ln.turn == "none" for ln in road)
    assert "OpenStreetMap" in m.attribution


@pytest.mark.parametrize("name", REAL_NETWORKS)
def test_lane_graph_is_linked(base_networks, name):
    m = base_networks[name]
    for lid, ln in m.lanes.items():
        assert ln.centerline.shape[0] >= 2 and ln.length > 0
        assert ln.left_boundary.shape == ln.centerline.shape == ln.right_boundary.shape
        assert 2.0 <= ln.width <= 6.0 and ln.speed_limit > 0
        for nxt in ln.successors:
            assert lid in m.lanes[nxt].predecessors
            # road lane -> connector -> road lane
            assert m.lanes[nxt].is_connector != ln.is_connector
            gap = np.linalg.norm(ln.centerline[-1] - m.lanes[nxt].centerline[0])
            assert gap < 0.5, (lid, nxt, gap)
        for prv in ln.predecessors:
            assert lid in m.lanes[prv].successors
        if ln.is_connector:
            assert ln.id.startswith(":") and ln.junction_id
            assert len(ln.successors) == 1 and len(ln.predecessors) == 1
        else:
            assert not ln.id.startswith(":")


@pytest.mark.parametrize("name", REAL_NETWORKS)
def test_neighbours_and_lights_are_consistent(base_networks, name):
    m = base_networks[name]
    for ln in m.lanes.values():
        if ln.left_neighbor is not None:
            left = m.lanes[ln.left_neighbor]
            assert left.right_neighbor == ln.id and left.road_id == ln.road_id
            assert left.lane_index == ln.lane_index + 1
        if ln.traffic_light is not None:
            group = m.lights[ln.traffic_light.group_id]
            assert all(ln.traffic_light.index < len(s) for s in group.phase_states)
            assert group.link_states(np.arange(0.0, 200.0, 1.0), ln.traffic_light.index).shape
    for group in m.lights.values():
        assert group.cycle > 0 and len(group.phase_states) == len(group.phase_durations)
    for sl in m.stop_lines:
        assert sl.points.shape == (2, 2) and not m.lanes[sl.lane_id].is_connector
    for cw in m.crosswalks:
        assert cw.polygon.shape[1] == 2 and shapely.polygons(cw.polygon).area > 1.0
        assert all(lid in m.lanes for lid in cw.lane_ids)
    assert sum(bool(cw.lane_ids) for cw in m.crosswalks) >= len(m.crosswalks) // 2


def test_lane_filter_keeps_bus_lanes_and_drops_sidewalks(base_networks):
    bs = base_networks["braunschweig"]
    assert "7_2" in bs.lanes and bs.lanes["7_2"].allows_bus  # the bus-only lane
    assert "-4_0" not in bs.lanes and "-4_1" not in bs.lanes  # sidewalk, bicycle lane
    assert bs.lanes["-4_3"].lane_index == 0  # rightmost kept lane
    ad = base_networks["adlershof"]
    assert "52036180#4_0" not in ad.lanes and "52036180#4_1" in ad.lanes  # sidewalk dropped
    names = {s.name for s in ad.bus_stops}
    assert {"Bhf Adlershof", "HU", "DLR", "BAM"} <= names
    for stop in ad.bus_stops:
        assert 0 <= stop.start_s < stop.end_s <= ad.lanes[stop.lane_id].length


@pytest.mark.parametrize("name", REAL_NETWORKS)
def test_drivable_area_on_lanes_not_beside_the_road(base_networks, name):
    m = base_networks[name]
    road = [ln for ln in m.lanes.values() if not ln.is_connector]
    mids = np.array([ln.centerline[len(ln.centerline) // 2] for ln in m.lanes.values()])
    assert m.in_drivable_area(mids, tolerance=1e-6).all()
    # 20 m to the right of rightmost lanes, where no lane centreline comes within 20 m
    cands = []
    for ln in road:
        if ln.right_neighbor is None:
            i = len(ln.centerline) // 2
            d = ln.centerline[min(i + 1, len(ln.centerline) - 1)] - ln.centerline[max(i - 1, 0)]
            normal = np.array([d[1], -d[0]]) / max(np.linalg.norm(d), 1e-9)
            cands.append(ln.centerline[i] + normal * (20.0 + ln.width / 2))
    cands = np.array(cands)
    tree = shapely.STRtree([shapely.linestrings(ln.centerline) for ln in m.lanes.values()])
    _, dist = tree.query_nearest(shapely.points(cands), return_distance=True, all_matches=False)
    far = cands[dist >= 20.0]
    assert len(far) >= 3
    assert not m.in_drivable_area(far).any()


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nowhere.net.xml"
    with pytest.raises(NetworkImportError, match=r"nowhere\.net\.xml"):
        import_sumo_network(path, name="x")


def test_malformed_xml_names_the_file(tmp_path):
    path = tmp_path / "broken.net.xml"
    path.write_text('<?xml version="1.0"?>\n<net version="1.16"><edge id="a" from=')
    with pytest.raises(NetworkImportError, match=r"broken\.net\.xml") as err:
        import_sumo_network(path, name="x")
    assert isinstance(err.value, ValueError)


def test_network_without_lanes_is_rejected(tmp_path):
    path = tmp_path / "empty.net.xml.gz"
    with gzip.open(path, "wt") as f:
        f.write('<?xml version="1.0"?>\n<net version="1.16"></net>\n')
    with pytest.raises(NetworkImportError, match=r"empty\.net\.xml\.gz.*no lane"):
        import_sumo_network(path, name="x")


def test_bus_stop_on_unknown_lane_is_rejected(tmp_path, base_networks):
    path = tmp_path / "stops.add.xml"
    path.write_text(
        '<additional><busStop id="s1" lane="nope_0" startPos="1" endPos="9"/></additional>'
    )
    with pytest.raises(NetworkImportError, match=r"stops\.add\.xml.*'s1'.*'nope_0'"):
        read_bus_stops(path, base_networks["braunschweig"])
    path.write_text(
        '<additional><busStop id="s2" lane="7_2" startPos="-20" endPos="-5"/></additional>'
    )
    (stop,) = read_bus_stops(path, base_networks["braunschweig"])
    length = base_networks["braunschweig"].lanes["7_2"].length
    assert stop.end_s - stop.start_s == pytest.approx(15.0, rel=0.05)
    assert stop.end_s < length


def test_import_is_deterministic():
    net, *_ = network_files("ingolstadt")
    a = import_sumo_network(net, name="a")
    b = import_sumo_network(net, name="a")
    assert list(a.lanes) == list(b.lanes)
    for lid in a.lanes:
        np.testing.assert_array_equal(a.lanes[lid].centerline, b.lanes[lid].centerline)
    assert [e.id for e in a.road_edges] == [e.id for e in b.road_edges]
