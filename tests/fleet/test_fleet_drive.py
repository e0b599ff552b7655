"""Fake buses end to end: drive, take over, mine, write MCAP clips, read them back, replay."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fleet_setup import CORRIDOR, drive

from dtccl.clips.reader import read_clip
from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF, TRIGGER_NAMES
from dtccl.fleet.clip_window import DISCRETIONARY, segment_status
from dtccl.fleet.mining import count_takeovers, find_disengagements
from dtccl.fleet.supervised import drive_supervised
from dtccl.planners.expert import ExpertPlanner
from dtccl.sim.simulator import Simulator


def test_every_event_becomes_one_clip_and_the_counters_add_up(fleet_run) -> None:
    out, report = fleet_run
    totals = report.totals()
    assert totals["events"] >= 1, "the keep-heading planner should be taken over"
    assert totals["clips"] == totals["events"] == len(report.clips)
    assert totals["takeovers"] >= totals["events"]
    for bus_id, bus in report.buses.items():
        assert bus["route"] == CORRIDOR
        c = bus["policies"]["keep-heading@test"]
        assert c["km"] >= 0.25
        assert c["off_frames"] + c["cruise_frames"] == 150 * c["scenes"]
        if c["events"]:
            assert c["km_per_disengagement"] == pytest.approx(c["km"] / c["events"], abs=1e-3)
        else:
            assert c["km_per_disengagement"] is None
        on_disk = sorted(p.name for p in (out / bus_id).glob("*.mcap")) if c["events"] else []
        assert len(on_disk) == c["events"]
    assert not list(Path(out).rglob("*.tmp")), "no temp file left behind"


def test_clips_hold_the_event_and_replay_exactly(fleet_run) -> None:
    _, report = fleet_run
    sim = Simulator()
    for path in report.clips:
        record = read_clip(path)
        m = record.metadata
        assert m.bus_id in Path(path).name and m.route == CORRIDOR
        assert m.policy_version == "keep-heading@test"
        # The paper's segment: 30 cruise frames, then the takeover and 20 off frames.
        seg = segment_status(record)
        assert seg.tolist() == [STATUS_CRUISE] * 30 + [STATUS_OFF] * 20
        assert record.scenario.history_steps == 20 and m.takeover_frame == 50
        assert 71 <= record.num_frames <= 131
        assert set(m.trigger_reason.split("+")) <= set(TRIGGER_NAMES.values())
        assert m.takeover_time_ns == m.start_time_ns + m.takeover_frame * 100_000_000
        # Replaying what the bus tracked (planner while cruising, human while off) in log
        # replay reproduces the bus's recorded states.
        state = sim.reset([record.scenario])
        plans = record.executed_plans()
        while not state.done:
            state = sim.step(state, plans[None, state.frame])
            np.testing.assert_allclose(
                state.ego[0], record.scenario.ego_log[state.frame], rtol=0, atol=1e-9
            )


def test_the_same_seed_writes_the_same_clips(tmp_path, quiet_driver) -> None:
    a = drive(tmp_path / "a", buses=1, km=0.1, seed=5, safety=quiet_driver)
    b = drive(tmp_path / "b", buses=1, km=0.1, seed=5, safety=quiet_driver)
    assert a.buses == b.buses
    assert [Path(p).name for p in a.clips] == [Path(p).name for p in b.clips]
    for pa, pb in zip(a.clips, b.clips, strict=True):
        assert Path(pa).read_bytes() == Path(pb).read_bytes()


def test_the_safety_driver_leaves_the_expert_alone(corridor_scenarios, quiet_driver) -> None:
    runs = drive_supervised(
        ExpertPlanner(), ExpertPlanner(), corridor_scenarios, config=quiet_driver
    )
    for run in runs:
        h = run.scenario.history_steps
        assert not np.any(run.status[h:] == STATUS_OFF), run.scenario.id
        assert not np.any(run.trigger[h:]), run.scenario.id


def test_discretionary_takeovers_make_blips_and_untriggered_events(corridor_scenarios) -> None:
    from dtccl.fleet.safety_driver import SafetyDriverConfig

    jumpy = replace(SafetyDriverConfig(), discretionary_per_km=60.0)
    runs = drive_supervised(
        ExpertPlanner(), ExpertPlanner(), corridor_scenarios, config=jumpy, seed=2
    )
    takeovers = events = 0
    for run in runs:
        h = run.scenario.history_steps
        driven = np.concatenate([[STATUS_CRUISE], run.status[h:]])
        takeovers += count_takeovers(driven)
        found = find_disengagements(run.status)
        events += len(found)
        assert not np.any(run.trigger[h:]), "the expert itself never triggers"
        for e in found:
            assert e.off_frames >= 20 and e.cruise_frames >= 30
    assert takeovers > events, "some discretionary takeovers must be blips (< 20 frames)"
    assert DISCRETIONARY == "discretionary"


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dtccl_cli", *args], capture_output=True, text=True, timeout=600
    )


def test_cli_fleet_drive_reports_per_bus(tmp_path) -> None:
    out = tmp_path / "fleet"
    proc = run_cli(
        "fleet",
        "drive",
        "--buses",
        "1",
        "--km",
        "0.05",
        "--route",
        CORRIDOR,
        "--out",
        str(out),
        "--threads",
        "1",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["policy_version"].startswith("base-policy@")
    bus = doc["buses"]["bus-000"]["policies"][doc["policy_version"]]
    assert bus["km"] >= 0.05 and bus["scenes"] >= 1
    assert doc["totals"]["events"] == len(doc["clips"])
    assert all(Path(p).is_file() for p in doc["clips"])
    assert json.loads((out / "fleet-report.json").read_text())["totals"] == doc["totals"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--buses", "0"], "--buses must be >= 1"),
        (["--km", "0"], "--km must be > 0"),
        (["--route", "no-such-route"], "no-such-route"),
        (["--scene-workers", "-1"], "--scene-workers must be >= 0"),
        (["--km", "-2"], "--km must be > 0"),
    ],
)
def test_cli_fleet_drive_bad_input(tmp_path, args, message) -> None:
    proc = run_cli("fleet", "drive", "--out", str(tmp_path / "x"), *args)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
