"""Means with 95 % intervals over seeds, and the paper's table columns."""

from __future__ import annotations

import math
from collections.abc import Sequence

# The paper's columns and the nuPlan metric behind each (docs/RESULTS.md).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("Score", "score"),
    ("Collisions", "no_ego_at_fault_collisions"),
    ("Drivable", "drivable_area_compliance"),
    ("Direction", "driving_direction_compliance"),
    ("TTC", "time_to_collision_within_bound"),
    ("Comfort", "ego_is_comfortable"),
    ("Speed", "speed_limit_compliance"),
    ("Progress", "ego_progress_along_expert_route"),
)


def mean_ci(values: Sequence[float | None], level: float = 0.95) -> dict[str, object]:
    """``{"mean", "ci95": [lo, hi] | None, "n", "values"}`` of the finite ``values``: a
    Student-t interval over seeds (None with fewer than two values)."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    n = len(xs)
    if n == 0:
        return {"mean": None, "ci95": None, "n": 0, "values": []}
    mean = sum(xs) / n
    if n < 2:
        return {"mean": mean, "ci95": None, "n": n, "values": xs}
    from scipy import stats

    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": n, "values": xs}


def fmt_x100(cell: dict[str, object]) -> str:
    """A table cell ×100: ``"56.3 ± 2.1"`` (half-width of the 95 % interval) or ``"56.3"``."""
    mean = cell.get("mean")
    if mean is None:
        return "-"
    ci = cell.get("ci95")
    if not ci:
        return f"{100 * float(mean):.1f}"  # type: ignore[arg-type]
    lo, hi = ci  # type: ignore[misc]
    return f"{100 * float(mean):.1f} ± {100 * (hi - lo) / 2:.1f}"  # type: ignore[arg-type]


def relative_gain(new: float | None, old: float | None) -> float | None:
    """``(new - old) / old`` in percent (None when undefined)."""
    if new is None or old is None or old == 0:
        return None
    return 100.0 * (new - old) / old


__all__ = ["COLUMNS", "fmt_x100", "mean_ci", "relative_gain"]
