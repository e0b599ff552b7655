"""The bus rules beside nuPlan's score, on hand-built scenes with exact 0s and 1s: the
two-lane road of ``metric_scenes`` (x = -100 .. 400), the route along y = 0 with its arc
length equal to x, the bus's front bumper at x + 8.6."""

from __future__ import annotations

import numpy as np
import pytest

from dtccl.metrics.bus_rules import (
    BUS_RULE_NAMES,
    DEFAULT_RULES,
    RuleInput,
    aggregate_rules,
    bus_rules,
)
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW
from dtccl.world.scenes.types import AGENT_PEDESTRIAN
from tests.metrics.metric_scenes import DT, FRONT, agent, ego_states, make_input, two_lane_road

T = 151
ROAD = two_lane_road()


def rules_input(*, stop_s=(), light=None, crosswalks=(), stops=(), frames: int = T) -> RuleInput:
    x = np.arange(-100.0, 400.0, 0.5)
    states = np.full((1, frames), LIGHT_GREEN) if light is None else np.asarray(light)[None]
    return RuleInput(
        route_xy=np.stack([x, np.zeros_like(x)], 1),
        route_s=x,
        stop_s=np.asarray(stop_s, dtype=np.float64),
        stop_light_row=np.zeros(len(stop_s), dtype=np.int64),
        light_states=states,
        crosswalk_s=np.asarray(crosswalks, dtype=np.float64).reshape(-1, 2),
        bus_stop_s=np.asarray(stops, dtype=np.float64).reshape(-1, 2),
    )


def drive(v0: float, decel: float = 0.0, x0: float = 0.0, frames: int = T) -> np.ndarray:
    """Rear axle from ``x0`` at ``v0``, braking at ``decel`` to a standstill."""
    t = np.arange(frames) * DT
    v = np.maximum(v0 - decel * t, 0.0)
    x = x0 + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * DT)])
    return ego_states(x, 0.0, 0.0, v, -decel * (v > 0))


def rule(name, ego, rules, agents=()):
    return bus_rules(make_input(ego, ROAD, agents=agents), rules)[name]


def lights(*spans: tuple[int, int, int]) -> np.ndarray:
    out = np.full(T, LIGHT_GREEN)
    for start, end, state in spans:
        out[start:end] = state
    return out


# ---------------------------------------------------------------------------------------------
# red_light_compliance: the line at s = 100; at 10 m/s the front (8.6 ahead) reaches it at
# frame 92


def test_crossing_on_red_is_a_violation_and_stopping_is_not():
    red = lights((0, T, LIGHT_RED))
    r = rule("red_light_compliance", drive(10.0), rules_input(stop_s=[100.0], light=red))
    assert r.valid and r.value == 0.0 and r.details["violations"][0]["state"] == "red"
    # Braking at 1 m/s^2 from 10 m/s from x = 30 stops the front at 88.6 < 100: it held.
    held = rule(
        "red_light_compliance", drive(10.0, 1.0, x0=30.0), rules_input(stop_s=[100.0], light=red)
    )
    assert held.valid and held.value == 1.0
    # Stopping with the bumper 1 m over the line (front at 101) has not entered the junction.
    over = rule(
        "red_light_compliance", drive(10.0, 1.0, x0=42.4), rules_input(stop_s=[100.0], light=red)
    )
    assert over.valid and over.value == 1.0
    green = rule("red_light_compliance", drive(10.0), rules_input(stop_s=[100.0]))
    assert green.valid and green.value == 1.0


def test_yellow_in_the_dilemma_zone_is_allowed_and_a_stoppable_one_is_not():
    # Yellow at frame 80: the front is 100 - (80 + 8.6) = 11.4 m from the line at 10 m/s:
    # stopping took 4.4 m/s^2 > 3.0: the dilemma zone.
    late = lights((80, 110, LIGHT_YELLOW), (110, T, LIGHT_RED))
    r = rule("red_light_compliance", drive(10.0), rules_input(stop_s=[100.0], light=late))
    assert r.valid and r.value == 1.0
    # Yellow at frame 60: 31.4 m away, 1.6 m/s^2 would have stopped it: a violation.
    early = lights((60, 100, LIGHT_YELLOW), (100, T, LIGHT_RED))
    r = rule("red_light_compliance", drive(10.0), rules_input(stop_s=[100.0], light=early))
    (v,) = r.details["violations"]
    assert r.value == 0.0 and v["state"] == "yellow"
    assert v["stop_decel"] == pytest.approx(10.0**2 / (2 * 31.4), abs=0.05)
    assert v["stop_decel"] <= DEFAULT_RULES.dilemma_decel


def test_no_signal_within_reach_is_not_applicable():
    # The bus covers 150 m + 8.6: a line at 300 m is out of reach, one behind it irrelevant.
    red = lights((0, T, LIGHT_RED))
    for line in (300.0, -20.0):
        r = rule("red_light_compliance", drive(10.0), rules_input(stop_s=[line], light=red))
        assert not r.valid


# ---------------------------------------------------------------------------------------------
# crosswalk_yielding: the crosswalk at s = 120 .. 124


def test_driving_onto_a_crosswalk_with_someone_in_the_way():
    cw = rules_input(crosswalks=[(120.0, 124.0)])
    standing = agent(T, 122.0, 0.5, kind=AGENT_PEDESTRIAN, size=(0.5, 0.5))
    r = rule("crosswalk_yielding", drive(10.0), cw, [standing])
    assert r.valid and r.value == 0.0 and r.details["violations"][0]["pedestrians"] == 1
    far_side = agent(T, 122.0, 6.0, kind=AGENT_PEDESTRIAN, size=(0.5, 0.5))  # beyond 3 m
    assert rule("crosswalk_yielding", drive(10.0), cw, [far_side]).value == 1.0
    car = agent(T, 122.0, 0.5, size=(4.5, 1.8))  # a vehicle is another rule's business
    assert rule("crosswalk_yielding", drive(10.0), cw, [car]).value == 1.0
    # Yielding: stopping before it (the front stops at 58.6) is not entering it at all.
    assert not rule("crosswalk_yielding", drive(10.0, 1.0), cw, [standing]).valid


# ---------------------------------------------------------------------------------------------
# bus_stop_service: the platform at s = 40 .. 60


def test_a_stop_passed_without_standing_is_missed():
    stops = rules_input(stops=[(40.0, 60.0)])
    passing = rule("bus_stop_service", drive(10.0), stops)
    assert passing.valid and passing.value == 0.0 and passing.details["served"] == [False]
    # From 8 m/s at 1.0 m/s^2 the front stops at 40.6: at the platform, served. From x = 20 at
    # 10 m/s it stops at 78.6, 18.6 m past the platform's end (more than 3 m): missed.
    over = rule("bus_stop_service", drive(10.0, 1.0, x0=20.0), stops)
    assert over.valid and over.value == 0.0
    at_platform = rule("bus_stop_service", drive(8.0, 1.0), stops)
    assert at_platform.valid and at_platform.value == 1.0
    # Starting at the stop: served before "now"; stopping 5.8 m short of it (front at 34.2,
    # 8 m/s at 1.25 m/s^2) or far before it: never reached, not due.
    assert not rule("bus_stop_service", drive(8.0, 1.25), stops).valid
    assert not rule("bus_stop_service", drive(0.0, x0=45.0 - FRONT), stops).valid
    assert not rule(
        "bus_stop_service", drive(2.0, 1.0, x0=0.0), rules_input(stops=[(90, 100)])
    ).valid


# ---------------------------------------------------------------------------------------------
# passenger_comfort: |a_lon| <= 1.47 m/s^2 and |lon jerk| <= 2.94 m/s^3


def test_braking_that_nuplan_accepts_can_throw_a_standing_passenger():
    assert rule("passenger_comfort", drive(10.0), rules_input()).value == 1.0
    gentle = rule("passenger_comfort", drive(10.0, 1.0), rules_input())
    assert gentle.valid and gentle.value == 1.0, gentle.details
    hard = bus_rules(make_input(drive(12.0, 2.5), ROAD), rules_input())
    r = hard["passenger_comfort"]
    assert r.valid and r.value == 0.0 and not r.details["checks"]["lon_accel"]
    assert r.details["extremes"]["lon_accel"] == pytest.approx(2.5, abs=0.2)
    from dtccl.metrics.score import evaluate_run

    assert (
        evaluate_run(make_input(drive(12.0, 2.5), ROAD)).results["ego_is_comfortable"].value == 1.0
    )


def test_aggregate_rules_averages_where_each_rule_applies():
    red = lights((0, T, LIGHT_RED))
    runs = [
        bus_rules(make_input(drive(10.0), ROAD), rules_input(stop_s=[100.0], light=red)),
        bus_rules(
            make_input(drive(10.0, 1.0, x0=30.0), ROAD), rules_input(stop_s=[100.0], light=red)
        ),
        bus_rules(make_input(drive(10.0), ROAD), rules_input()),
    ]
    table = aggregate_rules(runs, groups=["a", "a", "b"])
    assert (
        table["mean"]["red_light_compliance"] == 0.5 and table["count"]["red_light_compliance"] == 2
    )
    assert set(table["mean"]) == set(BUS_RULE_NAMES)
    assert table["groups"]["b"]["mean"]["red_light_compliance"] is None


# ---------------------------------------------------------------------------------------------
# On a generated red-light scene: the expert stops for its yellow (placed where stopping takes
# 2.3-2.8 m/s^2); a bus that holds its speed from the yellow on runs it.


def test_a_generated_red_light_scene_the_expert_keeps_and_a_runner_breaks(corridor_scenarios):
    from dtccl.geometry import interpolate_polyline, project_to_polyline
    from dtccl.metrics.bus_rules import scenario_bus_rules
    from dtccl.metrics.inputs import MetricInput
    from dtccl.world.catalogue.networks import load_network

    sc = next(s for s in corridor_scenarios if s.kind == "red_light")
    road_map = load_network(sc.network)
    h = sc.history_steps
    expert = MetricInput.from_scenario(sc, road_map, sc.ego_log[h:])
    kept = scenario_bus_rules(sc, expert)["red_light_compliance"]
    assert kept.valid and kept.value == 1.0, kept.details
    # The runner drives as the expert did until the light turns yellow, then holds its speed.
    ref = sc.reference
    row = sc.light_lane_ids.index(ref.stop_light_lane[0])
    on = int(np.argmax(sc.light_states[row, h:] == LIGHT_YELLOW))
    assert on > 0
    runner = sc.ego_log[h:].copy()
    s0, _ = project_to_polyline(runner[on : on + 1, :2], ref.xy)
    v = float(runner[on, 3])
    assert v > 3.0
    s = s0[0] + v * np.arange(len(runner) - on) * sc.dt
    xy, yaw = interpolate_polyline(ref.xy, ref.s - ref.s[0], s)
    runner[on:, 0:2], runner[on:, 2], runner[on:, 3], runner[on:, 4] = xy, yaw, v, 0.0
    ran = scenario_bus_rules(sc, MetricInput.from_scenario(sc, road_map, runner))
    r = ran["red_light_compliance"]
    assert r.valid and r.value == 0.0
    (hit,) = r.details["violations"]
    assert hit["state"] == "red" or hit["stop_decel"] <= 3.0


def test_along_matches_the_exact_projection_on_a_curved_route():
    from dtccl.geometry import polyline_lengths, project_to_polyline

    a = np.arange(0.0, np.pi, 0.5 / 40.0)  # a 40 m radius arc sampled every 0.5 m
    xy = np.stack([40.0 * np.cos(a), 40.0 * np.sin(a)], 1)
    s = polyline_lengths(xy) + 7.0
    ri = RuleInput(xy, s, np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 2)),
                   np.zeros((0, 2)))  # fmt: skip
    rng = np.random.default_rng(1)
    pts = xy[rng.integers(5, len(xy) - 5, 100)] + rng.normal(0.0, 2.0, (100, 2))
    got_s, got_d = ri.along(pts)
    want_s, want_d = project_to_polyline(pts, xy)
    # Along the route within |d| x step / (2 R): ~3 cm for a point 5 m off a 40 m bend.
    np.testing.assert_allclose(got_s, want_s + 7.0, atol=0.05)
    np.testing.assert_allclose(got_d, want_d, atol=0.01)
