"""The scenario generator: determinism, shapes, and that every template carries its cue."""

from __future__ import annotations

import numpy as np
import pytest

from dtccl.generation.generator import ScenarioSpec, generate_scenarios, split_specs
from dtccl.geometry import box_corners, boxes_overlap
from dtccl.vehicle import BUS, footprint_corners
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW
from dtccl.world.routes.types import HOTSPOT_KINDS, NOMINAL, SCENARIO_KINDS
from dtccl.world.scenes.types import AGENT_PEDESTRIAN


def by_kind(scenarios):
    return {s.kind: s for s in scenarios}


def test_every_kind_is_generated_valid_and_tagged(corridor_scenarios):
    kinds = {s.kind for s in corridor_scenarios}
    assert kinds == set(SCENARIO_KINDS)
    for sc in corridor_scenarios:
        sc.validate()
        assert sc.num_frames == 171 and sc.history_steps == 20
        assert sc.tags["route"] == "corridor-main"
        assert (sc.place == "") == (sc.kind == NOMINAL)


def test_same_spec_same_scenario_and_other_seed_differs(corridor_specs, corridor_scenarios):
    specs = corridor_specs[1:3]
    again = generate_scenarios(specs)
    twice = generate_scenarios(specs)
    for a, b in zip(again, twice, strict=True):  # same specs, same batch: bit for bit
        np.testing.assert_array_equal(a.ego_log, b.ego_log)
        np.testing.assert_array_equal(a.agents.xy, b.agents.xy)
        np.testing.assert_array_equal(a.light_states, b.light_states)
    for a in again:  # in another batch (other padding): the same up to float round-off
        first = next(s for s in corridor_scenarios if s.id == a.id)
        np.testing.assert_allclose(a.ego_log, first.ego_log, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.agents.xy, first.agents.xy, rtol=0, atol=1e-9)
    spec = specs[0]
    other = generate_scenarios([ScenarioSpec(spec.route, spec.kind, spec.seed + 1, spec.place)])[0]
    assert other.agents.num_agents != again[0].agents.num_agents or not np.array_equal(
        other.agents.xy[:, 0], again[0].agents.xy[:, 0]
    )


def test_split_specs_is_deterministic_and_checks_its_split():
    a = split_specs("hotspot", 12, seed=3, routes=["corridor-main"])
    b = split_specs("hotspot", 12, seed=3, routes=["corridor-main"])
    assert a == b
    assert {s.kind for s in a} == set(HOTSPOT_KINDS)  # the corridor has every hotspot
    with pytest.raises(ValueError, match="unknown split"):
        split_specs("rush_hour", 3, seed=0)


def test_nothing_starts_on_the_bus(corridor_scenarios):
    for sc in corridor_scenarios:
        bus = footprint_corners(sc.ego_log[0], BUS)
        ag = sc.agents
        v = ag.valid[:, 0]
        boxes = box_corners(
            ag.xy[v, 0, 0], ag.xy[v, 0, 1], ag.yaw[v, 0], ag.size[v, 0], ag.size[v, 1]
        )
        assert not boxes_overlap(bus[None], boxes).any(), sc.id


def test_red_light_template_turns_the_signal_after_now(corridor_scenarios):
    sc = by_kind(corridor_scenarios)["red_light"]
    ref = sc.reference
    h = sc.history_steps
    # The route's signal ahead is green at "now", turns yellow after it and red to the end
    # (the exact moment, the bus's stopping distance, is tested in test_templates.py) ...
    ahead = [k for k, s in enumerate(ref.stop_s) if s > ref.s[0] + 25 and ref.stop_light_lane[k]]
    rows = [sc.light_lane_ids.index(ref.stop_light_lane[k]) for k in ahead]
    turned = [
        r
        for r in rows
        if (sc.light_states[r, : h + 1] == LIGHT_GREEN).all()
        and (sc.light_states[r, -40:] == LIGHT_RED).all()
        and (sc.light_states[r] == LIGHT_YELLOW).any()
    ]
    assert turned
    # ... and the expert stops for it: the bus ends at rest, before the line.
    assert sc.ego_log[-1, 3] < 0.2


def test_dense_crossing_has_many_pedestrians(corridor_scenarios):
    sc = by_kind(corridor_scenarios)["dense_crossing"]
    assert (sc.agents.kind == AGENT_PEDESTRIAN).sum() >= 6


def test_slow_lead_and_cut_in_agents_exist(corridor_scenarios):
    kinds = by_kind(corridor_scenarios)
    lead = kinds["slow_lead_guardrail"]
    i = [k for k, aid in enumerate(lead.agents.ids) if aid.startswith("lead")]
    assert i and lead.behavior.desired_speed[i[0]] < 4.5
    assert lead.reference.guardrail_right.any()
    cut = kinds["cut_in"]
    assert any(aid.startswith("cut_in") for aid in cut.agents.ids)


def test_bus_stop_departure_stands_still_through_the_history(corridor_scenarios):
    sc = by_kind(corridor_scenarios)["bus_stop_departure"]
    h = sc.history_steps
    assert np.all(sc.ego_log[: h + 1, 3] == 0.0)
    # ... and then it leaves (behind the car that pulled in, which slows to 0-2 m/s).
    assert np.linalg.norm(sc.ego_log[-1, :2] - sc.ego_log[h, :2]) > 5.0
