"""Positive operators: variants of a pre-takeover frame that stay safe and on the route.

1. ``ego_perturbation``: the bus's state now moved by ``(δx, δy, δψ, δv)`` (ego frame), drawn
   uniformly in ``± perturbation``; the label is the expert's recovery *from the perturbed
   state* (not the anchor's label). Backoff-retry: when the recovery fails the safety
   checker the same draw is shrunk by ``backoff`` and tried again, at most ``max_tries``
   times (PLUTO halves its noise up to 5 times).
2. ``agent_dropout``: agents that are not interactive, lead or priority
   (``interaction.SceneRoles.keep``) are removed, each with ``dropout_probability`` (at least
   one). The rest of the scene keeps its lane topology, lights and timing: the other
   agents' tracks are the clip's, frame for frame, and a dropped agent is gone from every
   frame (no jump to smooth). The label is the expert's plan in the reduced scene, and
   it must stay within ``dropout_plan_tolerance`` of the anchor's: an agent whose removal
   changes the expert's decision was not background after all (the geometric test of
   ``interaction`` is a prefilter; this is the counterfactual that settles it).

Ranges (``../shared/ANCHORS.md`` §3): PLUTO perturbs a car by up to 1 m along, 0.75 m across,
0.35 rad and 1 m/s. A 12 m bus in a 3.2 m lane has ~0.3 m of slack on each side, and
0.35 rad would swing its front bumper (~8.6 m ahead of the rear axle) by 3 m: the lateral
and heading ranges are scaled down to 0.4 m and 0.08 rad (front bumper ±0.7 m), the
longitudinal and speed ranges kept. Pure: every draw comes from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.world.scenes.types import Scenario
from services.augment.scenes import perturb_ego, select_agents

EGO_PERTURBATION = "ego_perturbation"
AGENT_DROPOUT = "agent_dropout"
POSITIVE_OPERATORS = (EGO_PERTURBATION, AGENT_DROPOUT)


@dataclass(frozen=True)
class PositiveConfig:
    """Positive operators, in rotation order, and their ranges (m, m, rad, m/s)."""

    operators: tuple[str, ...] = POSITIVE_OPERATORS
    perturbation: tuple[float, float, float, float] = (1.0, 0.4, 0.08, 1.0)
    max_tries: int = 5
    backoff: float = 0.5
    dropout_probability: float = 0.5
    # m: over the interaction horizon the expert's plan without the dropped agents may move
    # this far from the anchor's at most; more, and a dropped agent did matter. (Over the
    # full 8 s, IDM's long reach makes a car 90 m ahead shift the plan's end by ~2 m.)
    dropout_plan_tolerance: float = 0.5

    def __post_init__(self) -> None:
        if not self.operators or len(set(self.operators)) != len(self.operators):
            raise ValueError(f"PositiveConfig.operators must be distinct, got {self.operators}")
        unknown = set(self.operators) - set(POSITIVE_OPERATORS)
        if unknown:
            raise ValueError(
                f"PositiveConfig.operators: unknown {sorted(unknown)}; known {POSITIVE_OPERATORS}"
            )
        if len(self.perturbation) != 4 or any(not x >= 0 for x in self.perturbation):
            raise ValueError(
                f"PositiveConfig.perturbation must be 4 ranges >= 0, got {self.perturbation}"
            )
        if self.max_tries < 1:
            raise ValueError(f"PositiveConfig.max_tries must be >= 1, got {self.max_tries}")
        if not 0 < self.backoff < 1:
            raise ValueError(f"PositiveConfig.backoff must be in (0, 1), got {self.backoff}")
        if self.dropout_plan_tolerance < 0:
            raise ValueError("PositiveConfig.dropout_plan_tolerance must be >= 0")
        if not 0 < self.dropout_probability <= 1:
            raise ValueError(
                f"PositiveConfig.dropout_probability must be in (0, 1], got "
                f"{self.dropout_probability}"
            )


def draw_unit(rng: np.random.Generator) -> FloatArray:
    """``(4,)`` uniform in [-1, 1]: the direction and size of one perturbation."""
    return rng.uniform(-1.0, 1.0, 4)


def perturbation(unit: FloatArray, config: PositiveConfig, attempt: int) -> FloatArray:
    """``(δx, δy, δψ, δv)`` of try ``attempt`` (0-based): the draw, shrunk per retry."""
    return np.asarray(unit) * np.asarray(config.perturbation) * config.backoff**attempt


def perturbed(anchor: Scenario, delta: FloatArray) -> Scenario:
    """The anchor scene with the ego now moved by ``delta``."""
    return perturb_ego(anchor, delta)


def dropout_mask(u: FloatArray, droppable: np.ndarray, config: PositiveConfig) -> np.ndarray:
    """``(A,)`` agents to drop, from uniforms ``u (A,)`` drawn for the frame: each droppable
    one with ``dropout_probability``, at least one when any is droppable (else none). The
    draws are made whatever is droppable, so one frame's choice never shifts the next's."""
    droppable = np.asarray(droppable, dtype=bool)
    u = np.asarray(u, dtype=np.float64)
    drop = droppable & (u < config.dropout_probability)
    if droppable.any() and not drop.any():
        drop[np.flatnonzero(droppable)[np.argmin(u[droppable])]] = True
    return drop


def plan_change(plan: FloatArray, anchor_plan: FloatArray, steps: int) -> float:
    """Largest distance (m) between two plans' poses at the same steps, over the first
    ``steps``."""
    d = np.asarray(plan)[:steps, :2] - np.asarray(anchor_plan)[:steps, :2]
    return float(np.max(np.hypot(d[..., 0], d[..., 1])))


def dropped(anchor: Scenario, drop: np.ndarray) -> Scenario:
    """The anchor scene without the agents in ``drop (A,)``."""
    return select_agents(anchor, ~np.asarray(drop, dtype=bool))


__all__ = [
    "AGENT_DROPOUT",
    "EGO_PERTURBATION",
    "POSITIVE_OPERATORS",
    "PositiveConfig",
    "draw_unit",
    "dropout_mask",
    "dropped",
    "perturbation",
    "perturbed",
    "plan_change",
]
