"""``ego_progress_along_expert_route``: weight 5.

Ego and expert footprint centres are projected onto the expert's driven path (its footprint
centres, extended straight at both ends; ``EgoMapContext.ego_progress`` /
``expert_progress``). With ``E = ego progress`` and ``X = expert progress`` at the last frame
(metres from frame 0) and ``f = progress_floor`` (nuPlan's ``score_progress_threshold``):

    ratio = 0                                  if E < -f
    ratio = min(1, max(E, f) / max(X, f))      otherwise

So an expert that hardly moves (``X < f``) makes any ego with ``E >= -f`` score 1.
"""

from __future__ import annotations

from dtccl.metrics.config import (
    DEFAULT_THRESHOLDS,
    EGO_PROGRESS_ALONG_EXPERT_ROUTE,
    MetricThresholds,
)
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext


def progress_ratio(ego: float, expert: float, floor: float) -> float:
    """0 if ``ego < -floor``, else ``min(1, max(ego, floor) / max(expert, floor))``."""
    if ego < -floor:
        return 0.0
    return min(1.0, max(ego, floor) / max(expert, floor))


def ego_progress_along_expert_route(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """Ego progress over expert progress along the expert's path (see the module docstring)."""
    ego, expert = float(ctx.ego_progress[-1]), float(ctx.expert_progress[-1])
    return MetricResult(
        EGO_PROGRESS_ALONG_EXPERT_ROUTE,
        progress_ratio(ego, expert, th.progress_floor),
        True,
        {"ego_progress": ego, "expert_progress": expert},
    )
