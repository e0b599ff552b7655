"""The planner interface, batched over scenarios (nuPlan-style, see STYLE.md).

``PlannerInput`` is frozen and holds only what a planner may see at time ``t``: the ego's
current state and 2 s history, the agents' current states and history, the route reference
around the bus and the current light states. The scenario's future (the log) is handed over
only to planners that declare ``may_see_future = True``; no learned planner may set it.

Output: ``(B, 80, 3)`` poses ``[x, y, yaw]`` of the rear axle at ``t + 0.1 * k``,
``k = 1..80`` (8 s at 10 Hz). A tracker turns them into controls.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.errors import DtcclError
from dtccl.geometry import FloatArray
from dtccl.vehicle import VehicleParams


@dataclass(frozen=True)
class PlannerInput:
    """What a planner sees, batched over ``B`` scenarios (``A`` agents, ``H`` history frames).

    Ego (rear axle; channels x, y, yaw, v, a, steer):
    - ``ego (B, 6)``; ``ego_history (B, H + 1, 6)``, last frame = now
    Agents (box centres):
    - ``agent_xy (B, A, 2)``, ``agent_yaw (B, A)``, ``agent_speed (B, A)``,
      ``agent_valid (B, A)``, ``agent_size (B, A, 2)`` [length, width],
      ``agent_kind (B, A)`` (``AGENT_*``)
    - ``agent_history_xy (B, A, H + 1, 2)``, ``agent_history_yaw (B, A, H + 1)``,
      ``agent_history_valid (B, A, H + 1)``
    Route reference (padded, ``ref_valid`` marks real samples; arc lengths route-absolute):
    - ``ref_xy (B, N, 2)``, ``ref_yaw``, ``ref_s``, ``ref_speed_limit``,
      ``ref_left_clearance``, ``ref_right_clearance``, ``ref_valid`` (all ``(B, N)``);
      ``ref_guardrail_left`` / ``ref_guardrail_right`` (bool): that clearance ends at a
      guardrail
    - ``stop_s (B, K)`` stop lines on the route (NaN pad) and ``stop_state (B, K)``, the
      current ``LIGHT_*`` state governing each (``LIGHT_UNKNOWN`` when unsignalled)
    - ``crosswalk_s (B, C, 2)`` [enter, exit] arc lengths of crosswalks (NaN pad)
    - ``bus_stop_s (B, S, 2)`` [start, end] of bus stops on the route (NaN pad)
    Map context (static prior knowledge plus the signals' current state):
    - ``networks``, ``routes``: per scenario, the road network and the bus route names
    - ``light_lane_ids``: per scenario, the connector lanes whose signal state is observed;
      ``light_state (B, L)``: their ``LIGHT_*`` state now (``LIGHT_UNKNOWN`` pad)
    Other:
    - ``time_s``: seconds since the scenario's first frame; ``vehicle``: the ego's geometry
    - ``scenario_ids``; ``future``: the scenario batch, only for ``may_see_future`` planners
    """

    ego: FloatArray
    ego_history: FloatArray
    agent_xy: FloatArray
    agent_yaw: FloatArray
    agent_speed: FloatArray
    agent_valid: np.ndarray
    agent_size: FloatArray
    agent_kind: np.ndarray
    agent_history_xy: FloatArray
    agent_history_yaw: FloatArray
    agent_history_valid: np.ndarray
    ref_xy: FloatArray
    ref_yaw: FloatArray
    ref_s: FloatArray
    ref_speed_limit: FloatArray
    ref_left_clearance: FloatArray
    ref_right_clearance: FloatArray
    ref_valid: np.ndarray
    ref_guardrail_left: np.ndarray
    ref_guardrail_right: np.ndarray
    stop_s: FloatArray
    stop_state: np.ndarray
    crosswalk_s: FloatArray
    bus_stop_s: FloatArray
    time_s: float
    vehicle: VehicleParams
    scenario_ids: tuple[str, ...]
    networks: tuple[str, ...] = ()
    routes: tuple[str, ...] = ()
    light_lane_ids: tuple[tuple[str, ...], ...] = ()
    light_state: np.ndarray | None = None
    future: Any = None

    @property
    def batch_size(self) -> int:
        return self.ego.shape[0]


class FutureAccessError(DtcclError, PermissionError):
    """A planner that may not see the scenario's future was handed it (the future rule:
    only the expert and the log replay may look ahead)."""


class PlannerOutputError(DtcclError, ValueError):
    """A planner returned trajectories of the wrong shape or with non-finite values."""


class Planner(ABC):
    """Base class: ``compute_trajectories`` times and validates ``compute_planner_trajectories``."""

    name: ClassVar[str] = "planner"
    may_see_future: ClassVar[bool] = False

    # The last calls' wall times: a bus's planner runs for days, so the record is bounded.
    CALLS_TIMED: ClassVar[int] = 10_000

    def __init__(self) -> None:
        # Wall time per batched call, newest last, for benchmarks (``clear()`` before a run).
        self.call_seconds: deque[float] = deque(maxlen=self.CALLS_TIMED)

    @abstractmethod
    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        """Return ``(B, 80, 3)`` rear-axle poses for the next 8 s."""

    def compute_trajectories(self, inputs: PlannerInput) -> FloatArray:
        if inputs.future is not None and not self.may_see_future:
            raise FutureAccessError(f"planner {self.name!r} may not see the scenario's future")
        start = time.perf_counter()
        traj = np.asarray(self.compute_planner_trajectories(inputs), dtype=np.float64)
        self.call_seconds.append(time.perf_counter() - start)
        want = (inputs.batch_size, TRAJECTORY_STEPS, 3)
        if traj.shape != want:
            raise PlannerOutputError(
                f"planner {self.name!r} returned shape {traj.shape}, want {want}"
            )
        if not np.all(np.isfinite(traj)):
            raise PlannerOutputError(f"planner {self.name!r} returned non-finite trajectory values")
        return traj

    def compute_trajectory(self, inputs: PlannerInput) -> FloatArray:
        """Single-scenario convenience: ``inputs`` with ``B = 1`` -> ``(80, 3)``."""
        if inputs.batch_size != 1:
            raise ValueError(f"compute_trajectory takes B = 1, got {inputs.batch_size}")
        return self.compute_trajectories(inputs)[0]


TRAJECTORY_TIMES = DT * np.arange(1, TRAJECTORY_STEPS + 1)  # (80,) seconds ahead
