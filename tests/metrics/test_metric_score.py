"""Composite score, aggregation, config checks, and a realistic-size sanity / timing run."""

from __future__ import annotations

import time

import numpy as np
import pytest
from metric_scenes import DT, agent, constant_speed, grid_map, make_input, two_lane_road

from dtccl.metrics import (
    DEFAULT,
    METRIC_NAMES,
    SCORE,
    MetricInput,
    MetricResult,
    MetricThresholds,
    ScoreConfig,
    aggregate,
    combine,
    evaluate_run,
    paper_row,
    to_percent,
)
from dtccl.world.scenes.types import AGENT_BICYCLE, AGENT_PEDESTRIAN, AGENT_STATIC, AGENT_VEHICLE


def test_composite_score_known_value():
    # Expert: 10 m/s for 10 s (101 frames) in L0 (limit 10). Ego: 11 m/s, same lane, no agents.
    # Multipliers all 1 (no collision, on the road, forwards, progress 110 / 100 -> ratio 1).
    # progress 1, TTC 1 (no tracks), comfort 1 (constant speed, straight),
    # speed = 1 - (101 * 1 * 0.1) / (2.23 * 10) = 1 - 10.1 / 22.3.
    # score = 1 * (5 * 1 + 5 * 1 + 4 * speed + 2 * 1) / (5 + 5 + 4 + 2).
    speed = 1.0 - 10.1 / 22.3
    want = (5 + 5 + 4 * speed + 2) / 16
    inp = make_input(constant_speed(101, 11.0), two_lane_road(), expert=constant_speed(101, 10.0))
    s = evaluate_run(inp)
    assert s.valid
    assert s.results["speed_limit_compliance"].value == pytest.approx(speed)
    for name in METRIC_NAMES:
        if name != "speed_limit_compliance":
            assert s.results[name].value == 1.0, name
    assert s.score == pytest.approx(want)
    assert s.score == pytest.approx(0.886771300, abs=1e-9)
    assert set(s.as_dict()["metrics"]) == set(METRIC_NAMES)


def _r(name, value, valid=True):
    return MetricResult(name, value, valid)


def _results(**over):
    base = {n: 1.0 for n in METRIC_NAMES}
    base.update(over)
    return {n: _r(n, v) for n, v in base.items()}


def test_combine_formula():
    # multipliers 0.5 (one cone) * 1 * 0.5 (direction) * 1; weighted
    # (5 * 0.6 + 5 * 0 + 4 * 0.9 + 2 * 1) / 16 = (3 + 0 + 3.6 + 2) / 16 = 0.5375 -> 0.134375.
    res = _results(
        no_ego_at_fault_collisions=0.5,
        driving_direction_compliance=0.5,
        ego_progress_along_expert_route=0.6,
        time_to_collision_within_bound=0.0,
        speed_limit_compliance=0.9,
    )
    assert combine(res).score == pytest.approx(0.25 * 8.6 / 16)


def test_combine_leaves_invalid_metrics_out():
    # comfort invalid: (5 * 0.6 + 5 * 1 + 4 * 1) / 14 = 12 / 14; an invalid multiplier is 1.
    res = _results(ego_progress_along_expert_route=0.6)
    res["ego_is_comfortable"] = _r("ego_is_comfortable", 0.0, valid=False)
    res["drivable_area_compliance"] = _r("drivable_area_compliance", 0.0, valid=False)
    s = combine(res)
    assert s.valid and s.score == pytest.approx(12 / 14)
    assert "ego_is_comfortable" not in s.values()
    for name, _ in DEFAULT.weights:
        res[name] = _r(name, 1.0, valid=False)
    assert not combine(res).valid


def test_aggregate_means_groups_and_percent():
    a = combine(_results(ego_progress_along_expert_route=0.5))  # score (2.5 + 11) / 16
    b = combine(_results(no_ego_at_fault_collisions=0.0))  # score 0
    c = combine(_results())  # score 1
    c.results["ego_is_comfortable"] = _r("ego_is_comfortable", 0.0, valid=False)
    agg = aggregate([a, b, c], groups=["nominal", "cut_in", "nominal"])
    assert agg["num_scenarios"] == 3
    assert agg["mean"][SCORE] == pytest.approx((13.5 / 16 + 0 + 1) / 3)
    assert agg["mean"]["no_ego_at_fault_collisions"] == pytest.approx(2 / 3)
    assert agg["count"]["ego_is_comfortable"] == 2  # the invalid one is left out
    assert agg["groups"]["nominal"]["mean"]["ego_progress_along_expert_route"] == 0.75
    assert agg["groups"]["cut_in"]["num_scenarios"] == 1
    pct = to_percent(agg["mean"])
    assert pct["no_ego_at_fault_collisions"] == 66.67
    row = paper_row(agg["mean"])
    assert list(row) == [
        "Score",
        "Collisions",
        "Drivable",
        "Direction",
        "TTC",
        "Comfort",
        "Speed",
        "Progress",
    ]
    assert row["Progress"] == pytest.approx(100 * 2.5 / 3, abs=0.01)
    with pytest.raises(ValueError, match="group labels"):
        aggregate([a], groups=["x", "y"])


def test_config_checks_itself():
    with pytest.raises(ValueError, match="unknown metric"):
        ScoreConfig(weights=(("ego_is_fast", 1.0),))
    with pytest.raises(ValueError, match="weight"):
        ScoreConfig(weights=(("ego_is_comfortable", 0.0),))
    with pytest.raises(ValueError, match="ttc_horizon"):
        MetricThresholds(ttc_horizon=0.0)
    with pytest.raises(ValueError, match="accel_poly"):
        MetricThresholds(accel_window=2)
    assert DEFAULT.weight_map == {
        "ego_progress_along_expert_route": 5.0,
        "time_to_collision_within_bound": 5.0,
        "speed_limit_compliance": 4.0,
        "ego_is_comfortable": 2.0,
    }


def test_input_validates_shapes():
    ego = constant_speed(10, 5.0)
    with pytest.raises(ValueError, match="expert_states"):
        MetricInput(
            ego_states=ego,
            expert_states=ego[:5],
            agent_xy=np.zeros((0, 10, 2)),
            agent_yaw=np.zeros((0, 10)),
            agent_speed=np.zeros((0, 10)),
            agent_valid=np.zeros((0, 10), bool),
            agent_size=np.zeros((0, 2)),
            agent_kind=np.zeros(0, int),
            road_map=two_lane_road(),
        )


def test_from_scenario_runs(tiny_map, tiny_scenario):
    ego = tiny_scenario.ego_log[tiny_scenario.history_steps :]
    inp = MetricInput.from_scenario(tiny_scenario, tiny_map, ego)
    s = evaluate_run(inp)
    assert inp.num_frames == 151 and inp.num_agents == 3
    assert s.valid and 0.0 <= s.score <= 1.0
    # The ego follows its own log: the progress ratio is 1.
    assert s.results["ego_progress_along_expert_route"].value == 1.0


def test_realistic_run_is_scored_and_timed():
    # A grid town (10 x 10 junctions, 3 lanes each way: 2,280 lanes and connectors). The bus
    # drives 150 frames east at 10 m/s along the rightmost lane (y = -1.75), with a gentle
    # lateral wave, through a junction; 30 agents of all kinds around it.
    m = grid_map(n=10, block=150.0, lanes_per_dir=3)
    t_n = 151
    t = np.arange(t_n) * DT
    y = -1.75 + 0.4 * np.sin(0.5 * t)
    yaw = np.arctan2(0.2 * np.cos(0.5 * t), 10.0)
    ego = np.zeros((t_n, 6))
    ego[:, 0], ego[:, 1], ego[:, 2], ego[:, 3] = 20.0 + 10.0 * t, y, yaw, 10.0
    expert = constant_speed(t_n, 10.5, x0=20.0, y=-1.75)
    rng = np.random.default_rng(0)
    kinds = [AGENT_VEHICLE] * 20 + [AGENT_PEDESTRIAN] * 5 + [AGENT_BICYCLE] * 3 + [AGENT_STATIC] * 2
    agents = []
    for k in kinds:
        x0 = rng.uniform(0.0, 200.0)
        lane_y = rng.choice([-8.75, -5.25, 5.25, 8.75])
        sp = {AGENT_VEHICLE: 9.0, AGENT_PEDESTRIAN: 1.3, AGENT_BICYCLE: 4.0}.get(k, 0.0)
        heading = 0.0 if lane_y < 0 else np.pi
        g = agent(t_n, x0 + np.cos(heading) * sp * t, lane_y, yaw=heading, speed=sp, kind=k)
        if k != AGENT_VEHICLE:
            g["size"] = np.array([0.6, 0.6])
        g["valid"][: rng.integers(0, 30)] = False
        g["xy"][~g["valid"]] = np.nan
        agents.append(g)
    inp = make_input(ego, m, expert=expert, agents=agents)

    t0 = time.perf_counter()
    first = evaluate_run(inp)  # includes building the map's index
    t1 = time.perf_counter()
    n = 5
    for _ in range(n):
        s = evaluate_run(inp)
    t2 = time.perf_counter()
    per_run_ms = (t2 - t1) / n * 1e3
    print(
        f"\nmetrics: {len(m.lanes)} lanes, {t_n} frames, {len(agents)} agents: "
        f"first run (with map index) {1e3 * (t1 - t0):.1f} ms, then {per_run_ms:.1f} ms/run"
    )
    assert s.score == first.score
    assert s.valid and all(r.valid for r in s.results.values())
    assert 0.0 <= s.score <= 1.0
    assert s.results["no_ego_at_fault_collisions"].value == 1.0
    assert s.results["drivable_area_compliance"].value == 1.0
    assert s.results["driving_direction_compliance"].value == 1.0
    assert s.results["ego_progress_along_expert_route"].value == pytest.approx(10 / 10.5, abs=1e-3)


def _result(name: str, value: float, valid: bool = True) -> MetricResult:
    return MetricResult(name, value, valid, {"why": name})


def test_a_score_document_has_every_metric_with_its_value_validity_and_details():
    inp = make_input(constant_speed(30, 10.0), two_lane_road())
    s = evaluate_run(inp)
    doc = s.as_dict()
    assert set(doc) == {SCORE, "valid", "metrics"} and doc["valid"] is True
    assert doc[SCORE] == s.score
    for name, r in s.results.items():
        assert doc["metrics"][name] == {"value": r.value, "valid": r.valid, "details": r.details}


def test_a_run_with_no_valid_weighted_metric_scores_zero_and_is_invalid():
    results = {n: _result(n, 1.0, valid=False) for n in METRIC_NAMES}
    s = combine(results)
    assert (s.score, s.valid) == (0.0, False) and s.results == results
    ok = combine({n: _result(n, 1.0) for n in METRIC_NAMES})
    assert (ok.score, ok.valid) == (1.0, True)


def test_evaluate_run_uses_the_thresholds_and_weights_it_is_given():
    from dataclasses import replace

    # 11 m/s on a 10 m/s lane: speed compliance 1 - 10.1 / 22.3 by default; with a 20 m/s
    # allowance it is 1 - 10.1 / (20 * 10).
    inp = make_input(constant_speed(101, 11.0), two_lane_road(), expert=constant_speed(101, 10.0))
    loose = replace(DEFAULT, thresholds=MetricThresholds(max_overspeed=20.0))
    s = evaluate_run(inp, config=loose)
    assert s.results["speed_limit_compliance"].value == pytest.approx(1 - 10.1 / 200.0)
    # Only the speed weight: the score is that metric's value.
    only_speed = replace(DEFAULT, weights=(("speed_limit_compliance", 1.0),))
    assert evaluate_run(inp, config=only_speed).score == pytest.approx(1 - 10.1 / 22.3)


def test_aggregate_gives_none_for_a_metric_valid_nowhere_and_groups_by_label():
    a = combine({n: _result(n, 1.0) for n in METRIC_NAMES})
    b = combine({n: _result(n, 0.5, valid=(n != "speed_limit_compliance")) for n in METRIC_NAMES})
    out = aggregate([a, b], groups=["x", "y"])
    assert out["groups"]["y"]["mean"]["speed_limit_compliance"] is None
    assert out["groups"]["x"]["mean"]["speed_limit_compliance"] == 1.0
    assert (
        out["mean"]["speed_limit_compliance"] == 1.0 and out["count"]["speed_limit_compliance"] == 1
    )
    assert to_percent({"a": None, "b": 0.123456}) == {"a": None, "b": 12.35}
    assert to_percent({"b": 0.123456}, 3) == {"b": 12.346}
    row = paper_row({SCORE: 0.123456})
    assert list(row.values()).count(12.35) == 1
    assert list(paper_row({SCORE: 0.123456}, 3).values()).count(12.346) == 1
