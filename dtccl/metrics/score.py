"""The nuPlan closed-loop scenario score, and aggregation over many scenarios.

``score = prod(multipliers) * sum(w_i * s_i) / sum(w_i)`` with the metrics and weights of a
``ScoreConfig`` (default: multipliers no_ego_at_fault_collisions, drivable_area_compliance,
driving_direction_compliance, ego_is_making_progress; weights progress 5, TTC 5, speed 4,
comfort 2).

Invalid metric results (``valid = False``): an invalid multiplier is left out of the product
(factor 1), an invalid weighted metric is left out of both sums; if every weighted metric is
invalid the score itself is invalid. ``aggregate`` averages each metric over the scenarios
where it is valid, and the score over the scenarios whose score is valid.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dtccl.metrics.config import (
    DEFAULT,
    DRIVABLE_AREA_COMPLIANCE,
    DRIVING_DIRECTION_COMPLIANCE,
    EGO_IS_COMFORTABLE,
    EGO_IS_MAKING_PROGRESS,
    EGO_PROGRESS_ALONG_EXPERT_ROUTE,
    NO_EGO_AT_FAULT_COLLISIONS,
    SCORE,
    SPEED_LIMIT_COMPLIANCE,
    TIME_TO_COLLISION_WITHIN_BOUND,
    MetricThresholds,
    ScoreConfig,
)
from dtccl.metrics.drivable_area_compliance import drivable_area_compliance
from dtccl.metrics.driving_direction_compliance import driving_direction_compliance
from dtccl.metrics.ego_is_comfortable import ego_is_comfortable
from dtccl.metrics.ego_is_making_progress import ego_is_making_progress
from dtccl.metrics.ego_progress_along_expert_route import ego_progress_along_expert_route
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext
from dtccl.metrics.no_ego_at_fault_collisions import no_ego_at_fault_collisions
from dtccl.metrics.speed_limit_compliance import speed_limit_compliance
from dtccl.metrics.time_to_collision_within_bound import time_to_collision_within_bound

MetricFn = Callable[[MetricInput, EgoMapContext, MetricThresholds], MetricResult]

METRICS: Mapping[str, MetricFn] = {
    NO_EGO_AT_FAULT_COLLISIONS: no_ego_at_fault_collisions,
    DRIVABLE_AREA_COMPLIANCE: drivable_area_compliance,
    DRIVING_DIRECTION_COMPLIANCE: driving_direction_compliance,
    EGO_IS_MAKING_PROGRESS: ego_is_making_progress,
    EGO_PROGRESS_ALONG_EXPERT_ROUTE: ego_progress_along_expert_route,
    TIME_TO_COLLISION_WITHIN_BOUND: time_to_collision_within_bound,
    SPEED_LIMIT_COMPLIANCE: speed_limit_compliance,
    EGO_IS_COMFORTABLE: ego_is_comfortable,
}

# The paper's table columns (shared/ANCHORS.md §1) and the metric behind each.
PAPER_COLUMNS: tuple[tuple[str, str], ...] = (
    ("Score", SCORE),
    ("Collisions", NO_EGO_AT_FAULT_COLLISIONS),
    ("Drivable", DRIVABLE_AREA_COMPLIANCE),
    ("Direction", DRIVING_DIRECTION_COMPLIANCE),
    ("TTC", TIME_TO_COLLISION_WITHIN_BOUND),
    ("Comfort", EGO_IS_COMFORTABLE),
    ("Speed", SPEED_LIMIT_COMPLIANCE),
    ("Progress", EGO_PROGRESS_ALONG_EXPERT_ROUTE),
)


@dataclass(frozen=True)
class ScenarioScore:
    """All metric results of one run and its composite ``score`` (``valid``: computable)."""

    results: Mapping[str, MetricResult]
    score: float
    valid: bool = True

    def values(self) -> dict[str, float]:
        """``{metric: value}`` for valid metrics, plus ``"score"`` when the score is valid."""
        out = {n: r.value for n, r in self.results.items() if r.valid}
        if self.valid:
            out[SCORE] = self.score
        return out

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: score, validity and every metric's value, validity and details."""
        return {
            SCORE: self.score,
            "valid": self.valid,
            "metrics": {
                n: {"value": r.value, "valid": r.valid, "details": r.details}
                for n, r in self.results.items()
            },
        }


def combine(results: Mapping[str, MetricResult], config: ScoreConfig = DEFAULT) -> ScenarioScore:
    """Composite score of already computed ``results`` under ``config``."""
    product = 1.0
    for name in config.multipliers:
        r = results[name]
        if r.valid:
            product *= r.value
    num = den = 0.0
    for name, w in config.weights:
        r = results[name]
        if r.valid:
            num += w * r.value
            den += w
    if den == 0.0:
        return ScenarioScore(dict(results), 0.0, False)
    return ScenarioScore(dict(results), product * num / den, True)


def evaluate_run(
    inp: MetricInput, config: ScoreConfig = DEFAULT, ctx: EgoMapContext | None = None
) -> ScenarioScore:
    """Compute every configured metric of run ``inp`` and combine them.

    ``ctx`` is built from ``inp`` unless given (pass it to reuse one across configs).
    """
    ctx = EgoMapContext.build(inp) if ctx is None else ctx
    results = {n: METRICS[n](inp, ctx, config.thresholds) for n in config.metric_names}
    return combine(results, config)


def aggregate(
    scores: Sequence[ScenarioScore], groups: Sequence[Hashable] | None = None
) -> dict[str, object]:
    """Means over scenarios, overall and per group (e.g. scenario kind).

    Returns ``{"num_scenarios": N, "mean": {metric: mean}, "count": {metric: n_valid},
    "groups": {group: {"num_scenarios", "mean", "count"}}}``; ``"score"`` is among the
    metrics. A metric valid in no scenario has mean ``None`` (JSON-safe). ``groups``, when
    given, has one label per score.
    """
    if groups is not None and len(groups) != len(scores):
        raise ValueError(f"aggregate: {len(groups)} group labels for {len(scores)} scores")

    def table(sel: Sequence[ScenarioScore]) -> dict[str, object]:
        names = list(dict.fromkeys(n for s in sel for n in s.results)) + [SCORE]
        vals: dict[str, list[float]] = {n: [] for n in names}
        for s in sel:
            for n, v in s.values().items():
                vals[n].append(v)
        return {
            "num_scenarios": len(sel),
            "mean": {n: float(np.mean(v)) if v else None for n, v in vals.items()},
            "count": {n: len(v) for n, v in vals.items()},
        }

    out = table(scores)
    per_group: dict[Hashable, object] = {}
    if groups is not None:
        for g in dict.fromkeys(groups):
            per_group[g] = table([s for s, lab in zip(scores, groups, strict=True) if lab == g])
    out["groups"] = per_group
    return out


def to_percent(means: Mapping[str, float | None], decimals: int = 2) -> dict[str, float | None]:
    """Means in [0, 1] -> the ×100 figures of nuPlan / the paper's table, rounded."""
    return {n: None if v is None else round(100.0 * v, decimals) for n, v in means.items()}


def paper_row(means: Mapping[str, float | None], decimals: int = 2) -> dict[str, float | None]:
    """One row of the paper's table (×100, its column names and order) from ``mean``."""
    pct = to_percent(means, decimals)
    return {col: pct.get(name) for col, name in PAPER_COLUMNS}
