"""``driving_direction_compliance``: multiplier 0 / 0.5 / 1.

Per-frame progress along the current lane: ``p_t = (c_t - c_{t-1}) . u_t`` where ``c`` is the
footprint centre and ``u_t`` the unit heading of the current lane at the centre's foot point
(``EgoMapContext.lane_heading``); ``p_0 = 0`` and ``p_t = 0`` where the ego is on no lane.
Window sums ``P_t = sum(p_{t-n+1} .. p_t)`` with ``n = round(direction_window_s / dt)``
(shorter at the start of the run). ``m = |min(0, min_t P_t)|``: ``m < direction_compliance``
-> 1, ``m < direction_violation`` -> 0.5, else 0.
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.config import DEFAULT_THRESHOLDS, DRIVING_DIRECTION_COMPLIANCE, MetricThresholds
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext


def lane_progress(ctx: EgoMapContext) -> np.ndarray:
    """Per-frame displacement ``(T,)`` of the footprint centre along the current lane."""
    step = np.diff(ctx.center_xy, axis=0, prepend=ctx.center_xy[:1])  # (T, 2), row 0 = 0
    h = np.where(np.isnan(ctx.lane_heading), 0.0, ctx.lane_heading)
    p = step[:, 0] * np.cos(h) + step[:, 1] * np.sin(h)
    return np.where(ctx.current_lane >= 0, p, 0.0)


def driving_direction_compliance(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """Score the worst ``direction_window_s`` of driving against the lane direction (see the
    module docstring)."""
    p = lane_progress(ctx)
    n = max(1, round(th.direction_window_s / inp.dt))
    c = np.concatenate([[0.0], np.cumsum(p)])
    window = c[1:] - c[np.maximum(np.arange(1, len(c)) - n, 0)]  # (T,) sum of last n steps
    m = abs(min(0.0, float(window.min())))
    if m < th.direction_compliance:
        value = 1.0
    elif m < th.direction_violation:
        value = 0.5
    else:
        value = 0.0
    return MetricResult(
        DRIVING_DIRECTION_COMPLIANCE,
        value,
        True,
        {
            "max_backward_progress": m,
            "window_steps": n,
            "worst_frame": int(np.argmin(window)),
            "frames_off_lane": int(np.count_nonzero(ctx.current_lane < 0)),
        },
    )
