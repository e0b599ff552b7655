"""A deliberately naive planner: keep speed (at least ``min_speed``) and heading.

Blind to the road's curves, to traffic and to lights, it is the fleet's stand-in for a
planner that fails for real reasons: the safety driver takes it over, the replay filter keeps
its clips, the augmentation has work (the fleet tests and ``dtccl bench augment`` use it).
"""

from __future__ import annotations

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.geometry import FloatArray
from dtccl.sim.planner_interface import TRAJECTORY_TIMES, Planner, PlannerInput


class KeepHeadingPlanner(Planner):
    name = "keep-heading"

    def __init__(self, min_speed: float = 6.0) -> None:
        super().__init__()
        self.min_speed = min_speed

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        ego = inputs.ego
        dist = np.maximum(ego[:, 3:4], self.min_speed) * TRAJECTORY_TIMES[None]
        return np.stack(
            [
                ego[:, 0:1] + dist * np.cos(ego[:, 2:3]),
                ego[:, 1:2] + dist * np.sin(ego[:, 2:3]),
                np.repeat(ego[:, 2:3], TRAJECTORY_STEPS, 1),
            ],
            -1,
        )


__all__ = ["KeepHeadingPlanner"]
