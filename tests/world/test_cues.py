"""Templates that never lie: a hotspot scene holds its decisive cue, or its place is skipped
with the reason. Tested on the corridor redrawn the way SUMO draws straight roads: every
straight lane as two vertices (W2's lanes are ~200 m long), where projecting a neighbour
lane's vertices onto the route finds nothing inside the window."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import dtccl.generation.generator as generator
import dtccl.generation.templates as templates
import dtccl.generation.templates.route as template_route
from dtccl.generation.cue_check import check_cue, cue_summary
from dtccl.generation.generator import GeneratorConfig, ScenarioSpec, generate_scenarios, split_plan
from dtccl.generation.templates import CueUnavailable, SceneContext, cue_problem
from dtccl.geometry import densify_polyline, polyline_lengths
from dtccl.vehicle import BUS
from dtccl.world.catalogue.routes import get_route
from dtccl.world.routes.reference import build_route_reference, find_route_places, max_vertex_turn
from dtccl.world.routes.types import BusRoute, RoutePlace
from dtccl.world.scenes.types import Scenario

COARSE = "coarse-corridor"


def test_densify_keeps_every_vertex_and_bounds_the_step():
    pts = np.array([[0.0, 0.0], [430.0, 0.0], [430.0, 3.0], [430.0, 3.0]])
    out = densify_polyline(pts, 2.0)
    assert np.linalg.norm(np.diff(out, axis=0), axis=1).max() <= 2.0 + 1e-9
    for p in pts:  # the shape is unchanged: every original vertex is still there
        assert np.min(np.linalg.norm(out - p, axis=1)) == 0.0
    assert polyline_lengths(out)[-1] == pytest.approx(polyline_lengths(pts)[-1])
    assert len(densify_polyline(pts[:1], 2.0)) == 1


def _coarse_world():
    from dtccl.world.catalogue.networks import load_network

    fine = load_network("corridor")
    lanes = {}
    for lid, lane in fine.lanes.items():
        if not lane.is_connector and max_vertex_turn(lane.centerline) < 1e-9:
            ends = [0, -1]
            lane = replace(
                lane,
                centerline=lane.centerline[ends],
                left_boundary=lane.left_boundary[ends],
                right_boundary=lane.right_boundary[ends],
            )
        lanes[lid] = lane
    road_map = replace(fine, lanes=lanes)
    lane_ids = get_route("corridor-main").lane_ids
    ref = build_route_reference(road_map, lane_ids)
    places = find_route_places(road_map, lane_ids, ref=ref)
    route = BusRoute(COARSE, "corridor", lane_ids, places=places)
    return road_map, replace(route, places=places), replace(ref, route=COARSE)


@pytest.fixture(scope="module")
def coarse():
    return _coarse_world()


@pytest.fixture
def coarse_routes(coarse, monkeypatch):
    """The generator sees ``coarse-corridor`` beside the catalogue's routes."""
    real = generator.route_world

    def world(name):
        return coarse if name == COARSE else real(name)

    monkeypatch.setattr(generator, "route_world", world)
    generator.forget_skipped_places()
    yield coarse
    generator.forget_skipped_places()


def _ctx(world, place: RoutePlace) -> SceneContext:
    return generator.scene_context(world, place, BUS, GeneratorConfig())


def _place(world, kind: str) -> RoutePlace:
    return next(p for p in world[1].places if p.kind == kind)


def test_the_coarse_corridor_has_long_two_vertex_lanes(coarse):
    road_map = coarse[0]
    w2 = road_map.lane("W2E_1")
    assert len(w2.centerline) == 2 and w2.length > 180.0
    assert {p.kind for p in coarse[1].places} >= {"cut_in", "bus_stop_departure"}


def test_lane_offset_finds_the_neighbour_between_two_far_vertices(coarse, monkeypatch):
    place = _place(coarse, "cut_in")
    ctx = _ctx(coarse, place)
    lane_w = coarse[0].lane("W2E_0").width
    got = templates.lane_offset(ctx, place.lane_ids, place.s, place.s + 150.0)
    assert got == pytest.approx(lane_w, abs=0.02)  # the left neighbour, one lane over
    # Projecting the vertices alone (the old helper) finds nothing: the cue was dropped.
    monkeypatch.setattr(template_route, "LANE_OFFSET_STEP", 1e9)
    assert templates.lane_offset(ctx, place.lane_ids, place.s, place.s + 150.0) is None


def test_every_coarse_place_can_hold_its_cue(coarse):
    for place in coarse[1].places:
        assert cue_problem(_ctx(coarse, place)) is None, place.name


def test_a_place_without_its_cue_raises_with_the_reason(coarse):
    cut = _place(coarse, "cut_in")
    far = replace(cut, lane_ids=("N2N_0",))  # not beside the route there
    ctx = _ctx(coarse, far)
    reason = cue_problem(ctx)
    assert reason is not None and "N2N_0" in reason and "cut in" in reason
    with pytest.raises(CueUnavailable, match="N2N_0"):
        templates.cut_in(ctx, np.random.default_rng(0))
    road_map, route, ref = coarse
    unsignalled = (road_map, route, replace(ref, stop_light_lane=("",) * len(ref.stop_s)))
    reason = cue_problem(_ctx(unsignalled, _place(coarse, "red_light")))
    assert reason is not None and "no signalled stop line" in reason


def test_the_split_skips_a_place_that_cannot_hold_its_cue(coarse_routes, monkeypatch):
    road_map, route, ref = coarse_routes
    cut = _place(coarse_routes, "cut_in")
    broken = replace(cut, name="cut_in@nowhere", lane_ids=("N2N_0",))
    world = (road_map, replace(route, places=(*route.places, broken)), ref)
    monkeypatch.setattr(generator, "route_world", lambda name: world)
    plan = split_plan("cut_in", 6, 0, routes=[COARSE])
    assert [p.place for p in plan.skipped] == ["cut_in@nowhere"]
    assert "N2N_0" in plan.skipped[0].reason
    assert plan.skipped_counts() == {"cut_in": 1}
    assert {s.place for s in plan.specs} == {cut.name}  # every scene at the good place
    with pytest.raises(CueUnavailable):
        generate_scenarios([ScenarioSpec(COARSE, "cut_in", 1, place="cut_in@nowhere")])


@pytest.fixture(scope="module")
def coarse_scenes(coarse):
    saved = generator.route_world
    generator.route_world = lambda name: coarse if name == COARSE else saved(name)
    try:
        specs = [
            *split_plan("cut_in", 2, 3, routes=[COARSE]).specs,
            *split_plan("bus_stop_departure", 2, 4, routes=[COARSE]).specs,
            *split_plan("red_light", 1, 5, routes=[COARSE]).specs,
        ]
        return generate_scenarios(specs)
    finally:
        generator.route_world = saved
        generator.forget_skipped_places()


def test_cut_in_and_overtaker_are_in_every_coarse_scene(coarse, coarse_scenes):
    places = {p.name: p for p in coarse[1].places}
    checks = [check_cue(sc, places[sc.place]) for sc in coarse_scenes]
    summary = cue_summary(checks)
    assert summary["cut_in"]["with_cue"] == summary["cut_in"]["scenes"] == 2
    assert summary["bus_stop_departure"]["with_cue"] == 2
    for sc in coarse_scenes:  # and the cue car really comes across into the bus's lane
        if sc.kind not in ("cut_in", "bus_stop_departure"):
            continue
        rows = [i for i, a in enumerate(sc.agents.ids) if a.startswith(("cut_in-", "overtaker-"))]
        (i,) = rows
        from dtccl.geometry import project_to_polyline

        _, d = project_to_polyline(sc.agents.xy[i, sc.history_steps :], sc.reference.xy)
        assert np.abs(d).max() > 2.5 and np.abs(d).min() < 0.5, sc.id


def _without(sc: Scenario, role: str) -> Scenario:
    keep = [i for i, a in enumerate(sc.agents.ids) if not a.startswith(role + "-")]
    agents = sc.agents
    valid = agents.valid.copy()
    valid[[i for i in range(agents.num_agents) if i not in keep]] = False
    return replace(sc, agents=replace(agents, valid=valid))


def test_check_cue_notices_a_missing_or_unseen_cue_agent(coarse_scenes):
    sc = next(s for s in coarse_scenes if s.kind == "cut_in")
    assert check_cue(sc).held
    unseen = check_cue(_without(sc, "cut_in"))
    assert not unseen.held and "never seen" in unseen.reason
    renamed = replace(
        sc, agents=replace(sc.agents, ids=tuple(a.replace("cut_in-", "x-") for a in sc.agents.ids))
    )
    gone = check_cue(renamed)
    assert not gone.held and gone.reason == "no cut_in agent"
    summary = cue_summary([check_cue(sc), gone])
    assert summary["cut_in"]["scenes"] == 2 and summary["cut_in"]["with_cue"] == 1
    assert summary["cut_in"]["without"] == [{"scenario_id": sc.id, "reason": "no cut_in agent"}]


def test_check_cue_reads_the_red_lights_yellow_from_the_light_states(coarse, coarse_scenes):
    from dtccl.world.map.types import LIGHT_GREEN

    sc = next(s for s in coarse_scenes if s.kind == "red_light")
    place = next(p for p in coarse[1].places if p.name == sc.place)
    assert check_cue(sc, place).held and check_cue(sc).held
    green = replace(sc, light_states=np.full_like(sc.light_states, LIGHT_GREEN))
    verdict = check_cue(green, place)
    assert not verdict.held and "yellow" in verdict.reason


def test_no_shipped_place_is_skipped():
    from dtccl.world.catalogue.routes import list_routes

    for route in list_routes():
        assert generator.skipped_places(route.name) == (), route.name
