"""What a metric sees: one scenario's closed-loop run, and what a metric returns.

Shapes: ``T`` frames at ``dt`` (0.1 s) from "now" (the first closed-loop frame) to the end;
``A`` agents, padded with ``agent_valid = False`` (values at invalid frames are ignored and may
be NaN).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dtccl import DT
from dtccl.geometry import FloatArray
from dtccl.vehicle import BUS, VehicleParams
from dtccl.world.map.types import RoadMap
from dtccl.world.scenes.types import AGENT_KIND_NAMES, EGO_STATE_DIM

if TYPE_CHECKING:
    from dtccl.world.scenes.types import Scenario


@dataclass(frozen=True)
class MetricInput:
    """One scenario's closed-loop run, frames at ``dt`` from "now" to the end.

    - ``ego_states (T, 6)``: rear-axle x, y, yaw, v, a, steer (channels ``EGO_*``)
    - ``expert_states (T, 6)``: the expert's logged drive over the same frames
    - ``agent_xy (A, T, 2)``: box centres (m); ``agent_yaw (A, T)`` (rad);
      ``agent_speed (A, T)`` (m/s, along yaw); ``agent_valid (A, T)`` bool
    - ``agent_size (A, 2)``: [length, width] (m); ``agent_kind (A,)``: ``AGENT_*`` ints
    - ``road_map``: the network the run drove on; ``vehicle``: the ego's geometry

    Arrays are converted to float64 / bool / int64 and shapes are checked on construction.
    """

    ego_states: FloatArray
    expert_states: FloatArray
    agent_xy: FloatArray
    agent_yaw: FloatArray
    agent_speed: FloatArray
    agent_valid: np.ndarray
    agent_size: FloatArray
    agent_kind: np.ndarray
    road_map: RoadMap
    vehicle: VehicleParams = BUS
    dt: float = DT

    def __post_init__(self) -> None:
        conv = {
            "ego_states": np.float64,
            "expert_states": np.float64,
            "agent_xy": np.float64,
            "agent_yaw": np.float64,
            "agent_speed": np.float64,
            "agent_valid": np.bool_,
            "agent_size": np.float64,
            "agent_kind": np.int64,
        }
        for name, dtype in conv.items():
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype))
        self.validate()

    @property
    def num_frames(self) -> int:
        return self.ego_states.shape[0]

    @property
    def num_agents(self) -> int:
        return self.agent_kind.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) * self.dt

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose shape or value is wrong."""
        t = self.ego_states.shape[0] if self.ego_states.ndim == 2 else -1
        if self.ego_states.shape != (t, EGO_STATE_DIM) or t < 1:
            raise ValueError(f"ego_states has shape {self.ego_states.shape}, want (T>=1, 6)")
        if self.expert_states.shape != (t, EGO_STATE_DIM):
            raise ValueError(f"expert_states has shape {self.expert_states.shape}, want ({t}, 6)")
        a = self.agent_kind.shape[0] if self.agent_kind.ndim == 1 else -1
        want = {
            "agent_kind": (a,),
            "agent_size": (a, 2),
            "agent_xy": (a, t, 2),
            "agent_yaw": (a, t),
            "agent_speed": (a, t),
            "agent_valid": (a, t),
        }
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, want {shape}")
        if not np.all(np.isfinite(self.ego_states)):
            raise ValueError("ego_states holds non-finite values")
        if not np.all(np.isfinite(self.expert_states)):
            raise ValueError("expert_states holds non-finite values")
        if np.any((self.agent_kind < 0) | (self.agent_kind >= len(AGENT_KIND_NAMES))):
            raise ValueError("agent_kind holds an unknown agent kind")
        v = self.agent_valid
        for name in ("agent_yaw", "agent_speed"):
            if not np.all(np.isfinite(getattr(self, name)[v])):
                raise ValueError(f"{name} holds non-finite values at valid frames")
        if not np.all(np.isfinite(self.agent_xy[v])):
            raise ValueError("agent_xy holds non-finite values at valid frames")
        if not np.all(np.isfinite(self.agent_size)) or np.any(self.agent_size <= 0):
            raise ValueError("agent_size must be finite and > 0")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")

    @classmethod
    def from_scenario(
        cls,
        scenario: Scenario,
        road_map: RoadMap,
        ego_states: FloatArray,
        *,
        agent_xy: FloatArray | None = None,
        agent_yaw: FloatArray | None = None,
        agent_speed: FloatArray | None = None,
        agent_valid: np.ndarray | None = None,
        vehicle: VehicleParams = BUS,
    ) -> MetricInput:
        """Build the input of a run that started at ``scenario.history_steps``.

        ``ego_states (T, 6)`` is the closed-loop ego from "now" on; agent arrays default to the
        scenario's log over the same frames (non-reactive replay); reactive runs pass theirs.
        """
        t0 = scenario.history_steps
        t = np.asarray(ego_states).shape[0]
        sl = slice(t0, t0 + t)
        ag = scenario.agents
        return cls(
            ego_states=ego_states,
            expert_states=scenario.ego_log[sl],
            agent_xy=ag.xy[:, sl] if agent_xy is None else agent_xy,
            agent_yaw=ag.yaw[:, sl] if agent_yaw is None else agent_yaw,
            agent_speed=ag.speed[:, sl] if agent_speed is None else agent_speed,
            agent_valid=ag.valid[:, sl] if agent_valid is None else agent_valid,
            agent_size=ag.size,
            agent_kind=ag.kind,
            road_map=road_map,
            vehicle=vehicle,
            dt=scenario.dt,
        )


@dataclass(frozen=True)
class MetricResult:
    """One metric's outcome: ``value`` in [0, 1] (or a raw figure), ``valid`` = computable.

    An invalid result (e.g. a run too short to filter) is left out of means and of the score;
    ``details`` says why, and carries the metric's intermediate figures.
    """

    name: str
    value: float
    valid: bool = True
    details: dict[str, Any] = field(default_factory=dict, compare=False)
