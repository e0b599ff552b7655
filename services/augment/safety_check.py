"""The safety checker of the augmentation: is a candidate bus trajectory safe in a scene?

One function, ``check_trajectories``, judges ``B`` candidate trajectories (80 x 3 rear-axle
poses, the planner output format) against their scenes over a short horizon and says which
checks failed, as bits, with the measured values beside them:

- ``collision``: the bus footprint (12 m, ``inputs.vehicle``) at the ego now and at each of
  the first ``horizon_s`` poses overlaps an agent's box at the same time. Agents come with
  their futures (``AgentFutures``): the clip's logged tracks where a variant keeps them, the
  scripted (constant-velocity or braking) track of an inserted agent. Agents wholly behind
  the rear bumper now are left out: nothing the bus does ahead of them avoids a rear-ender.
  Any overlap counts, not only the at-fault ones: a positive must be clearly safe;
- ``drivable``: a wheel leaves the route's drivable clearance or the body comes close to a
  guardrail within the horizon. This is the safety driver's own rule
  (``dtccl.fleet.safety_driver.clearance_violation``: wheels, because a bus's overhangs
  sweep over the kerb in every tight turn), reused rather than copied;
- ``yaw_rate``, ``accel``, ``jerk``: dynamic limits of the bus. Speed along the heading by
  finite differences of the poses, then Savitzky–Golay derivatives (as nuPlan filters its
  comfort signals) for acceleration and jerk and the yaw rate. Limits come from the
  vehicle (``VehicleParams.max_accel`` / ``max_decel``) plus a margin for the finite
  differences, and from ``SafetyCheckConfig`` for jerk and yaw rate. They are physical
  limits, not comfort: the expert's own emergency stop (-6 m/s², ending at a stand) must
  pass, since positives are labelled by it; a jump from accelerating to full braking must
  not.

Positives must pass every check; negatives are confirmed by failing one (docs/AUGMENT.md).
Pure and batched: no state, numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from dtccl import DT
from dtccl.fleet.safety_driver import SafetyDriverConfig, clearance_violation
from dtccl.geometry import FloatArray, box_corners, boxes_overlap, wrap_angle
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.batch import ScenarioBatch
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import footprint_corners

# Which checks failed: a bitmask per trajectory (like the clip's trigger bits).
CHECK_COLLISION = 1 << 0
CHECK_DRIVABLE = 1 << 1
CHECK_YAW_RATE = 1 << 2
CHECK_ACCEL = 1 << 3
CHECK_JERK = 1 << 4
CHECK_NAMES = {
    CHECK_COLLISION: "collision",
    CHECK_DRIVABLE: "drivable",
    CHECK_YAW_RATE: "yaw_rate",
    CHECK_ACCEL: "accel",
    CHECK_JERK: "jerk",
}
DYNAMIC_CHECKS = CHECK_YAW_RATE | CHECK_ACCEL | CHECK_JERK


def check_names(bits: int) -> tuple[str, ...]:
    """Names of the checks set in ``bits`` (empty: every check passed)."""
    return tuple(name for bit, name in CHECK_NAMES.items() if int(bits) & bit)


@dataclass(frozen=True)
class SafetyCheckConfig:
    """Horizon and limits of the checker (SI units). Validated on construction.

    ``accel_margin`` / ``decel_margin`` are added to the vehicle's ``max_accel`` /
    ``max_decel``: finite differences of a profile that brakes at exactly ``max_decel``
    read a little more. ``smoothing_window`` (odd, frames) is the Savitzky–Golay window of
    the acceleration and jerk signals (poly 2; the yaw rate uses 5, as nuPlan). It is
    short on purpose: nuPlan's 15-frame jerk window reads a step of 6 m/s² as ~8 m/s³,
    indistinguishable from a smooth brake; 5 frames read a 12 m/s³ ramp as 12.
    """

    horizon_s: float = 3.0
    drivable_step_s: float = 0.5
    drivable_tolerance: float = 0.15  # m a wheel may lie past the clearance (safety driver's)
    guardrail_margin: float = 0.1  # m: the body about to scrape a guardrail
    accel_margin: float = 0.4  # m/s²
    decel_margin: float = 1.0  # m/s²
    # m/s³. The expert's own plans read up to ~23 (its emergency stop ends at a stand from
    # -6 m/s² within 0.2 s); a jump from accelerating to full braking reads ~32.
    max_jerk: float = 30.0
    max_yaw_rate: float = 1.0  # rad/s; the expert turns at up to ~0.75 at junctions
    smoothing_window: int = 5
    dt: float = DT

    def __post_init__(self) -> None:
        for name in ("horizon_s", "drivable_step_s", "max_jerk", "max_yaw_rate", "dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SafetyCheckConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("drivable_tolerance", "guardrail_margin", "accel_margin", "decel_margin"):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"SafetyCheckConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        w = self.smoothing_window
        if not 5 <= w <= 41 or w % 2 == 0:
            raise ValueError(f"SafetyCheckConfig.smoothing_window must be odd in [5, 41], got {w}")
        if self.steps + 1 > 80:
            raise ValueError(
                f"SafetyCheckConfig.horizon_s = {self.horizon_s} s runs past the 8 s trajectory"
            )

    @property
    def steps(self) -> int:
        """Poses checked after the ego now (``horizon_s / dt``)."""
        return max(1, round(self.horizon_s / self.dt))

    def driver_config(self) -> SafetyDriverConfig:
        """The safety driver's config for its clearance rule, over this horizon."""
        return SafetyDriverConfig(
            clearance_horizon_s=self.horizon_s,
            clearance_step_s=self.drivable_step_s,
            drivable_tolerance=self.drivable_tolerance,
            guardrail_margin=self.guardrail_margin,
            dt=self.dt,
        )


@dataclass(frozen=True)
class AgentFutures:
    """Agent boxes now and over the horizon, batched: ``K + 1`` frames, index 0 = now.

    ``xy (B, A, K + 1, 2)`` box centres, ``yaw (B, A, K + 1)``, ``valid (B, A, K + 1)``,
    ``size (B, A, 2)`` [length, width], ``kind (B, A)``.
    """

    xy: FloatArray
    yaw: FloatArray
    valid: np.ndarray
    size: FloatArray
    kind: np.ndarray

    @classmethod
    def from_batch(cls, batch: ScenarioBatch, frame: int, steps: int) -> AgentFutures:
        """The logged tracks of ``batch`` from ``frame`` for ``steps`` frames (frames past the
        log's end are invalid)."""
        t = batch.num_frames
        idx = np.arange(frame, frame + steps + 1)
        inside = idx < t
        idx = np.minimum(idx, t - 1)
        return cls(
            xy=batch.log_xy[:, :, idx],
            yaw=batch.log_yaw[:, :, idx],
            valid=batch.log_valid[:, :, idx] & inside[None, None, :],
            size=batch.agent_size,
            kind=batch.agent_kind,
        )


@dataclass(frozen=True)
class SafetyReport:
    """What the checker found, per trajectory ``(B,)``.

    - ``failed``: uint8 ``CHECK_*`` bits (0 = passed)
    - ``collision_step``: first pose index (0 = now) overlapping an agent, -1 if none;
      ``collision_agent``: that agent's index in the batch (-1 if none)
    - ``max_yaw_rate`` (rad/s, absolute), ``min_accel`` / ``max_accel`` (m/s²),
      ``max_jerk`` (m/s³, absolute) over the horizon
    """

    failed: np.ndarray
    collision_step: np.ndarray
    collision_agent: np.ndarray
    max_yaw_rate: FloatArray
    min_accel: FloatArray
    max_accel: FloatArray
    max_jerk: FloatArray

    @property
    def passed(self) -> np.ndarray:
        return self.failed == 0

    def names(self, i: int) -> tuple[str, ...]:
        """The checks trajectory ``i`` failed."""
        return check_names(int(self.failed[i]))

    def row(self, i: int) -> dict[str, object]:
        """Trajectory ``i`` as a JSON-ready dict."""
        return {
            "failed": list(self.names(i)),
            "collision_step": int(self.collision_step[i]),
            "max_yaw_rate": round(float(self.max_yaw_rate[i]), 4),
            "min_accel": round(float(self.min_accel[i]), 4),
            "max_accel": round(float(self.max_accel[i]), 4),
            "max_jerk": round(float(self.max_jerk[i]), 4),
        }


def check_trajectories(
    inputs: PlannerInput,
    plans: FloatArray,
    futures: AgentFutures,
    config: SafetyCheckConfig | None = None,
    frame: RouteFrame | None = None,
) -> SafetyReport:
    """Judge ``plans (B, 80, 3)`` (rear-axle poses from ``inputs.ego``) in their scenes.

    ``futures`` holds at least ``config.steps + 1`` frames; ``frame`` is the route frame of
    ``inputs`` (built when not given).
    """
    cfg = config or SafetyCheckConfig()
    plans = np.asarray(plans, dtype=np.float64)
    b = inputs.batch_size
    if plans.shape[0] != b or plans.ndim != 3 or plans.shape[2] < 3:
        raise ValueError(f"plans have shape {plans.shape}, want ({b}, 80, 3)")
    k = cfg.steps
    if futures.xy.shape[2] < k + 1:
        raise ValueError(f"futures hold {futures.xy.shape[2]} frames, the horizon needs {k + 1}")
    failed = np.zeros(b, dtype=np.uint8)
    if b == 0:
        empty = np.zeros(0)
        return SafetyReport(failed, failed.astype(np.int64), failed.astype(np.int64), *[empty] * 4)
    poses = np.concatenate([np.asarray(inputs.ego)[:, None, :3], plans[:, :k, :3]], axis=1)
    step, agent = _first_collision(inputs, poses, futures, k)
    failed |= np.where(step >= 0, CHECK_COLLISION, 0).astype(np.uint8)
    frame = frame or RouteFrame.from_input(inputs)
    off = clearance_violation(inputs, plans, cfg.driver_config(), frame)
    failed |= np.where(off, CHECK_DRIVABLE, 0).astype(np.uint8)
    dyn = dynamics(inputs, plans, cfg)
    vehicle = inputs.vehicle
    failed |= np.where(dyn["max_yaw_rate"] > cfg.max_yaw_rate, CHECK_YAW_RATE, 0).astype(np.uint8)
    accel_bad = (dyn["max_accel"] > vehicle.max_accel + cfg.accel_margin) | (
        dyn["min_accel"] < -(vehicle.max_decel + cfg.decel_margin)
    )
    failed |= np.where(accel_bad, CHECK_ACCEL, 0).astype(np.uint8)
    failed |= np.where(dyn["max_jerk"] > cfg.max_jerk, CHECK_JERK, 0).astype(np.uint8)
    return SafetyReport(failed=failed, collision_step=step, collision_agent=agent, **dyn)


def dynamics(
    inputs: PlannerInput, plans: FloatArray, config: SafetyCheckConfig
) -> dict[str, FloatArray]:
    """Yaw rate, acceleration and jerk extremes ``(B,)`` over the first ``config.steps``.

    The signals are filtered over the whole 8 s (so the window is centred everywhere in the
    horizon) and read over the horizon only.
    """
    dt = config.dt
    poses = np.concatenate([np.asarray(inputs.ego)[:, None, :3], plans[:, :, :3]], axis=1)
    step = np.diff(poses[..., :2], axis=1)  # (B, 80, 2)
    heading = poses[:, :-1, 2]
    # Signed speed along the heading: a plan that reverses reads negative.
    v = (step[..., 0] * np.cos(heading) + step[..., 1] * np.sin(heading)) / dt  # (B, 80)
    w = config.smoothing_window
    accel = savgol_filter(v, w, 2, deriv=1, delta=dt, axis=1, mode="interp")
    jerk = savgol_filter(v, w, 2, deriv=2, delta=dt, axis=1, mode="interp")
    yaw = poses[..., 0, 2][:, None] + np.cumsum(wrap_angle(np.diff(poses[..., 2], axis=1)), 1)
    yaw_rate = savgol_filter(yaw, 5, 2, deriv=1, delta=dt, axis=1, mode="interp")
    k = config.steps
    return {
        "max_yaw_rate": np.abs(yaw_rate[:, :k]).max(1),
        "min_accel": accel[:, :k].min(1),
        "max_accel": accel[:, :k].max(1),
        "max_jerk": np.abs(jerk[:, :k]).max(1),
    }


def _first_collision(
    inputs: PlannerInput, poses: FloatArray, futures: AgentFutures, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """First step ``(B,)`` (-1: none) at which the footprint at ``poses (B, K + 1, 3)``
    overlaps a valid agent box, and that agent."""
    b = poses.shape[0]
    step = np.full(b, -1, dtype=np.int64)
    agent = np.full(b, -1, dtype=np.int64)
    valid = np.asarray(futures.valid[:, :, : k + 1], dtype=bool)
    if valid.shape[1] == 0 or not valid.any():
        return step, agent
    vehicle = inputs.vehicle
    xy = futures.xy[:, :, : k + 1]
    yaw = futures.yaw[:, :, : k + 1]
    size = np.asarray(futures.size, dtype=np.float64)
    # Agents wholly behind the rear bumper now: every corner behind it along the heading.
    ego = np.asarray(inputs.ego)
    c0, s0 = np.cos(ego[:, 2]), np.sin(ego[:, 2])
    now = box_corners(xy[..., 0, 0], xy[..., 0, 1], yaw[..., 0], size[..., 0], size[..., 1])
    lon = (now[..., 0] - ego[:, None, None, 0]) * c0[:, None, None] + (
        now[..., 1] - ego[:, None, None, 1]
    ) * s0[:, None, None]
    behind = valid[..., 0] & np.all(lon < -vehicle.rear_overhang, axis=-1)  # (B, A)
    # Broad phase: centre distance against the sum of the two half diagonals.
    centre = poses[..., :2] + vehicle.center_offset * np.stack(
        [np.cos(poses[..., 2]), np.sin(poses[..., 2])], -1
    )  # (B, K + 1, 2)
    reach = 0.5 * np.hypot(vehicle.length, vehicle.width) + 0.5 * np.hypot(
        size[..., 0], size[..., 1]
    )  # (B, A)
    gap = np.linalg.norm(np.nan_to_num(xy, nan=1e9) - centre[:, None], axis=-1)  # (B, A, K + 1)
    near = valid & ~behind[..., None] & (gap < reach[..., None])
    rows, cols, steps = np.nonzero(near)
    if not rows.size:
        return step, agent
    ego_box = footprint_corners(poses[rows, steps], vehicle)  # (Q, 4, 2)
    agent_box = box_corners(
        xy[rows, cols, steps, 0],
        xy[rows, cols, steps, 1],
        yaw[rows, cols, steps],
        size[rows, cols, 0],
        size[rows, cols, 1],
    )
    hit = boxes_overlap(ego_box, agent_box)
    rows, cols, steps = rows[hit], cols[hit], steps[hit]
    if rows.size:
        # The earliest hit per row: sort by (row, step) and keep each row's first.
        order = np.lexsort((cols, steps, rows))
        rows, cols, steps = rows[order], cols[order], steps[order]
        first = np.r_[True, rows[1:] != rows[:-1]]
        step[rows[first]] = steps[first]
        agent[rows[first]] = cols[first]
    return step, agent


__all__ = [
    "CHECK_ACCEL",
    "CHECK_COLLISION",
    "CHECK_DRIVABLE",
    "CHECK_JERK",
    "CHECK_NAMES",
    "CHECK_YAW_RATE",
    "DYNAMIC_CHECKS",
    "AgentFutures",
    "SafetyCheckConfig",
    "SafetyReport",
    "check_names",
    "check_trajectories",
    "dynamics",
]
