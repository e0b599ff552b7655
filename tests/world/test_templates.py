"""The hotspot templates carry their decisive cue, and the expert ("human driver") still
solves them: one fixed batch over the corridor and Berlin-Adlershof, generated once."""

from __future__ import annotations

import numpy as np
import pytest

from dtccl.generation.generator import generate_scenarios, route_world, split_specs
from dtccl.generation.templates import (
    CUT_IN_HEADWAY,
    DENSE_CROSSING_STOP_DECEL,
    RED_LIGHT_STOP_DECEL,
    SceneContext,
    bus_front_s,
    idm_arrival_times,
    link_states_at,
    onset_offset,
    required_decel,
    speed_profile,
)
from dtccl.geometry import box_corners, boxes_overlap, project_to_polyline
from dtccl.metrics.inputs import MetricInput
from dtccl.metrics.score import evaluate_run
from dtccl.vehicle import BUS, footprint_corners
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW, TrafficLightGroup

CORRIDOR, RUDOWER, ADLERGESTELL = (
    "corridor-main",
    "adlershof-rudower-chaussee",
    "adlershof-adlergestell",
)
BATCH = [  # (kind, route, count, seed)
    ("red_light", RUDOWER, 4, 5),
    ("red_light", CORRIDOR, 2, 5),
    ("cut_in", CORRIDOR, 2, 6),
    ("cut_in", RUDOWER, 2, 6),
    ("dense_crossing", RUDOWER, 4, 7),
    ("slow_lead_guardrail", CORRIDOR, 2, 8),
    ("slow_lead_guardrail", RUDOWER, 1, 8),
    ("bus_stop_departure", CORRIDOR, 2, 9),
    ("bus_stop_departure", RUDOWER, 1, 9),
    ("unprotected_left", CORRIDOR, 2, 10),
    ("unprotected_left", ADLERGESTELL, 1, 10),
]


@pytest.fixture(scope="module")
def cue_scenarios():
    specs = []
    for kind, route, count, seed in BATCH:
        specs += split_specs(kind, count, seed, routes=[route])
    return generate_scenarios(specs)


def of_kind(scenarios, kind):
    out = [s for s in scenarios if s.kind == kind]
    assert out, kind
    return out


def context(sc) -> SceneContext:
    road_map, route, ref = route_world(sc.route)
    place = next(p for p in route.places if p.name == sc.place)
    return SceneContext(
        road_map, route, ref, place, BUS, sc.num_frames, sc.history_steps, sc.dt, 32
    )


def bus_box(centre: np.ndarray, yaw: float, offset: float) -> np.ndarray:
    """The bus footprint ``(4, 2)`` centred ``offset`` m to the left of ``centre``."""
    fwd = np.array([np.cos(yaw), np.sin(yaw)])
    left = np.array([-fwd[1], fwd[0]])
    rear = centre + left * offset - fwd * (BUS.length / 2 - BUS.rear_overhang)
    return footprint_corners(np.array([rear[0], rear[1], yaw, 0.0, 0.0, 0.0]), BUS)


def rows_of(sc, prefix: str) -> list[int]:
    return [i for i, a in enumerate(sc.agents.ids) if a.startswith(prefix + "-")]


def route_line(ctx: SceneContext, sc) -> tuple[float, int]:
    """(route arc length of the place's stop line, row of its light in the scenario)."""
    ref = ctx.reference
    k = int(np.argmin(np.abs(ref.stop_s - ctx.place.s)))
    return float(ref.stop_s[k]), sc.light_lane_ids.index(ref.stop_light_lane[k])


# ---------------------------------------------------------------------------------------------
# Building blocks


def test_onset_offset_puts_the_phase_change_on_the_frame():
    group = TrafficLightGroup("g", (20.0, 3.0, 25.0), ("Gr", "yr", "rG"), offset=7.0)
    for t_on in (2.3, 4.0, 6.7):
        x = onset_offset(group, 0, t_on, LIGHT_GREEN, LIGHT_YELLOW)
        t = np.arange(0, 15.0, 0.1)
        st = link_states_at(group, 0, x, t)
        first = int(np.argmax(st == LIGHT_YELLOW))
        assert first == round(t_on / 0.1)
        assert (st[:first] == LIGHT_GREEN).all() and (st[first : first + 30] == LIGHT_YELLOW).all()
        assert st[first + 30] == LIGHT_RED
        # The other link of the group turns green when ours turns red.
        assert link_states_at(group, 1, x, t)[first + 30] == LIGHT_GREEN
    with pytest.raises(ValueError, match="no change"):
        onset_offset(group, 1, 1.0, LIGHT_YELLOW, LIGHT_GREEN)


def test_idm_arrival_free_road_and_held_by_a_red():
    t = 171
    green = np.full(t, LIGHT_GREEN)
    d0 = np.array([20.0, 40.0])
    free = idm_arrival_times(d0, 10.0, 10.0, green, 0.1, 5.0)
    np.testing.assert_allclose(free, (d0 + 5.0) / 10.0, atol=0.11)
    red_until = np.where(np.arange(t) < 60, LIGHT_RED, LIGHT_GREEN)
    held = idm_arrival_times(np.array([15.0, 40.0, 70.0, 150.0]), 10.0, 10.0, red_until, 0.1, 5.0)
    assert (held > 6.0).all()  # nobody passes its red line
    assert held[2] < held[0]  # arriving as it turns green beats standing at the line
    assert held[3] > held[2]  # farther back: later again


def test_speed_profile_brakes_then_holds():
    t = np.arange(0.0, 6.0, 0.1)
    dist, v = speed_profile(t, 10.0, 1.0, 4.0, 2.0)
    assert v[5] == 10.0 and v[-1] == 2.0
    np.testing.assert_allclose(np.diff(dist) / 0.1, (v[1:] + v[:-1]) / 2, atol=0.25)


# ---------------------------------------------------------------------------------------------
# The cues


def test_red_light_turns_yellow_at_the_last_stoppable_moment(cue_scenarios):
    dilemmas = 0
    for sc in of_kind(cue_scenarios, "red_light"):
        ctx = context(sc)
        line, row = route_line(ctx, sc)
        st = sc.light_states[row]
        h = sc.history_steps
        on = int(np.argmax(st == LIGHT_YELLOW))
        assert on > h and (st[:on] == LIGHT_GREEN).all(), sc.id  # green until after "now"
        front = bus_front_s(ctx, sc.ego_log, ctx.place.s - 150)
        v = sc.ego_log[on, 3]
        need = float(required_decel(v, line - 0.5 - front[on]))
        if on < h + 54:  # placed, not the window's end
            dilemmas += 1
            # As placed against the probe (the final drive may differ by a few cm/s).
            assert RED_LIGHT_STOP_DECEL[0] - 0.3 <= need <= RED_LIGHT_STOP_DECEL[1] + 0.2, (
                sc.id,
                need,
            )
            assert (line - front[on]) / v < 3.0, sc.id  # the yellow lasts 3 s
        # The expert stops for it, at the line.
        assert sc.ego_log[-1, 3] < 0.2 and front[-1] < line + 1.5, sc.id
    assert dilemmas >= 4


def test_red_light_releases_cross_traffic_or_pedestrians(cue_scenarios):
    for sc in of_kind(cue_scenarios, "red_light"):
        ctx = context(sc)
        _, row = route_line(ctx, sc)
        red = int(np.argmax(sc.light_states[row] == LIGHT_RED))
        cars, peds = rows_of(sc, "cross_traffic"), rows_of(sc, "signal_pedestrian")
        assert cars or peds, sc.id
        for i in cars:  # they go on their green, flying
            assert sc.agents.speed[i, red:].max() > 5.0, sc.id
        for i in peds:  # they step off around our red
            moving = np.nonzero(sc.agents.speed[i] > 0)[0]
            assert len(moving) and red - 6 <= moving[0] <= red + 11, sc.id
    places = {s.place for s in of_kind(cue_scenarios, "red_light") if rows_of(s, "cross_traffic")}
    assert "red_light@281m" in places  # the corridor's junction releases its cross street


def test_cut_in_headway_is_under_a_second_and_the_car_brakes(cue_scenarios):
    moving = 0
    for sc in of_kind(cue_scenarios, "cut_in"):
        ctx = context(sc)
        (i,) = rows_of(sc, "cut_in")
        ref = ctx.reference
        s, d = project_to_polyline(sc.agents.xy[i], ref.xy)
        s = s + ref.s[0]
        lane_half = 1.6
        f = int(np.argmax(np.abs(d) < lane_half))  # its centre crosses the lane line
        assert f > sc.history_steps, sc.id
        front = bus_front_s(ctx, sc.ego_log, ctx.place.s - 30)
        gap = s[f] - sc.agents.size[i, 0] / 2 - front[f]
        v_bus = sc.ego_log[f, 3]
        assert gap > 0.0, sc.id  # in front of the bus
        if v_bus > 5.0:  # (a bus held up by something else has no headway to speak of)
            moving += 1
            assert gap / v_bus < min(1.0, CUT_IN_HEADWAY[1] + 0.3), (sc.id, gap / v_bus)
        # ... and it brakes hard right after.
        assert sc.agents.speed[i, f + 30] < sc.agents.speed[i, f] - 2.0, sc.id
    assert moving >= 3


def test_cones_at_the_rail_block_the_lane_centre_but_not_a_one_metre_offset(cue_scenarios):
    for sc in of_kind(cue_scenarios, "slow_lead_guardrail"):
        ctx = context(sc)
        cones = rows_of(sc, "works_cone")
        assert len(cones) >= 4, sc.id
        ref = ctx.reference
        c = box_corners(
            sc.agents.xy[cones, 0, 0],
            sc.agents.xy[cones, 0, 1],
            sc.agents.yaw[cones, 0],
            sc.agents.size[cones, 0],
            sc.agents.size[cones, 1],
        )
        s, _ = project_to_polyline(sc.agents.xy[cones, 0], ref.xy)
        s_mid = float(np.median(s + ref.s[0]))
        i = int(np.searchsorted(ref.s, s_mid))
        side = -1.0 if ref.guardrail_right[i] else 1.0  # the rail's side
        centre, yaw = ref.xy[i], float(ref.yaw[i])
        assert boxes_overlap(bus_box(centre, yaw, 0.0)[None], c).any(), (
            sc.id
        )  # the centre line hits them
        # A metre away from the rail clears them with half a metre to spare.
        grown = box_corners(
            sc.agents.xy[cones, 0, 0],
            sc.agents.xy[cones, 0, 1],
            sc.agents.yaw[cones, 0],
            sc.agents.size[cones, 0] + 1.0,
            sc.agents.size[cones, 1] + 1.0,
        )
        assert not boxes_overlap(bus_box(centre, yaw, -side * 1.0)[None], grown).any(), sc.id
        assert rows_of(sc, "lead"), sc.id


def test_late_pedestrians_step_out_inside_the_stopping_distance(cue_scenarios):
    placed = 0
    for sc in of_kind(cue_scenarios, "dense_crossing"):
        ctx = context(sc)
        late = rows_of(sc, "late_pedestrian")
        assert 2 <= len(late) <= 4 and len(rows_of(sc, "pedestrian_crowd")) >= 6, sc.id
        first = min(int(np.argmax(sc.agents.speed[i] > 0)) for i in late)
        assert all(not sc.agents.valid[i, : first - 3].any() for i in late), sc.id  # unseen
        ref = ctx.reference
        k = int(np.argmin(np.abs(ref.crosswalk_s.min(1) - ctx.place.s)))
        cw = float(ref.crosswalk_s[k].min())
        front = bus_front_s(ctx, sc.ego_log, ctx.place.s - 120)
        need = float(required_decel(sc.ego_log[first, 3], cw - 1.0 - front[first]))
        if first < sc.history_steps + 54:
            placed += 1
            assert DENSE_CROSSING_STOP_DECEL[0] - 0.4 <= need <= 3.4, (sc.id, need)
    assert placed >= 2


def test_a_car_pulls_in_front_of_the_departing_bus(cue_scenarios):
    for sc in of_kind(cue_scenarios, "bus_stop_departure"):
        ctx = context(sc)
        (i,) = rows_of(sc, "overtaker")
        ref = ctx.reference
        s, d = project_to_polyline(sc.agents.xy[i], ref.xy)
        f = int(np.argmax(np.abs(d) < 1.6))
        front = bus_front_s(ctx, sc.ego_log, ctx.place.s - 30)
        gap = s[f] + ref.s[0] - sc.agents.size[i, 0] / 2 - front[f]
        assert f > sc.history_steps and 1.0 < gap < 9.0, (sc.id, gap)
        assert sc.agents.speed[i, f - 10] > 7.0 and sc.agents.speed[i, -1] < 2.5, sc.id


def test_a_speeding_car_closes_the_gap_after_the_oncoming_stream(cue_scenarios):
    for sc in of_kind(cue_scenarios, "unprotected_left"):
        (i,) = rows_of(sc, "speeding_oncoming")
        assert sc.agents.speed[i, sc.history_steps] > 1.15 * 13.89, sc.id  # the limit is 50 km/h
        assert rows_of(sc, "oncoming"), sc.id


def test_the_expert_solves_every_hotspot_of_the_batch(cue_scenarios):
    for sc in cue_scenarios:
        road_map, _, _ = route_world(sc.route)
        h = sc.history_steps
        score = evaluate_run(MetricInput.from_scenario(sc, road_map, sc.ego_log[h:]))
        assert score.results["no_ego_at_fault_collisions"].value == 1.0, sc.id
        assert score.results["drivable_area_compliance"].value == 1.0, sc.id


def test_every_scene_of_the_batch_holds_its_cue(cue_scenarios):
    from dtccl.generation.cue_check import check_cue

    for sc in cue_scenarios:
        verdict = check_cue(sc, context(sc).place)
        assert verdict.held, (sc.id, verdict.reason)
