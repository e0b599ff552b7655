"""``ego_is_making_progress``: multiplier 0 / 1.

1 if ``ego_progress_along_expert_route``'s ratio (with its ``progress_floor`` on both progresses, so
that a standing expert never fails the ego) is >= ``min_progress_ratio``, else 0.
"""

from __future__ import annotations

from dtccl.metrics.config import DEFAULT_THRESHOLDS, EGO_IS_MAKING_PROGRESS, MetricThresholds
from dtccl.metrics.ego_progress_along_expert_route import ego_progress_along_expert_route
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext


def ego_is_making_progress(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """1 if the progress ratio is at least ``th.min_progress_ratio``."""
    ratio = ego_progress_along_expert_route(inp, ctx, th)
    return MetricResult(
        EGO_IS_MAKING_PROGRESS,
        1.0 if ratio.value >= th.min_progress_ratio else 0.0,
        True,
        {"progress_ratio": ratio.value, **ratio.details},
    )
