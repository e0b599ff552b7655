"""Fleet test helpers: a planner that fails for real reasons, a corridor fleet drive."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.planners.interface import TRAJECTORY_TIMES, Planner, PlannerInput

CORRIDOR = "corridor-main"


class KeepHeadingPlanner(Planner):
    """Keeps its speed (at least ``min_speed``) and heading: blind to the road's curves,
    to traffic and to lights, so the safety driver has work to do."""

    name = "keep-heading"

    def __init__(self, min_speed: float = 6.0) -> None:
        super().__init__()
        self.min_speed = min_speed

    def compute_planner_trajectories(self, inputs: PlannerInput) -> np.ndarray:
        ego = inputs.ego
        v = np.maximum(ego[:, 3:4], self.min_speed)
        dist = v * TRAJECTORY_TIMES[None]
        return np.stack(
            [
                ego[:, 0:1] + dist * np.cos(ego[:, 2:3]),
                ego[:, 1:2] + dist * np.sin(ego[:, 2:3]),
                np.repeat(ego[:, 2:3], TRAJECTORY_STEPS, 1),
            ],
            -1,
        )


def drive(out_dir, *, planner=None, seed=3, km=0.25, buses=2, safety=None):
    """A fleet drive on the corridor writing real clips into ``out_dir``."""
    from dtccl.clips.writer import write_clip
    from dtccl.fleet.fleet import FleetConfig, clip_path, drive_fleet
    from dtccl.planners.expert import ExpertPlanner

    config = FleetConfig(buses=buses, km=km, seed=seed, routes=(CORRIDOR,))
    if safety is not None:
        config = replace(config, safety=safety)
    return drive_fleet(
        planner or KeepHeadingPlanner(),
        ExpertPlanner(),
        "keep-heading@test",
        config,
        lambda record: str(write_clip(record, clip_path(out_dir, record))),
    )
