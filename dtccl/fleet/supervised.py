"""The supervised closed loop: the planner drives, the safety driver watches and takes over.

``drive_supervised`` runs ``B`` scenes (one per bus) in lockstep in the reactive simulator
(traffic reacts to the bus). Every frame from the scene's "now" on, both the planner and the
expert ("human") plan from the same inputs; the safety driver assesses the planner's plan,
and the bus tracks the planner's plan while cruising and the expert's while the human drives.
Everything is recorded per frame, so an event can be cut out and replayed exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.clips.record import STATUS_OFF
from dtccl.fleet.safety_driver import (
    DriverState,
    SafetyDriverConfig,
    advance,
    assess,
    draw_discretionary,
)
from dtccl.geometry import FloatArray
from dtccl.planners.interface import Planner, PlannerInput
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.simulator import Simulator
from dtccl.world.scenario import Scenario


@dataclass(frozen=True)
class SupervisedRun:
    """One bus's scene as it happened; ``T`` = the scene's frames, ``A`` its agents.

    Frames before ``scenario.history_steps`` are the scene's log (the expert drove them:
    status ``off``, no plans); from there on, the closed loop.

    - ``ego (T, 6)``; ``agent_xy (A, T, 2)``, ``agent_yaw``, ``agent_speed``, ``agent_valid``
    - ``status (T,)`` uint8, ``trigger (T,)`` uint8 bits
    - ``planner_plans``, ``human_plans`` ``(T, 80, 3)``, NaN where none was computed
    """

    scenario: Scenario
    ego: FloatArray
    agent_xy: FloatArray
    agent_yaw: FloatArray
    agent_speed: FloatArray
    agent_valid: np.ndarray
    status: np.ndarray
    trigger: np.ndarray
    planner_plans: FloatArray
    human_plans: FloatArray

    @property
    def driven_km(self) -> float:
        """Distance the bus drove in closed loop (km)."""
        h = self.scenario.history_steps
        steps = np.diff(self.ego[h:, :2], axis=0)
        return float(np.sum(np.linalg.norm(steps, axis=-1))) / 1000.0


class SafetyDriven(Planner):
    """The bus's driving seat as a planner: every call the planner and the expert plan, the
    safety driver decides, and the plan of whoever drives is returned. Records per frame
    ``status``, ``trigger`` and both plans into ``(B, T, ...)`` arrays.

    With ``take_over=False`` the driver only watches (the cloud's replays): the triggers are
    still assessed and recorded, the stall still timed, but the planner drives on."""

    name = "safety-driven"

    def __init__(
        self,
        planner: Planner,
        expert: Planner,
        config: SafetyDriverConfig,
        batch_size: int,
        num_frames: int,
        dt: float,
        seed: int,
        take_over: bool = True,
    ) -> None:
        super().__init__()
        self.planner, self.expert, self.config, self.dt = planner, expert, config, dt
        self.take_over = take_over
        b, t = batch_size, num_frames
        self.status = np.full((b, t), STATUS_OFF, dtype=np.uint8)  # the log: the expert drove
        self.trigger = np.zeros((b, t), dtype=np.uint8)
        self.planner_plans = np.full((b, t, TRAJECTORY_STEPS, 3), np.nan)
        self.human_plans = np.full((b, t, TRAJECTORY_STEPS, 3), np.nan)
        self.driver = DriverState.cruising(b)
        self.rng = np.random.default_rng(seed)
        self.frame: RouteFrame | None = None  # the route frame: the same for the whole scene

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        f = round(inputs.time_s / self.dt)
        self.frame = self.frame or RouteFrame.from_input(inputs)
        p = self.planner.compute_trajectories(inputs)
        e = self.expert.compute_trajectories(inputs)
        bits, stalled = assess(inputs, p, e, self.config, self.frame)
        whim = draw_discretionary(self.rng, inputs.ego[:, 3], self.config)
        self.driver, bits = advance(self.driver, bits, stalled, inputs.ego[:, 3], self.config, whim)
        if not self.take_over:  # back to cruising every frame, the stall count carried on
            stall = self.driver.stall_frames
            self.driver = replace(DriverState.cruising(len(bits)), stall_frames=stall)
        self.status[:, f], self.trigger[:, f] = self.driver.status, bits
        self.planner_plans[:, f], self.human_plans[:, f] = p, e
        return np.where(self.driver.off[:, None, None], e, p)


def drive_supervised(
    planner: Planner,
    expert: Planner,
    scenarios: Sequence[Scenario],
    *,
    config: SafetyDriverConfig | None = None,
    simulator: Simulator | None = None,
    reactive: bool = True,
    seed: int = 0,
) -> list[SupervisedRun]:
    """Drive ``scenarios`` (same length) with ``planner`` under the safety driver; ``seed``
    drives the driver's discretionary takeovers (``SafetyDriverConfig.discretionary_per_km``)."""
    if not scenarios:
        return []
    sim = simulator or Simulator()
    config = config or SafetyDriverConfig()
    t, h = scenarios[0].num_frames, scenarios[0].history_steps
    seat = SafetyDriven(planner, expert, config, len(scenarios), t, scenarios[0].dt, seed)
    result = sim.rollout(seat, scenarios, reactive=reactive)
    # The last frame has no plan; its status carries the last decision on.
    seat.status[:, -1] = seat.status[:, -2]
    runs = []
    for i, sc in enumerate(scenarios):
        n = sc.agents.num_agents

        def whole(log: np.ndarray, driven: np.ndarray, axis: int) -> np.ndarray:
            """The scene's log before "now" joined to the closed loop from it on."""
            before = np.take(log, np.arange(h), axis=axis)
            return np.concatenate([before, driven], axis=axis)

        runs.append(
            SupervisedRun(
                scenario=sc,
                ego=whole(sc.ego_log, result.ego[i], 0),
                agent_xy=whole(sc.agents.xy, result.agent_xy[i, :n], 1),
                agent_yaw=whole(sc.agents.yaw, result.agent_yaw[i, :n], 1),
                agent_speed=whole(sc.agents.speed, result.agent_speed[i, :n], 1),
                agent_valid=whole(sc.agents.valid, result.agent_valid[i, :n], 1),
                status=seat.status[i],
                trigger=seat.trigger[i],
                planner_plans=seat.planner_plans[i],
                human_plans=seat.human_plans[i],
            )
        )
    return runs


__all__ = ["SafetyDriven", "SupervisedRun", "drive_supervised"]
