"""Clips for the augmentation tests: fleet clips, and clips made from generated scenes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF, ClipMetadata, ClipRecord
from dtccl.planners.expert import ExpertPlanner
from dtccl.sim.simulator import Simulator
from dtccl.world.map.types import LIGHT_RED
from dtccl.world.scenes.types import Scenario


def clip_from_scenario(scenario: Scenario, start: int, takeover: int, clip_id: str) -> ClipRecord:
    """A clip of ``scenario`` as if the planner drove its log from ``start`` (the replay
    start) and the driver took over at ``takeover``: the human's plan is the expert's at
    every frame of ``[start, takeover]`` (NaN elsewhere, as before a bus records plans)."""
    t = scenario.num_frames
    human = np.full((t, TRAJECTORY_STEPS, 3), np.nan)
    sim, expert = Simulator(), ExpertPlanner()
    for f in range(start, takeover + 1):
        state = sim.reset([scenario], start_frame=f)
        human[f] = expert.compute_trajectories(sim.planner_input(state))[0]
    status = np.where(np.arange(t) < takeover, STATUS_CRUISE, STATUS_OFF).astype(np.uint8)
    meta = ClipMetadata(
        clip_id=clip_id,
        bus_id="bus-test",
        route=scenario.route,
        network=scenario.network,
        place=scenario.place,
        scenario_kind=scenario.kind,
        scenario_id=scenario.id,
        policy_version="test@0",
        takeover_frame=takeover,
        takeover_time_ns=int(takeover * 1e8),
        start_time_ns=0,
        trigger_reason="red_light",
        software_version="test",
    )
    record = ClipRecord(
        metadata=meta,
        scenario=replace(scenario, history_steps=start),
        status=status,
        trigger=np.zeros(t, dtype=np.uint8),
        planner_plans=human.copy(),
        human_plans=human,
    )
    record.validate()
    return record


def red_light_scene(scenarios: list[Scenario], frame: int) -> Scenario:
    """The first scenario whose route stop line is red at ``frame`` with the bus slow."""
    for sc in scenarios:
        sim = Simulator()
        inputs = sim.planner_input(sim.reset([sc], start_frame=frame))
        if np.any(inputs.stop_state == LIGHT_RED) and inputs.ego[0, 3] < 6.0:
            return sc
    raise AssertionError("no generated red-light scenario waits at a red light")
