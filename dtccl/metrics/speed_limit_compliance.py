"""``speed_limit_compliance``: weight 4.

``overspeed_t = max(0, |v_t| - limit_t)`` with ``limit_t`` the speed limit of the current lane
(``EgoMapContext.speed_limit``; frames on no lane, or on a lane without a limit, add 0).

    value = max(0, 1 - sum_t(overspeed_t) * dt / (max_overspeed * duration))

with ``max_overspeed`` (``MetricThresholds``) and ``duration = (T - 1) * dt``. Invalid for a
one-frame run (duration 0).
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.config import DEFAULT_THRESHOLDS, SPEED_LIMIT_COMPLIANCE, MetricThresholds
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext
from dtccl.world.scenes.types import EGO_V


def speed_limit_compliance(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """Time-integrated overspeed relative to ``th.max_overspeed`` over the whole run."""
    has_limit = np.isfinite(ctx.speed_limit)
    limit = np.where(has_limit, ctx.speed_limit, np.inf)
    over = np.maximum(0.0, np.abs(inp.ego_states[:, EGO_V]) - limit)  # (T,)
    integral = float(np.sum(over) * inp.dt)
    details = {
        "overspeed_integral": integral,
        "max_overspeed": float(over.max()),
        "frames_over_limit": int(np.count_nonzero(over > 0)),
        "frames_without_limit": int(np.count_nonzero(~has_limit)),
    }
    if inp.duration <= 0:
        return MetricResult(SPEED_LIMIT_COMPLIANCE, 1.0, False, {**details, "reason": "T < 2"})
    value = max(0.0, 1.0 - integral / (th.max_overspeed * inp.duration))
    return MetricResult(SPEED_LIMIT_COMPLIANCE, value, True, details)
