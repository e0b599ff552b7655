"""What the augmentation does, in one validated object (``AugmentConfig``), and the one that
fits a checkpoint's features (``config_for_policy``)."""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from typing import Any

from dtccl.errors import UserFacingError
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from services.augment import negatives as neg
from services.augment import positives as pos
from services.augment.interaction import InteractionConfig
from services.augment.safety_check import (
    SafetyCheckConfig,
)


class AugmentConfigError(UserFacingError, ValueError):
    """An ``AugmentConfig`` that cannot work (a stride below 1, overlapping perturbations ...)."""


ANCHOR_OPERATOR = "none"
DEFAULT_LON_EDGES = ModelConfig().lon_bin_edges


@dataclass(frozen=True)
class AugmentConfig:
    """Everything the augmentation does, in one validated object.

    ``stride``: every ``stride``-th frame of ``[τ_a, t_d)`` is used (5: six triplets from a
    30-frame window); ``min_history``: frames of history a used frame needs (the rest is
    padded as invalid, as the simulator does); ``feature_config`` / ``lon_bin_edges``: the
    policy's features and longitudinal modes (``config_for_policy`` reads them from a
    checkpoint).
    """

    stride: int = 5
    min_history: int = 10
    feature_config: FeatureConfig = field(default_factory=FeatureConfig)
    lon_bin_edges: tuple[float, ...] = DEFAULT_LON_EDGES
    check: SafetyCheckConfig = field(default_factory=SafetyCheckConfig)
    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    positive: pos.PositiveConfig = field(default_factory=pos.PositiveConfig)
    negative: neg.NegativeConfig = field(default_factory=neg.NegativeConfig)

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise AugmentConfigError(f"AugmentConfig.stride must be >= 1, got {self.stride}")
        if not 0 <= self.min_history <= self.feature_config.history_steps:
            raise AugmentConfigError(
                f"AugmentConfig.min_history must be in [0, {self.feature_config.history_steps}] "
                f"(the features' history), got {self.min_history}"
            )
        edges = self.lon_bin_edges
        if not edges or any(b <= a for a, b in itertools.pairwise(edges)):
            raise AugmentConfigError(f"AugmentConfig.lon_bin_edges must be increasing, got {edges}")
        small, large = self.positive.perturbation, self.negative.large_min
        overlap = [
            name for name, p, n in zip(("x", "y", "yaw", "v"), small, large, strict=True) if n <= p
        ]
        if overlap:
            raise AugmentConfigError(
                f"AugmentConfig: the negative ego perturbation's smallest magnitudes "
                f"{tuple(large)} must exceed the positive's ranges {tuple(small)} on every axis "
                f"(overlap in {overlap}): a variant cannot be both a positive and a negative"
            )

    @property
    def future_steps(self) -> int:
        """Frames of agent future the checker and the interaction test read (the checker's
        must lie inside the clip; the interaction test takes what there is)."""
        return max(self.check.steps, self.interaction.steps)


def config_for_policy(path: str | os.PathLike[str], **overrides: Any) -> AugmentConfig:
    """``AugmentConfig`` with the feature config and mode edges of the checkpoint at
    ``path`` (so the triplets fit that policy); ``overrides`` set other fields."""
    from dtccl.planners.learned.checkpoint import load_checkpoint

    _, features, model, _ = load_checkpoint(path)
    return AugmentConfig(feature_config=features, lon_bin_edges=model.lon_bin_edges, **overrides)
