"""The supervised closed loop: the planner drives, the safety driver watches and takes over.

``drive_supervised`` runs ``B`` scenes (one per bus) in lockstep in the reactive simulator
(traffic reacts to the bus). Every frame from the scene's "now" on, both the planner and the
expert ("human") plan from the same inputs; the safety driver assesses the planner's plan,
and the bus tracks the planner's plan while cruising and the expert's while the human drives.
Everything is recorded per frame, so an event can be cut out and replayed exactly.
"""

from __future__ import annotations

import time
from collections.abc import MutableMapping, Sequence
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
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import Planner, PlannerInput
from dtccl.sim.simulator import Simulator
from dtccl.world.scenes.types import Scenario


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
    still assessed and recorded, the stall still timed, but the planner drives on.

    ``seed``: one seed draws the whole batch's discretionary takeovers from one generator (a
    row's draws then depend on the batch it is in); a sequence of ``B`` seeds gives each row
    its own generator, so a bus's scene does not depend on the scenes beside it (the fleet).
    ``timer``, when given, collects seconds under ``planner``, ``expert`` and ``safety``."""

    name = "safety-driven"

    def __init__(
        self,
        planner: Planner,
        expert: Planner,
        config: SafetyDriverConfig,
        batch_size: int,
        num_frames: int,
        dt: float,
        seed: int | Sequence[int],
        take_over: bool = True,
        timer: MutableMapping[str, float] | None = None,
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
        if isinstance(seed, int | np.integer):
            self.rng: np.random.Generator | None = np.random.default_rng(seed)
            self.row_rngs: list[np.random.Generator] = []
        else:
            if len(seed) != b:
                raise ValueError(f"{len(seed)} seeds for a batch of {b}")
            self.rng, self.row_rngs = None, [np.random.default_rng(s) for s in seed]
        self.timer = timer
        self.frame: RouteFrame | None = None  # the route frame: the same for the whole scene

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        f = round(inputs.time_s / self.dt)
        self.frame = self.frame or RouteFrame.from_input(inputs)
        t0 = time.perf_counter()
        p = self.planner.compute_trajectories(inputs)
        t1 = time.perf_counter()
        e = self.expert.compute_trajectories(inputs)
        t2 = time.perf_counter()
        bits, stalled = assess(inputs, p, e, self.config, self.frame)
        speed = inputs.ego[:, 3]
        if self.rng is not None:
            whim = draw_discretionary(self.rng, speed, self.config)
        else:
            whim = np.concatenate(
                [
                    draw_discretionary(r, speed[i : i + 1], self.config)
                    for i, r in enumerate(self.row_rngs)
                ]
            )
        self.driver, bits = advance(self.driver, bits, stalled, speed, self.config, whim)
        if self.timer is not None:
            for key, dt in (("planner", t1 - t0), ("expert", t2 - t1)):
                self.timer[key] = self.timer.get(key, 0.0) + dt
            self.timer["safety"] = self.timer.get("safety", 0.0) + time.perf_counter() - t2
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
    seed: int | Sequence[int] = 0,
    timer: MutableMapping[str, float] | None = None,
) -> list[SupervisedRun]:
    """Drive ``scenarios`` (same length) with ``planner`` under the safety driver; ``seed``
    drives the driver's discretionary takeovers (``SafetyDriverConfig.discretionary_per_km``;
    one per scenario for draws independent of the batch, see ``SafetyDriven``). ``timer``
    collects seconds per part: ``planner``, ``expert``, ``safety`` and ``loop`` (the whole
    rollout; the simulator's share is what the others leave)."""
    if not scenarios:
        return []
    sim = simulator or Simulator()
    config = config or SafetyDriverConfig()
    t, h = scenarios[0].num_frames, scenarios[0].history_steps
    seat = SafetyDriven(
        planner, expert, config, len(scenarios), t, scenarios[0].dt, seed, timer=timer
    )
    t0 = time.perf_counter()
    result = sim.rollout(seat, scenarios, reactive=reactive)
    if timer is not None:
        timer["loop"] = timer.get("loop", 0.0) + time.perf_counter() - t0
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
