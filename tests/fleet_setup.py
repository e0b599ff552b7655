"""Fleet test helpers: the keep-heading planner (it fails for real reasons), a planner that
stands still (the stall rule's), and a corridor fleet drive that writes real clips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.planners.keep_heading import KeepHeadingPlanner
from dtccl.sim.planner_interface import Planner, PlannerInput

CORRIDOR = "corridor-main"


class StandStillPlanner(Planner):
    """Plans to stay where the bus is: it stalls wherever a human would drive on."""

    name = "stand-still"

    def compute_planner_trajectories(self, inputs: PlannerInput):
        return np.repeat(inputs.ego[:, None, :3], TRAJECTORY_STEPS, axis=1)


def drive(out_dir, *, planner=None, seed=3, km=0.25, buses=2, safety=None):
    """A fleet drive on the corridor writing real clips into ``out_dir``."""
    from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet
    from dtccl.planners.expert import ExpertPlanner

    config = FleetConfig(buses=buses, km=km, seed=seed, routes=(CORRIDOR,))
    if safety is not None:
        config = replace(config, safety=safety)
    return drive_fleet(
        planner or KeepHeadingPlanner(),
        ExpertPlanner(),
        "keep-heading@test",
        config,
        clip_sink(out_dir),
    )


__all__ = ["CORRIDOR", "KeepHeadingPlanner", "StandStillPlanner", "drive"]
