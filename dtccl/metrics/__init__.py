"""nuPlan-style closed-loop metrics and the composite score (shared/ANCHORS.md §2).

One small module per metric, each a pure function ``metric(inp, ctx, th) -> MetricResult``
of a run (``MetricInput``), its precomputed map context (``EgoMapContext``) and the
thresholds (``MetricThresholds``). ``evaluate_run`` scores one run; ``aggregate`` many.
See docs/METRICS.md for the definitions and our choices.
"""

from dtccl.metrics.config import (
    DEFAULT,
    DEFAULT_THRESHOLDS,
    METRIC_NAMES,
    SCORE,
    MetricThresholds,
    ScoreConfig,
)
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext, MapIndex, build_context, map_index
from dtccl.metrics.score import (
    METRICS,
    PAPER_COLUMNS,
    ScenarioScore,
    aggregate,
    combine,
    evaluate_run,
    paper_row,
    to_percent,
)

__all__ = [
    "DEFAULT",
    "DEFAULT_THRESHOLDS",
    "METRICS",
    "METRIC_NAMES",
    "PAPER_COLUMNS",
    "SCORE",
    "EgoMapContext",
    "MapIndex",
    "MetricInput",
    "MetricResult",
    "MetricThresholds",
    "ScenarioScore",
    "ScoreConfig",
    "aggregate",
    "build_context",
    "combine",
    "evaluate_run",
    "map_index",
    "paper_row",
    "to_percent",
]
