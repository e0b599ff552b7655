"""Every threshold, filter window and weight of the closed-loop score, in one frozen place.

Values are nuPlan's (shared/ANCHORS.md §2; the devkit's metric yaml defaults). ``ScoreConfig``
selects metrics by name: ``multipliers`` multiply the score, ``weights`` form the weighted mean.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields

# Metric names (nuPlan's, exactly; see shared/DESIGN.md "Contracts").
NO_EGO_AT_FAULT_COLLISIONS = "no_ego_at_fault_collisions"
DRIVABLE_AREA_COMPLIANCE = "drivable_area_compliance"
DRIVING_DIRECTION_COMPLIANCE = "driving_direction_compliance"
EGO_IS_MAKING_PROGRESS = "ego_is_making_progress"
EGO_PROGRESS_ALONG_EXPERT_ROUTE = "ego_progress_along_expert_route"
TIME_TO_COLLISION_WITHIN_BOUND = "time_to_collision_within_bound"
SPEED_LIMIT_COMPLIANCE = "speed_limit_compliance"
EGO_IS_COMFORTABLE = "ego_is_comfortable"
SCORE = "score"

METRIC_NAMES = (
    NO_EGO_AT_FAULT_COLLISIONS,
    DRIVABLE_AREA_COMPLIANCE,
    DRIVING_DIRECTION_COMPLIANCE,
    EGO_IS_MAKING_PROGRESS,
    EGO_PROGRESS_ALONG_EXPERT_ROUTE,
    TIME_TO_COLLISION_WITHIN_BOUND,
    SPEED_LIMIT_COMPLIANCE,
    EGO_IS_COMFORTABLE,
)


@dataclass(frozen=True)
class MetricThresholds:
    """Thresholds of the individual metrics (SI units; angles in degrees where named ``_deg``)."""

    # no_ego_at_fault_collisions
    stopped_speed: float = 0.05  # m/s: ego / track at or below this is "stopped"
    behind_angle_deg: float = 150.0  # track behind the ego if relative angle > this
    max_collisions_vehicle: int = 0  # per-class allowance: score max(0, 1 - n / (thr + 1))
    max_collisions_vru: int = 0
    max_collisions_object: int = 1
    # drivable_area_compliance
    max_drivable_violation: float = 0.3  # m: a corner this far outside the drivable area fails
    # driving_direction_compliance
    direction_window_s: float = 1.0  # s: progress summed over this sliding window
    direction_compliance: float = 2.0  # m: backwards progress below this scores 1
    direction_violation: float = 6.0  # m: below this 0.5, at or above 0
    # ego_progress_along_expert_route / ego_is_making_progress
    progress_floor: float = 2.0  # m: nuPlan's score_progress_threshold
    min_progress_ratio: float = 0.2
    # time_to_collision_within_bound
    ttc_step: float = 0.1  # s
    ttc_horizon: float = 3.0  # s
    ttc_least_min: float = 0.95  # s: TTC must exceed this at every frame
    ttc_stopped_speed: float = 5e-3  # m/s: ego at or below this has TTC = inf
    ahead_angle_deg: float = 30.0  # track "ahead" if relative angle < this (nuPlan IDM utils)
    # speed_limit_compliance
    max_overspeed: float = 2.23  # m/s (~5 mph)
    # ego_is_comfortable
    min_lon_accel: float = -4.05  # m/s^2
    max_lon_accel: float = 2.40  # m/s^2
    max_abs_lat_accel: float = 4.89  # m/s^2
    max_abs_jerk: float = 8.37  # m/s^3
    max_abs_lon_jerk: float = 4.13  # m/s^3
    max_abs_yaw_rate: float = 0.95  # rad/s
    max_abs_yaw_accel: float = 1.93  # rad/s^2
    # Savitzky-Golay filters of the comfort signals (window in samples, polynomial order)
    accel_window: int = 8
    accel_poly: int = 2
    jerk_window: int = 15
    jerk_poly: int = 2
    yaw_rate_window: int = 5
    yaw_rate_poly: int = 2
    yaw_accel_window: int = 5
    yaw_accel_poly: int = 3

    def __post_init__(self) -> None:
        counts = ("max_collisions_vehicle", "max_collisions_vru", "max_collisions_object")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in counts:
                if v < 0:
                    raise ValueError(f"MetricThresholds.{f.name} must be >= 0, got {v}")
            elif f.name != "min_lon_accel" and not v > 0:
                raise ValueError(f"MetricThresholds.{f.name} must be > 0, got {v}")
        if not self.min_lon_accel < 0:
            raise ValueError(
                f"MetricThresholds.min_lon_accel must be < 0, got {self.min_lon_accel}"
            )
        if self.direction_violation < self.direction_compliance:
            raise ValueError("MetricThresholds.direction_violation must be >= direction_compliance")
        for w, p in (
            ("accel_window", "accel_poly"),
            ("jerk_window", "jerk_poly"),
            ("yaw_rate_window", "yaw_rate_poly"),
            ("yaw_accel_window", "yaw_accel_poly"),
        ):
            if getattr(self, p) >= getattr(self, w):
                raise ValueError(f"MetricThresholds.{p} must be < {w}")


DEFAULT_THRESHOLDS = MetricThresholds()


def _default_weights() -> tuple[tuple[str, float], ...]:
    return (
        (EGO_PROGRESS_ALONG_EXPERT_ROUTE, 5.0),
        (TIME_TO_COLLISION_WITHIN_BOUND, 5.0),
        (SPEED_LIMIT_COMPLIANCE, 4.0),
        (EGO_IS_COMFORTABLE, 2.0),
    )


@dataclass(frozen=True)
class ScoreConfig:
    """Which metrics form the scenario score, and how.

    ``score = prod(multipliers) * sum(w_i * s_i) / sum(w_i)``. ``weights`` is a tuple of
    ``(name, weight)`` pairs so that the config stays hashable; ``weight_map`` gives a dict.
    """

    multipliers: tuple[str, ...] = (
        NO_EGO_AT_FAULT_COLLISIONS,
        DRIVABLE_AREA_COMPLIANCE,
        DRIVING_DIRECTION_COMPLIANCE,
        EGO_IS_MAKING_PROGRESS,
    )
    weights: tuple[tuple[str, float], ...] = field(default_factory=_default_weights)
    thresholds: MetricThresholds = DEFAULT_THRESHOLDS

    def __post_init__(self) -> None:
        names = list(self.multipliers) + [n for n, _ in self.weights]
        for n in names:
            if n not in METRIC_NAMES:
                raise ValueError(f"ScoreConfig: unknown metric {n!r}; known: {METRIC_NAMES}")
        if len(set(names)) != len(names):
            raise ValueError(f"ScoreConfig: a metric appears twice in {names}")
        for n, w in self.weights:
            if not w > 0:
                raise ValueError(f"ScoreConfig: weight of {n!r} must be > 0, got {w}")
        if not self.weights:
            raise ValueError("ScoreConfig: at least one weighted metric is required")

    @property
    def weight_map(self) -> Mapping[str, float]:
        return dict(self.weights)

    @property
    def metric_names(self) -> tuple[str, ...]:
        """All metrics this config evaluates: multipliers first, then weighted ones."""
        return (*self.multipliers, *(n for n, _ in self.weights))


DEFAULT = ScoreConfig()
