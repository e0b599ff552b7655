"""Loading a policy on the bus, and the smoke check that guards a swap.

``load_checked_policy(path)`` loads the checkpoint as a ``LearnedPlanner`` (CPU) and runs it
once on a fixed input (the first frame of a seeded nominal scene of the bus's route); a model
whose output is not finite (``Planner.compute_trajectories`` refuses it) or that fails to load
raises, and the updater rolls back. Torch is imported here, never in ``dtccl.protocol``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.sim.planner_interface import Planner


@lru_cache(maxsize=4)
def _smoke_input(route: str) -> Any:
    from dtccl.generation.generator import generate_scenarios, split_specs
    from dtccl.sim.simulator import Simulator

    (scenario,) = generate_scenarios(split_specs("nominal", 1, seed=0, routes=[route]))
    sim = Simulator()
    return sim.planner_input(sim.reset([scenario]))


def smoke_check(planner: Planner, route: str) -> None:
    """Raises ``ValueError`` unless ``planner`` gives a finite plan on the fixed input."""
    plan = planner.compute_trajectories(_smoke_input(route))  # refuses non-finite output
    if not np.all(np.isfinite(plan)):  # belt and braces: the interface already checks
        raise ValueError("smoke check: non-finite plan")


def load_checked_policy(path: str | Path, route: str) -> Planner:
    from dtccl.planners.learned.planner import LearnedPlanner

    planner = LearnedPlanner.from_checkpoint(path, device="cpu")
    smoke_check(planner, route)
    return planner


__all__ = ["load_checked_policy", "smoke_check"]
