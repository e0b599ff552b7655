"""``drivable_area_compliance``: multiplier 0 / 1.

0 if at any frame some footprint corner lies ``max_drivable_violation`` or more outside
the drivable area (the union of lane, connector and junction polygons, distances from
``RoadMap.distance_outside_drivable``); 1 otherwise.
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics.config import DEFAULT_THRESHOLDS, DRIVABLE_AREA_COMPLIANCE, MetricThresholds
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext


def drivable_area_compliance(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """1 unless a footprint corner is ``th.max_drivable_violation`` or more outside the drivable
    area at some frame."""
    worst = ctx.corner_outside.max(axis=1)  # (T,)
    bad = np.nonzero(worst >= th.max_drivable_violation)[0]
    return MetricResult(
        DRIVABLE_AREA_COMPLIANCE,
        0.0 if len(bad) else 1.0,
        True,
        {
            "max_corner_outside": float(worst.max()),
            "first_violation_frame": int(bad[0]) if len(bad) else None,
            "frames_outside": int(np.count_nonzero(worst > 0.0)),
        },
    )
