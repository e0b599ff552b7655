"""The fleet's batching: a bus's results depend on its own seed only (not on N, the groups,
their order or where its scenes were built: the same counters, clips and decisions, floats
to rounding); the fleet bench and its bad input."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fleet_setup import CORRIDOR

from dtccl.clips.reader import read_clip
from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet
from dtccl.fleet.scene_source import WorkerScenes
from dtccl.planners.expert import ExpertPlanner
from dtccl.planners.keep_heading import KeepHeadingPlanner


def _same_clip(x, y, where: str) -> None:
    """Equal clips: every id, status and trigger exactly; floats to 1e-9 (a batch pads its
    scenes to the largest one, and padded reductions round the last bits differently)."""
    if isinstance(x, np.ndarray):
        assert x.shape == y.shape and x.dtype == y.dtype, where
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=where)
        else:
            np.testing.assert_array_equal(x, y, err_msg=where)
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        assert type(x) is type(y), where
        for f in dataclasses.fields(x):
            _same_clip(getattr(x, f.name), getattr(y, f.name), f"{where}.{f.name}")
    elif isinstance(x, tuple | list):
        assert len(x) == len(y), where
        for i, (a, b) in enumerate(zip(x, y, strict=True)):
            _same_clip(a, b, f"{where}[{i}]")
    elif isinstance(x, dict):
        assert x.keys() == y.keys(), where
        for k in x:
            _same_clip(x[k], y[k], f"{where}.{k}")
    elif isinstance(x, float):
        assert x == pytest.approx(y, abs=1e-9), where
    else:
        assert x == y, where


def _drive(out: Path, buses: int, batch_size: int, scenes=None):
    # The default safety driver: discretionary takeovers on, so each bus's own draws count.
    config = FleetConfig(buses=buses, km=0.1, seed=3, routes=(CORRIDOR,), batch_size=batch_size)
    return drive_fleet(
        KeepHeadingPlanner(),
        ExpertPlanner(),
        "keep-heading@test",
        config,
        clip_sink(out),
        scenes=scenes,
    )


def test_a_bus_drives_the_same_whatever_the_fleet_and_its_batches(tmp_path) -> None:
    # Two buses in one batch, scenes built here ...
    a = _drive(tmp_path / "a", buses=2, batch_size=2)
    # ... against three buses one at a time (other batches, another order, other
    # neighbours), their scenes built ahead in a worker process.
    source = WorkerScenes(1)
    try:
        b = _drive(tmp_path / "b", buses=3, batch_size=1, scenes=source)
    finally:
        source.close()
    assert a.totals()["events"] > 0  # the keep-heading planner fails: clips to compare
    for bus in a.buses:
        assert a.buses[bus] == b.buses[bus]
    mine = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.mcap"))
    theirs = sorted(
        p.relative_to(tmp_path / "b")
        for p in (tmp_path / "b").rglob("*.mcap")
        if p.parent.name in a.buses
    )
    assert mine and mine == theirs
    for rel in mine:
        _same_clip(read_clip(tmp_path / "a" / rel), read_clip(tmp_path / "b" / rel), str(rel))
    # One bus per batched loop: one loop per scene; the clip list is sorted, not loop order.
    scenes = sum(c["scenes"] for bus in b.buses.values() for c in bus["policies"].values())
    assert b.rounds == scenes
    assert list(b.clips) == sorted(b.clips)


def test_bench_fleet_splits_the_time_by_part() -> None:
    from dtccl.fleet.bench import PARTS, bench_one

    row = bench_one(KeepHeadingPlanner(), "keep-heading@test", 2, 0.05, routes=(CORRIDOR,))
    assert row["buses"] == 2 and row["km"] >= 0.1
    assert row["bus_km_per_hour"] > 0 and row["bus_km_per_cpu_hour"] > 0
    assert set(row["share"]) == set(PARTS)
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=0.01)
    assert all(row["seconds"][p] > 0 for p in PARTS)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dtccl_cli", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--buses", "0"], "--buses must be >= 1"),
        (["--buses", "4,x"], "comma-separated list"),
        (["--km", "-1"], "--km must be > 0"),
        (["--route", "no-such-route"], "no-such-route"),
        (["--policy", "/no/such/policy"], "does not load"),
    ],
)
def test_cli_bench_fleet_bad_input(args, message) -> None:
    proc = run_cli("bench", "fleet", "--json", *args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not proc.stdout


def test_cli_fleet_drive_refuses_a_policy_that_does_not_load(tmp_path) -> None:
    bad = tmp_path / "policy"
    bad.mkdir()
    (bad / "model.pt").write_bytes(b"not a checkpoint")
    proc = run_cli("fleet", "drive", "--policy", str(bad), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.startswith("error:") and "does not load" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_cli_bench_link_still_takes_one_bus_count() -> None:
    proc = run_cli("bench", "link", "--buses", "two")
    assert proc.returncode == 2 and "a count for link" in proc.stderr
