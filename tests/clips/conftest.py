"""A consistent clip for the clip tests: a generated corridor scene driven the way a bus does.

The scene (``cut_in`` on the procedural corridor) is generated with 20 + 1 + 110 = 131 frames,
the clip window of docs/CLIPS.md: 20 history frames, the replay start at frame 20, 30 cruise
frames, the takeover at frame 50, 80 frames of the human driving. From the replay start the
simulator (log replay) runs a driver that does what the bus does: a stand-in "learned planner"
(keep speed and heading) drives until the takeover, the expert ("human") after it, and both
plan at every frame (the planner in shadow mode after the takeover). The clip's ``ego_log`` is
that run, so replaying ``record.executed_plans()`` must give it back exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from dtccl import TRAJECTORY_STEPS, __version__
from dtccl.clips.record import STATUS_OFF, TRIGGER_TTC, ClipMetadata, ClipRecord
from dtccl.planners.expert import ExpertPlanner
from dtccl.planners.interface import TRAJECTORY_TIMES, Planner, PlannerInput
from dtccl.world.scenario import Scenario

TAKEOVER = 50
START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z on the bus clock
CLIP_FRAMES = 131


class ShadowDriver(Planner):
    """Executes the stand-in planner's plan before frame ``takeover`` and the expert's from
    it on; records both plans of every call (one call per frame, B = 1)."""

    name = "shadow-driver"
    may_see_future = False  # neither the expert ("human") nor the stand-in looks ahead

    def __init__(self, takeover: int, dt: float) -> None:
        super().__init__()
        self.expert, self.takeover, self.dt = ExpertPlanner(), takeover, dt
        self.planner_plans: list[np.ndarray] = []
        self.human_plans: list[np.ndarray] = []

    def compute_planner_trajectories(self, inputs: PlannerInput) -> np.ndarray:
        human = self.expert.compute_trajectories(inputs)
        ego = inputs.ego  # (B, 6): keep going at the current speed and heading
        dist = ego[:, 3:4] * TRAJECTORY_TIMES[None]  # (B, 80)
        planner = np.stack(
            [
                ego[:, 0:1] + dist * np.cos(ego[:, 2:3]),
                ego[:, 1:2] + dist * np.sin(ego[:, 2:3]),
                np.repeat(ego[:, 2:3], TRAJECTORY_STEPS, 1),
            ],
            -1,
        )
        self.planner_plans.append(planner[0])
        self.human_plans.append(human[0])
        frame = round(inputs.time_s / self.dt)
        return human if frame >= self.takeover else planner


def make_record(scenario: Scenario, *, takeover: int = TAKEOVER) -> ClipRecord:
    """The clip of ``scenario`` with the bus driven by ``ShadowDriver`` from its replay start."""
    from dtccl.sim.simulator import Simulator

    h, t = scenario.history_steps, scenario.num_frames
    driver = ShadowDriver(takeover, scenario.dt)
    run = Simulator().rollout(driver, [scenario], start_frame=h)
    ego_log = np.concatenate([scenario.ego_log[:h], run.ego[0]])
    planner = np.full((t, TRAJECTORY_STEPS, 3), np.nan)  # none before the replay start
    human = np.full((t, TRAJECTORY_STEPS, 3), np.nan)
    planner[h : t - 1] = np.stack(driver.planner_plans)
    human[h : t - 1] = np.stack(driver.human_plans)
    status = np.zeros(t, dtype=np.uint8)
    status[takeover:] = STATUS_OFF
    trigger = np.zeros(t, dtype=np.uint8)
    trigger[takeover - 4 : takeover + 10] = TRIGGER_TTC
    sc = Scenario(**{**scenario.__dict__, "ego_log": ego_log})
    dt_ns = round(scenario.dt * 1e9)
    metadata = ClipMetadata(
        clip_id=f"bus-07-{START_NS + takeover * dt_ns}",
        bus_id="bus-07",
        route=sc.route,
        network=sc.network,
        place=sc.place,
        scenario_kind=sc.kind,
        scenario_id=sc.id,
        policy_version="base-0.1.0",
        takeover_frame=takeover,
        takeover_time_ns=START_NS + takeover * dt_ns,
        start_time_ns=START_NS,
        trigger_reason="ttc",
        software_version=__version__,
    )
    record = ClipRecord(metadata, sc, status, trigger, planner, human)
    record.validate()
    return record


@pytest.fixture(scope="session")
def clip_scenario() -> Scenario:
    from dtccl.world.generator import GeneratorConfig, generate_scenarios, split_specs

    config = GeneratorConfig(horizon_steps=CLIP_FRAMES - 1 - 20)
    specs = split_specs("cut_in", 1, seed=3, routes=["corridor-main"], config=config)
    (scenario,) = generate_scenarios(specs, config=config)
    assert scenario.num_frames == CLIP_FRAMES
    return scenario


@pytest.fixture(scope="session")
def clip_record(clip_scenario) -> ClipRecord:
    return make_record(clip_scenario)


@pytest.fixture(scope="session")
def clip_file(clip_record, tmp_path_factory):
    """The record written once; tests that damage it work on copies."""
    from dtccl.clips.writer import write_clip

    return write_clip(clip_record, tmp_path_factory.mktemp("clips") / "event.mcap")
