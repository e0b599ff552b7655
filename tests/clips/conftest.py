"""A consistent clip for the clip tests: a generated corridor scene driven the way a bus does.

The scene (``cut_in`` on the procedural corridor) is generated with 20 + 1 + 110 = 131 frames,
the clip window of docs/CLIPS.md: 20 history frames, the replay start at frame 20, 30 cruise
frames, the takeover at frame 50, 80 frames of the human driving. From the replay start the
simulator (log replay) runs a driver that does what the bus does: a stand-in "learned planner"
(keep speed and heading) drives until the takeover, the expert ("human") after it, and both
plan at every frame (the planner in shadow mode after the takeover). The clip's ``ego_log`` is
that run, so replaying ``record.executed_plans()`` must give it back exactly.

Also ``fleet_clip``, a clip as the fleet writes it (a fleet drive on a real network, whose map
makes the head of the file larger than the test clip's), and ``tiny_record``, a hand-made clip
on a network this install does not know (``/map`` falls back to the route's limits).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dtccl import TRAJECTORY_STEPS, __version__
from dtccl.clips.record import STATUS_OFF, TRIGGER_TTC, ClipMetadata, ClipRecord
from dtccl.planners.expert import ExpertPlanner
from dtccl.sim.planner_interface import TRAJECTORY_TIMES, Planner, PlannerInput
from dtccl.world.scenes.types import Scenario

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
    from dtccl.generation.generator import GeneratorConfig, generate_scenarios, split_specs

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


# A real network with a dense map near the route: its /map is ~6x the corridor's (61 kB
# against 10 kB compressed), the densest of the routes the fleet drives.
FLEET_ROUTE = "adlershof-rudower-chaussee"


@pytest.fixture(scope="session")
def fleet_clip(tmp_path_factory):
    """The first clip of a one-bus fleet drive on ``FLEET_ROUTE`` (``drive fleet``'s writer,
    quiet safety driver: triggered takeovers only): ~1 MB, 131 frames."""
    from dataclasses import replace

    from fleet_setup import KeepHeadingPlanner

    from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet
    from dtccl.fleet.safety_driver import SafetyDriverConfig
    from dtccl.planners.expert import ExpertPlanner

    out = tmp_path_factory.mktemp("fleet-clips")
    quiet = replace(SafetyDriverConfig(), discretionary_per_km=0.0)
    config = replace(FleetConfig(buses=1, km=0.1, seed=3, routes=(FLEET_ROUTE,)), safety=quiet)
    report = drive_fleet(
        KeepHeadingPlanner(), ExpertPlanner(), "keep-heading@test", config, clip_sink(out)
    )
    assert report.clips, (
        f"the keep-heading planner was not taken over within 0.1 km of {FLEET_ROUTE}"
    )
    return Path(report.clips[0])


@pytest.fixture
def tiny_record(tiny_scenario) -> ClipRecord:
    """A hand-made clip of the tiny test scene (network "tiny" is not registered; NaN agent
    frames; a static cone), its takeover at frame 60."""
    t = tiny_scenario.num_frames
    rng = np.random.default_rng(5)
    plans = rng.normal(size=(2, t, 80, 3))
    plans[:, :20] = np.nan
    status = (np.arange(t) >= 60).astype(np.uint8)
    meta = ClipMetadata(
        clip_id="tiny-1",
        bus_id="",
        route=tiny_scenario.route,
        network=tiny_scenario.network,
        place=tiny_scenario.place,
        scenario_kind=tiny_scenario.kind,
        scenario_id=tiny_scenario.id,
        policy_version="",
        takeover_frame=60,
        takeover_time_ns=6_000_000_000,
        start_time_ns=0,
        trigger_reason="red_light+stall",
        software_version="test",
    )
    return ClipRecord(meta, tiny_scenario, status, status * 10, plans[0], plans[1])
