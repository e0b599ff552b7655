"""``passenger_comfort``: longitudinal acceleration and jerk within the bounds for standing
passengers (beside nuPlan's score, not in it: ``bus_rules``).

The signals are ``ego_is_comfortable``'s (``comfort_signals``: the footprint centre's
longitudinal acceleration and its jerk, Savitzky-Golay filtered as nuPlan filters them);
the bounds are ``BusRuleThresholds.max_abs_lon_accel`` and
``max_abs_lon_jerk``, each with its source there. Lateral acceleration is not
checked: no cited bound for standing bus passengers yet. Value 1 only if both hold at every
frame, else 0; ``details["fraction_within"]`` is the share of frames where both hold.
Invalid for runs of fewer than 4 frames.
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.bus_rule_inputs import PASSENGER_COMFORT, BusRuleThresholds, RuleInput
from dtccl.metrics.ego_is_comfortable import MIN_FRAMES, comfort_signals
from dtccl.metrics.inputs import MetricInput, MetricResult


def passenger_comfort(inp: MetricInput, rules: RuleInput, th: BusRuleThresholds) -> MetricResult:
    if inp.num_frames < MIN_FRAMES:
        return MetricResult(PASSENGER_COMFORT, 0.0, False, {"reason": "too few frames"})
    s = comfort_signals(inp)
    accel_ok = np.abs(s["lon_accel"]) <= th.max_abs_lon_accel
    jerk_ok = np.abs(s["lon_jerk"]) <= th.max_abs_lon_jerk
    both = accel_ok & jerk_ok
    return MetricResult(
        PASSENGER_COMFORT,
        1.0 if both.all() else 0.0,
        True,
        {
            "checks": {"lon_accel": bool(accel_ok.all()), "lon_jerk": bool(jerk_ok.all())},
            "extremes": {
                "lon_accel": float(np.abs(s["lon_accel"]).max()),
                "lon_jerk": float(np.abs(s["lon_jerk"]).max()),
            },
            "fraction_within": float(both.mean()),
        },
    )
