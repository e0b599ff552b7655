"""The expert's tunables: ``ExpertConfig`` with its scoring weights and comfort bounds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.geometry import FloatArray
from dtccl.planners.idm import IDMParams


@dataclass(frozen=True)
class ScoreWeights:
    """Weights of the averaged (non-multiplier) terms, nuPlan's where nuPlan has one."""

    progress: float = 5.0
    ttc: float = 5.0
    speed_limit: float = 4.0
    comfort: float = 2.0
    clearance: float = 1.0

    def __post_init__(self) -> None:
        for name in ("progress", "ttc", "speed_limit", "comfort", "clearance"):
            if getattr(self, name) < 0:
                raise ValueError(f"ScoreWeights.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def total(self) -> float:
        return self.progress + self.ttc + self.speed_limit + self.comfort + self.clearance


@dataclass(frozen=True)
class ComfortLimits:
    """nuPlan's ``ego_is_comfortable`` bounds, checked on the planned profile."""

    min_lon_accel: float = -4.05
    max_lon_accel: float = 2.40
    max_abs_lat_accel: float = 4.89
    max_abs_lon_jerk: float = 4.13
    max_abs_yaw_rate: float = 0.95


@dataclass(frozen=True)
class ExpertConfig:
    """Every tunable of the expert in one place (lengths m, times s, speeds m/s)."""

    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    lateral_offsets: tuple[float, ...] = (-1.0, 0.0, 1.0)
    idm: IDMParams = field(default_factory=IDMParams)
    # Paths and speed profile.
    path_ds: float = 1.0
    path_samples: int = 240
    blend_time: float = 3.0  # blend length = clip(v * blend_time * sqrt(|shift|), min, max)
    blend_min: float = 12.0  # ~0.7 m/s^2 peak lateral accel for a 1 m shift at any speed
    blend_max: float = 40.0
    max_heading_error: float = 0.6  # rad, clip of the initial blend slope
    lat_accel_max: float = 1.5
    envelope_decel: float = 1.0  # look-ahead braking toward lower limits and curves
    speed_lookahead: float = 10.0  # m, desired speed = lowest envelope over this stretch
    curvature_window: int = 5  # samples of the moving average over the path curvature
    # Corridor and clearances.
    corridor_margin: float = 0.5  # lateral margin of the bus corridor for IDM leaders
    clearance_margin: float = 0.4  # room an offset path needs to the hard limits
    guardrail_margin: float = 0.8  # idem next to a guardrail (if the inputs flag them)
    drivable_slack: float = 0.1  # a path may not get worse than the current pose by more
    drivable_tolerance: float = 0.3  # m outside the limits that still passes (nuPlan's)
    # Agents.
    agent_dt: float = 0.5  # prediction bins
    agent_horizon: float = 10.0  # beyond the 8 s IDM run: a crossing's far end is seen too
    anticipation: float = 1.0  # a leader counts this long before it enters the corridor
    follow_heading: float = np.pi / 4  # agents within this of the route heading follow it
    static_speed: float = 0.3  # slower agents count as standing
    brake_window: float = 0.5  # s of history over which braking is estimated
    brake_min: float = 0.8  # m/s^2, weaker braking is taken as noise (constant velocity)
    brake_max: float = 6.0
    follow_lateral: float = 8.0  # m, followers are within this of the route now
    agent_lateral_range: float = 30.0  # m, agents never nearer the route are ignored
    max_leaders: int = 8  # obstacles per path handed to the IDM loop
    # Crossing / oncoming agents (yield).
    yield_horizon: float = 8.0  # s, must cover the time the bus needs to clear a junction
    yield_gap_before: float = 1.5  # s the bus must have cleared before they arrive
    yield_gap_after: float = 1.0  # s after they left before the bus may be there
    yield_stop_buffer: float = 1.5  # m, front bumper to the conflict zone when waiting
    yield_gap_min: float = 0.5  # s, enough to go first when stopping would be harsh
    yield_decel: float = 3.0  # harsher stops than this count as harsh
    oncoming_heading: float = np.pi / 4  # agents within this of the ego's reverse: oncoming
    cross_commit_time: float = 1.5  # s: crossing vehicles this close still count on a green
    priority_behind: float = 40.0  # m behind the front a passed stop line still rules
    priority_ahead: float = 60.0  # m ahead the next stop line rules the junction
    # Stop lines and crosswalks.
    stop_line_buffer: float = 0.5  # m, front bumper to the stop line when waiting
    yellow_decel: float = 3.0
    red_decel: float = 4.5
    crosswalk_buffer: float = 1.0
    crosswalk_s_pad: float = 2.0  # m beyond [enter, exit] where a pedestrian still counts
    crosswalk_lateral: float = 1.5  # m beyond the corridor where a pedestrian still counts
    crosswalk_time: float = 4.0  # s a walking pedestrian may take to reach the corridor
    crosswalk_decel: float = 4.0
    # Scoring.
    score_horizon: float = 4.0
    score_dt: float = 0.2
    ttc_every: int = 2  # TTC at every 2nd scoring step
    ttc_taus: tuple[float, ...] = (0.5, 0.9)  # s of constant-velocity projection
    max_collision_agents: int = 8
    collision_broadphase: float = 3.0  # m, agents farther from every corridor are skipped
    passing_margin: float = 0.5  # m, agents' boxes are this much wider in the collision check
    weights: ScoreWeights = field(default_factory=ScoreWeights)
    comfort: ComfortLimits = field(default_factory=ComfortLimits)
    offset_hysteresis: float = 0.05
    emergency_stop: bool = True  # add a straight emergency stop per path (fraction 0)
    progress_min: float = 2.0  # m, below this best progress every proposal scores 1

    def __post_init__(self) -> None:
        if not self.speed_fractions or min(self.speed_fractions) <= 0:
            raise ValueError(f"ExpertConfig.speed_fractions must be > 0: {self.speed_fractions}")
        if not self.lateral_offsets:
            raise ValueError("ExpertConfig.lateral_offsets must not be empty")
        for name in ("path_ds", "agent_dt", "score_dt", "score_horizon", "lat_accel_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ExpertConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.path_samples < 8:
            raise ValueError(f"ExpertConfig.path_samples must be >= 8, got {self.path_samples}")
        if not self.blend_min <= self.blend_max:
            raise ValueError("ExpertConfig.blend_min must be <= blend_max")
        if self.score_horizon > TRAJECTORY_STEPS * DT:
            raise ValueError("ExpertConfig.score_horizon exceeds the 8 s trajectory")
        if self.agent_horizon < TRAJECTORY_STEPS * DT:
            raise ValueError("ExpertConfig.agent_horizon must cover the 8 s trajectory")

    def agent_bin_times(self) -> FloatArray:
        """Times (s) of the agents' prediction bins ``(Mt,)``: 0, ``agent_dt``, ... up to
        ``agent_horizon``."""
        mt = round(self.agent_horizon / self.agent_dt) + 1
        return self.agent_dt * np.arange(mt, dtype=np.float64)

    @property
    def num_proposals(self) -> int:
        """Proposals per scenario: paths x (speed fractions + the emergency stop)."""
        return (len(self.speed_fractions) + int(self.emergency_stop)) * len(self.lateral_offsets)
