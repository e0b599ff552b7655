"""Would-be takeovers: the fleet's safety driver watching a closed loop it does not touch.

On the road the safety driver (``dtccl.fleet.safety_driver``) takes the wheel when the plan
is about to cause harm. In evaluation the planner must drive every scene to its end (the
scores are those of the plain closed loop), so the driver rides along in shadow: every frame
it assesses the planner's plan with the fleet's trigger rules (``assess``) and steps its
state machine (``advance``: a takeover holds ``min_takeover_s`` and hands back after
``hand_back_clear_s`` trigger-free), and each change from cruising to "human drives" counts
as one would-be takeover. Discretionary takeovers (no trigger) are not drawn: they say
nothing about the planner.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dtccl.fleet.safety_driver import (
    DriverState,
    SafetyDriverConfig,
    advance,
    assess,
    plan_progress,
)
from dtccl.geometry import FloatArray
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import Planner, PlannerInput


class TakeoverWatch(Planner):
    """``planner`` as it is (its plans returned unchanged), watched by the safety driver over
    one rollout of ``batch_size`` scenes; ``takeovers (B,)`` counts would-be takeovers.

    The stall rule compares with the expert's plan; the expert (stateless, row by row) plans
    only for the scenes whose plan goes less than ``stall_plan_progress``: for the others the
    stall condition is false whatever the expert plans, so the count is the same."""

    name = "takeover-watch"

    def __init__(
        self,
        planner: Planner,
        batch_size: int,
        config: SafetyDriverConfig | None = None,
        expert: Planner | None = None,
    ) -> None:
        super().__init__()
        if planner.may_see_future:
            raise ValueError("TakeoverWatch: a planner that sees the future is not a bus's")
        self.planner = planner
        self.config = config or SafetyDriverConfig()
        self._expert = expert
        self.driver = DriverState.cruising(batch_size)
        self.takeovers = np.zeros(batch_size, dtype=np.int64)
        self.frame: RouteFrame | None = None  # the route frame: the same for the whole rollout

    @property
    def expert(self) -> Planner:
        if self._expert is None:
            from dtccl.planners.expert import ExpertPlanner

            self._expert = ExpertPlanner()
        return self._expert

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        plan = self.planner.compute_trajectories(inputs)
        self.frame = self.frame or RouteFrame.from_input(inputs)
        may_stall = np.flatnonzero(plan_progress(plan, inputs) < self.config.stall_plan_progress)
        expert = plan
        if may_stall.size:
            expert = plan.copy()
            expert[may_stall] = self.expert.compute_trajectories(rows_of(inputs, may_stall))
        bits, stalled = assess(inputs, plan, expert, self.config, self.frame)
        cruising = ~self.driver.off
        self.driver, _ = advance(self.driver, bits, stalled, inputs.ego[:, 3], self.config)
        self.takeovers += cruising & self.driver.off
        return plan


def rows_of(inputs: PlannerInput, rows: np.ndarray) -> PlannerInput:
    """``inputs`` of the scenes ``rows`` only (per-scene arrays and tuples indexed; padded
    sizes kept)."""
    import dataclasses

    b = inputs.batch_size
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(inputs):
        value = getattr(inputs, f.name)
        if isinstance(value, np.ndarray) and value.ndim and value.shape[0] == b:
            changes[f.name] = value[rows]
        elif isinstance(value, tuple) and len(value) == b:
            changes[f.name] = tuple(value[i] for i in rows)
    return dataclasses.replace(inputs, **changes)


__all__ = ["TakeoverWatch", "rows_of"]
