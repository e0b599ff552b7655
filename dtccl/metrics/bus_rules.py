"""The rules a bus must keep, scored beside nuPlan's composite (never inside it).

nuPlan's score has no traffic-light term: a bus that runs a red light scores 100 where it
hits nothing (shared/ANCHORS.md §6: the CARLA leaderboard penalises red lights and stop
signs; nuPlan does not). These metrics are reported as their own columns:

- ``red_light_compliance`` (``red_light_compliance.py``): no crossing of a signalled stop
  line on red, nor on a yellow the bus could have stopped for (the dilemma-zone rule);
- ``crosswalk_yielding`` (``crosswalk_yielding.py``): never on a crosswalk while a
  pedestrian is on it in the bus's way;
- ``bus_stop_service`` (``bus_stop_service.py``): the bus stands at each stop the trip
  serves, within a set distance of the platform;
- ``passenger_comfort`` (``passenger_comfort.py``): longitudinal acceleration and jerk
  within the bounds for standing passengers (tighter than nuPlan's, each with its source).

``bus_rules(inp, rules)`` is the one pure function: ``MetricInput`` (the run) and a
``RuleInput`` (what the scenario says of signals, crosswalks and stops along the route, from
"now" on; ``RuleInput.from_scenario``) -> ``{name: MetricResult}``. A rule that does not
apply to the run (no signal on the way, no stop served) is invalid and left out of means.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from typing import Any

from dtccl.metrics.bus_rule_inputs import (
    BUS_RULE_NAMES,
    BUS_STOP_SERVICE,
    CROSSWALK_YIELDING,
    DEFAULT_RULES,
    PASSENGER_COMFORT,
    RED_LIGHT_COMPLIANCE,
    BusRuleThresholds,
    RuleInput,
    front_s,
)
from dtccl.metrics.bus_stop_service import bus_stop_service
from dtccl.metrics.crosswalk_yielding import crosswalk_yielding
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.passenger_comfort import passenger_comfort
from dtccl.metrics.red_light_compliance import red_light_compliance
from dtccl.world.scenes.types import Scenario


def bus_rules(
    inp: MetricInput, rules: RuleInput, th: BusRuleThresholds = DEFAULT_RULES
) -> dict[str, MetricResult]:
    """Every bus rule of run ``inp`` (see the module docstring)."""
    return {
        RED_LIGHT_COMPLIANCE: red_light_compliance(inp, rules, th),
        CROSSWALK_YIELDING: crosswalk_yielding(inp, rules, th),
        BUS_STOP_SERVICE: bus_stop_service(inp, rules, th),
        PASSENGER_COMFORT: passenger_comfort(inp, rules, th),
    }


def bus_rule_values(results: Mapping[str, MetricResult]) -> dict[str, float]:
    """``{rule: value}`` of the valid results."""
    return {n: r.value for n, r in results.items() if r.valid}


def scenario_bus_rules(
    scenario: Scenario, inp: MetricInput, th: BusRuleThresholds = DEFAULT_RULES
) -> dict[str, MetricResult]:
    """``bus_rules`` of a run of ``scenario`` (the ``RuleInput`` built from it)."""
    return bus_rules(inp, RuleInput.from_scenario(scenario, inp.num_frames), th)


def aggregate_rules(
    results: Sequence[Mapping[str, MetricResult]], groups: Sequence[Hashable] | None = None
) -> dict[str, object]:
    """Means of each rule over the runs where it applies, overall and per group: the shape of
    ``score.aggregate`` (``num_scenarios``, ``mean``, ``count``, ``groups``), without a score."""
    from dtccl.metrics.score import ScenarioScore, aggregate

    out = aggregate([ScenarioScore(dict(r), 0.0, False) for r in results], groups)

    def strip(table: dict[str, Any]) -> dict[str, Any]:
        return {
            **table,
            "mean": {k: v for k, v in table["mean"].items() if k in BUS_RULE_NAMES},
            "count": {k: v for k, v in table["count"].items() if k in BUS_RULE_NAMES},
        }

    raw_groups: dict = out.pop("groups")  # type: ignore[assignment]
    groups_out = {g: strip(t) for g, t in raw_groups.items()}
    return {**strip(out), "groups": groups_out}


__all__ = [
    "BUS_RULE_NAMES",
    "DEFAULT_RULES",
    "BusRuleThresholds",
    "RuleInput",
    "aggregate_rules",
    "bus_rule_values",
    "bus_rules",
    "front_s",
    "scenario_bus_rules",
]
