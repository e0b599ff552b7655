"""``bus_stop_service``: the bus stands at each stop the trip serves, within a set distance
of the platform (beside nuPlan's score, not in it: ``bus_rules``).

The stops are the route's (``RuleInput.bus_stop_s``: the platform's extent along the route;
the route serves every stop on it). A stop is due when the bus's front, behind the platform
at "now", reaches it during the run (a bus that starts at a stop has served it before "now";
one held up before it never got there). The run serves it when it stands there: speed below
``stop_speed`` with the front bumper within ``platform_distance`` m of the platform's extent.
Value: the fraction of due stops served; invalid when none is due. (The expert and the
generated scenes do not call at stops yet: every stop the bus passes counts as missed.)
"""

from __future__ import annotations

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.metrics.bus_rule_inputs import BUS_STOP_SERVICE, BusRuleThresholds, RuleInput, front_s
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.world.scenes.types import EGO_V


def _stands_at(
    front: FloatArray, v: FloatArray, a: float, b: float, th: BusRuleThresholds
) -> np.ndarray:
    near = (front >= a - th.platform_distance) & (front <= b + th.platform_distance)
    return near & (v < th.stop_speed)


def bus_stop_service(inp: MetricInput, rules: RuleInput, th: BusRuleThresholds) -> MetricResult:
    front = front_s(inp, rules)
    v = inp.ego_states[:, EGO_V]
    due, served = [], []
    for a, b in rules.bus_stop_s:
        if front[0] >= a or front.max() < a - th.platform_distance:
            continue
        due.append([float(a), float(b)])
        served.append(bool(_stands_at(front, v, float(a), float(b), th).any()))
    if not due:
        return MetricResult(BUS_STOP_SERVICE, 1.0, False, {"reason": "no stop reached"})
    return MetricResult(
        BUS_STOP_SERVICE,
        float(np.mean(served)),
        True,
        {"stops": due, "served": served},
    )
