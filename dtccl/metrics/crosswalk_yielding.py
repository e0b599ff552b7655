"""``crosswalk_yielding``: the bus does not drive onto a crosswalk while a pedestrian is on
it in the bus's way (beside nuPlan's score, not in it: ``bus_rules``).

A crosswalk is the route's extent ``[a, b]`` (``RuleInput.crosswalk_s``); the bus enters it at
the first frame its front bumper is past ``a``. A pedestrian is in the way when, at that
frame, it is valid, inside the extent widened by ``crosswalk_margin`` along the route, and
within ``crosswalk_lateral`` m of the route's centre line (a pedestrian who steps out after
the bus is on the crosswalk is not the bus's failure to yield). Value 1 when the bus entered
no crosswalk with someone in its way, else 0; invalid when it enters none.
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.bus_rule_inputs import CROSSWALK_YIELDING, BusRuleThresholds, RuleInput, front_s
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.world.scenes.types import AGENT_PEDESTRIAN


def crosswalk_yielding(inp: MetricInput, rules: RuleInput, th: BusRuleThresholds) -> MetricResult:
    front = front_s(inp, rules)
    peds = np.nonzero(inp.agent_kind == AGENT_PEDESTRIAN)[0]
    entered, violations = 0, []
    for a, b in rules.crosswalk_s:
        inside = np.nonzero((front[:-1] <= a) & (front[1:] > a))[0]
        if not len(inside):
            continue
        f = int(inside[0]) + 1
        entered += 1
        here = peds[inp.agent_valid[peds, f]] if len(peds) else peds
        if not len(here):
            continue
        s, d = rules.along(inp.agent_xy[here, f])
        lo, hi = a - th.crosswalk_margin, b + th.crosswalk_margin
        in_way = (s >= lo) & (s <= hi) & (np.abs(d) <= th.crosswalk_lateral)
        if in_way.any():
            violations.append(
                {"crosswalk_s": [float(a), float(b)], "frame": f, "pedestrians": int(in_way.sum())}
            )
    if not entered:
        return MetricResult(CROSSWALK_YIELDING, 1.0, False, {"reason": "no crosswalk entered"})
    return MetricResult(
        CROSSWALK_YIELDING,
        0.0 if violations else 1.0,
        True,
        {"crosswalks": entered, "violations": violations},
    )
