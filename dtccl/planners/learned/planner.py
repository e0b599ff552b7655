"""The learned planner behind the common ``Planner`` interface, batched over scenarios.

Its output is the model's own trajectory, the best-scored mode, turned from the ego frame
into world rear-axle poses: pure learning, no rule-based post-processing (none exists, so no
learning comparison can be flattered by one).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dtccl import TRAJECTORY_STEPS
from dtccl.geometry import FloatArray
from dtccl.planners.learned.checkpoint import load_checkpoint
from dtccl.planners.learned.features import FeatureBuilder, transform_to_world
from dtccl.planners.learned.model import PlutoModel
from dtccl.planners.learned.tensors import to_tensors
from dtccl.sim.planner_interface import Planner, PlannerInput

BASE_POLICY = Path(__file__).parent / "data" / "base-policy"


def default_policy_path() -> Path:
    """The shipped base policy (``dtccl/planners/learned/data/base-policy``)."""
    return BASE_POLICY


class LearnedPlanner(Planner):
    """PLUTO-style policy; ``chunk`` bounds the batch handed to the model at once."""

    name = "learned"
    may_see_future = False

    def __init__(
        self,
        model: PlutoModel,
        feature_builder: FeatureBuilder,
        *,
        device: str | torch.device = "cpu",
        chunk: int = 512,
    ) -> None:
        super().__init__()
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.features = feature_builder
        self.chunk = chunk

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None, **kw) -> LearnedPlanner:
        device = kw.pop("device", "cuda" if torch.cuda.is_available() else "cpu")
        model, feature_config, _, _ = load_checkpoint(path or BASE_POLICY, map_location=device)
        return cls(model, FeatureBuilder(feature_config), device=device, **kw)

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        feats = self.features.build(inputs)
        out = np.empty((inputs.batch_size, TRAJECTORY_STEPS, 4))
        with torch.inference_mode():
            for i in range(0, inputs.batch_size, self.chunk):
                part = {k: v[i : i + self.chunk] for k, v in feats.items()}
                plan = self.model.plan(to_tensors(part, self.device))
                out[i : i + self.chunk] = plan.trajectory.float().cpu().numpy()
        return transform_to_world(out, inputs.ego)
