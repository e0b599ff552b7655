"""``red_light_compliance``: the bus does not cross a signalled stop line on red, nor on a
yellow it could have stopped for (beside nuPlan's score, not in it: ``bus_rules``).

The bus crosses the line at the frame ``f`` its front bumper gets ``line_tolerance``
past it (route arc lengths, ``front_s``): a bus that stopped with its bumper just over the line
has not entered the junction (the expert stops within that; ``tests/world/test_templates.py``).
On red:
a violation. On yellow: the yellow's onset is the first frame of the yellow run that holds
``f`` (frame 0 if it was yellow from the start); stopping before the line from the onset
would have taken ``v^2 / (2 d)`` (``d``: front to line at the onset); at most
``dilemma_decel``: the bus could have stopped, a violation; more: the dilemma
zone, allowed. Value 1 with no violation, else 0; invalid when no signalled line lies ahead
within reach (the front never gets within ``approach_margin`` m of one).
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.bus_rule_inputs import (
    RED_LIGHT_COMPLIANCE,
    BusRuleThresholds,
    RuleInput,
    front_s,
    speed,
)
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.world.map.types import LIGHT_RED, LIGHT_YELLOW


def red_light_compliance(inp: MetricInput, rules: RuleInput, th: BusRuleThresholds) -> MetricResult:
    front = front_s(inp, rules)
    v = speed(inp)
    seen, violations = 0, []
    for line, row in zip(rules.stop_s, rules.stop_light_row, strict=True):
        if row < 0 or line <= front[0] or front.max() < line - th.approach_margin:
            continue
        seen += 1
        past = line + th.line_tolerance
        crossed = np.nonzero((front[:-1] < past) & (front[1:] >= past))[0]
        if not len(crossed):
            continue  # held before it
        f = int(crossed[0]) + 1
        state = int(rules.light_states[row, f])
        if state == LIGHT_RED:
            violations.append({"line_s": float(line), "frame": f, "state": "red"})
        elif state == LIGHT_YELLOW:
            run = rules.light_states[row, : f + 1] != LIGHT_YELLOW
            onset = int(np.nonzero(run)[0][-1]) + 1 if run.any() else 0
            d = float(line - front[onset])
            need = float(v[onset] ** 2 / (2.0 * max(d, 0.1)))
            if need <= th.dilemma_decel:
                violations.append(
                    {"line_s": float(line), "frame": f, "state": "yellow", "stop_decel": need}
                )
    if not seen:
        return MetricResult(RED_LIGHT_COMPLIANCE, 1.0, False, {"reason": "no signal on the way"})
    return MetricResult(
        RED_LIGHT_COMPLIANCE,
        0.0 if violations else 1.0,
        True,
        {"signals": seen, "violations": violations},
    )
