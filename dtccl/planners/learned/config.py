"""Configuration of the learned planner: features and model, each validating itself.

Sizes are chosen for a 12 m bus on 2 CPU cores: a 100 m radius covers 8 s at the 50 km/h
urban limit ahead of the bus; 16 agents and 40 map pieces keep the encoder at 57 tokens so
that the default model trains at ≥ 1,000 samples/s (docs/BENCHMARKS.md).
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any

from dtccl import TRAJECTORY_STEPS
from dtccl.errors import UserFacingError

TRAJECTORY_FRAMES = ("reference", "ego")  # ModelConfig.trajectory_frame


class ConfigError(UserFacingError, ValueError):
    """A configuration value is out of range or does not match the code."""


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ConfigError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class FeatureConfig:
    """What the feature builder extracts around the bus (see ``batch_keys`` for shapes)."""

    radius: float = 100.0  # m: agents and map pieces considered around the rear axle
    max_agents: int = 16
    history_steps: int = 20  # 2 s at 10 Hz (H1 = 21 frames)
    max_polylines: int = 40
    polyline_points: int = 10
    polyline_length: float = 20.0  # m: map elements are cut into pieces at most this long
    ref_offsets: tuple[float, ...] = (0.0, 3.25, -3.25)  # m, + = left of the route
    ref_points: int = 24
    ref_spacing: float = 5.0  # m between reference-line samples
    ref_back: float = 10.0  # m of reference line behind the rear axle
    state_dropout: float = 0.5  # training: probability of zeroing [a, steer]

    def __post_init__(self) -> None:
        _positive(self, "radius", "max_agents", "max_polylines", "polyline_points")
        _positive(self, "polyline_length", "ref_points", "ref_spacing")
        if self.history_steps < 1:
            raise ConfigError(f"FeatureConfig.history_steps must be ≥ 1, got {self.history_steps}")
        if not self.ref_offsets or self.ref_offsets[0] != 0.0:
            raise ConfigError("FeatureConfig.ref_offsets must start with the centre line 0.0")
        if self.ref_back < 0:
            raise ConfigError(f"FeatureConfig.ref_back must be ≥ 0, got {self.ref_back}")
        if not 0.0 <= self.state_dropout <= 1.0:
            raise ConfigError(
                f"FeatureConfig.state_dropout must be in [0, 1], got {self.state_dropout}"
            )

    @property
    def num_refs(self) -> int:
        return len(self.ref_offsets)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureConfig:
        return _from_dict(cls, data)


@dataclass(frozen=True)
class ModelConfig:
    """PLUTO-style model size and losses (``../shared/ANCHORS.md`` §3, shrunk for 2 CPUs)."""

    d_model: int = 64
    num_heads: int = 4
    encoder_layers: int = 2
    decoder_layers: int = 2
    ffn_ratio: int = 2
    # Residual-branch dropout. 0 by default: on 2 CPU cores 0.1 costs ~15% of training speed
    # (random masks are slow on CPU), and a 0.3 M-parameter model trained on many scenes is
    # not the overfitting kind; raise it for small fine-tuning sets (no shapes depend on it).
    dropout: float = 0.0
    # Longitudinal modes: bins of the distance (m) the bus travels in 8 s. Non-uniform so that
    # standing, creeping, braking and cruising are distinct modes.
    lon_bin_edges: tuple[float, ...] = (1.0, 8.0, 20.0, 40.0, 65.0)
    projection_dim: int = 64  # contrastive projection head on the ego token
    trajectory_steps: int = TRAJECTORY_STEPS
    cls_weight: float = 1.0  # cross-entropy over modes, relative to the smooth-L1 term
    # Frame the trajectory head predicts in: "reference" = per query, progress increments and
    # lateral offsets in the Frenet frame of its own reference line (converted to ego-frame
    # x, y, cos, sin); "ego" = cumulative ego-frame displacements (checkpoints before this
    # field existed; see ``from_dict``).
    trajectory_frame: str = "reference"
    # DTCCL-plus: a zero-initialised linear map from the encoded ego token (the vector the
    # contrastive loss shapes) into every mode query before the decoder, as PLUTO
    # concatenates its ego token into the queries. False: the queries see the ego token
    # only through cross-attention (checkpoints from before this field; see ``from_dict``).
    ego_query_residual: bool = False

    def __post_init__(self) -> None:
        _positive(self, "d_model", "num_heads", "encoder_layers", "decoder_layers", "ffn_ratio")
        if self.trajectory_frame not in TRAJECTORY_FRAMES:
            raise ConfigError(
                f"ModelConfig.trajectory_frame must be one of {TRAJECTORY_FRAMES}, got "
                f"{self.trajectory_frame!r}"
            )
        _positive(self, "projection_dim", "trajectory_steps")
        if self.d_model % self.num_heads:
            raise ConfigError(
                f"ModelConfig.d_model ({self.d_model}) must be divisible by num_heads "
                f"({self.num_heads})"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"ModelConfig.dropout must be in [0, 1), got {self.dropout}")
        edges = self.lon_bin_edges
        if not edges or any(b <= a for a, b in itertools.pairwise(edges)):
            raise ConfigError(f"ModelConfig.lon_bin_edges must be increasing, got {edges}")
        if self.trajectory_steps != TRAJECTORY_STEPS:
            raise ConfigError(
                f"ModelConfig.trajectory_steps must be {TRAJECTORY_STEPS}, got "
                f"{self.trajectory_steps}"
            )

    @property
    def num_lon_modes(self) -> int:
        return len(self.lon_bin_edges) + 1

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        # Configs written before ``trajectory_frame`` existed (shipped checkpoints) were
        # trained with ego-frame trajectories: load them as "ego", not as the new default,
        # so that their weights keep meaning what they meant. Every other field stays
        # required.
        if isinstance(data, dict) and "trajectory_frame" not in data:
            data = {**data, "trajectory_frame": "ego"}
        # Configs from before ``ego_query_residual`` have no such path.
        if isinstance(data, dict) and "ego_query_residual" not in data:
            data = {**data, "ego_query_residual": False}
        return _from_dict(cls, data)


def _from_dict(cls: Any, data: dict[str, Any]) -> Any:
    """Build ``cls`` from a JSON dict; unknown or missing fields are a ``ConfigError``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: expected an object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown field(s) {unknown} (config from other code?)")
    missing = sorted(set(fields) - set(data))
    if missing:
        raise ConfigError(f"{cls.__name__}: missing field(s) {missing}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from exc
