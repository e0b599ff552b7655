"""The ``dtccl`` command line: JSON on stdout, clear errors, exit codes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dtccl_cli import EXIT_USER_ERROR, main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, "-m", "dtccl_cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )


def test_routes_json_lists_real_and_procedural_routes(capsys):
    assert main(["routes", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    routes = {r["name"]: r for r in doc["routes"]}
    real = [r for r in routes.values() if r["network"] != "corridor"]
    assert len(real) >= 3
    assert sum(r["length_m"] for r in real) >= 2000
    assert "corridor-main" in routes
    assert all(r["stops"] for r in real)
    assert any("OpenStreetMap" in r["attribution"] for r in real)


def test_render_route_writes_a_png(tmp_path, capsys):
    out = tmp_path / "route.png"
    assert main(["render-route", "corridor-main", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unknown_route_is_a_clear_user_error(capsys):
    assert main(["render-route", "no-such-route", "x.png"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert err.startswith("error:") and "no-such-route" in err and "corridor-main" in err


def test_sim_json_is_one_document_with_the_nuplan_metrics(tmp_path):
    proc = run_cli(
        "sim",
        "--split", "red_light",
        "--scenarios", "2",
        "--route", "corridor-main",
        "--render", str(tmp_path / "renders"),
        "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # stdout holds exactly one JSON document
    for name in (
        "no_ego_at_fault_collisions",
        "drivable_area_compliance",
        "driving_direction_compliance",
        "ego_is_making_progress",
        "ego_progress_along_expert_route",
        "time_to_collision_within_bound",
        "speed_limit_compliance",
        "ego_is_comfortable",
        "score",
    ):
        assert 0.0 <= doc["mean"][name] <= 1.0
    assert doc["scenarios"] == 2 and len(doc["per_scenario"]) == 2
    assert set(doc["groups"]) == {"red_light"}
    pngs = sorted((tmp_path / "renders").glob("*.png"))
    gifs = sorted((tmp_path / "renders").glob("*.gif"))
    assert len(pngs) == 2 and gifs


def test_metrics_command_scores_the_expert_drive_of_a_saved_scenario(tmp_path, capsys):
    out = tmp_path / "scen"
    assert main(["scenarios", "generate", "--split", "nominal", "--scenarios", "1",
                 "--route", "corridor-main", "--out", str(out), "--with-expert"]) == 0  # fmt: skip
    capsys.readouterr()
    scenario = next(out.glob("*.scenario.json"))
    trajectory = next(out.glob("*.expert.trajectory.json"))
    assert main(["metrics", str(scenario), str(trajectory), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    # The expert's own drive matches the expert route: full progress, no fault.
    assert doc["metrics"]["ego_progress_along_expert_route"]["value"] == pytest.approx(1.0)
    assert set(doc["metrics"]) >= {"no_ego_at_fault_collisions", "ego_is_comfortable"}
    assert 0.0 <= doc["score"] <= 1.0


def test_metrics_command_rejects_bad_files_without_a_traceback(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text('{"format_version": "dtccl.scenario/1", "id": ')
    proc = run_cli("metrics", str(bad), str(bad), "--json")
    assert proc.returncode == EXIT_USER_ERROR
    assert "Traceback" not in proc.stderr
    assert str(bad) in proc.stderr and proc.stderr.startswith("error:")
    assert proc.stdout == ""
    missing = tmp_path / "missing.json"
    proc = run_cli("metrics", str(missing), str(missing))
    assert proc.returncode == EXIT_USER_ERROR and str(missing) in proc.stderr


def test_bench_sim_pairs_each_round_and_reports_the_medians(capsys):
    """A tiny ``dtccl bench sim``: every round's batched and one-at-a-time rates, their
    ratio from the same round, and the medians on top (not the speed: see BENCHMARKS)."""
    argv = ["bench", "sim", "--scenarios", "2", "--single", "1", "--rounds", "3", "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scenarios_batched"] == 2 and doc["scenarios_single"] == 1
    rounds = doc["rounds"]
    assert len(rounds) == 3
    for r in rounds:
        assert r["batched_scenario_steps_per_s"] > 0 and r["single_scenario_steps_per_s"] > 0
        ratio = r["batched_scenario_steps_per_s"] / r["single_scenario_steps_per_s"]
        # printed to 2 decimals: on a loaded machine the ratio can be ~0.09, where the
        # rounding alone is ~5 % (0.087 -> 0.09), so the bound is the rounding's, not 1 %
        assert r["speedup_batched_over_single"] == pytest.approx(ratio, rel=0.01, abs=0.006)
    for key in ("speedup_batched_over_single", "batched_scenario_steps_per_cpu_s"):
        assert doc[key] == pytest.approx(sorted(r[key] for r in rounds)[1], abs=0.01)
    assert doc["expert_latency_ms_batch1_p50"] > 0 and doc["expert_latency_ms_batch2_p50"] > 0


@pytest.mark.parametrize(
    ("flags", "named"), [(["--rounds", "0"], "--rounds"), (["--single", "3"], "--single")]
)
def test_bench_sim_bad_sizes_are_user_errors(capsys, flags, named):
    assert main(["bench", "sim", "--scenarios", "2", *flags]) == EXIT_USER_ERROR
    assert named in capsys.readouterr().err


def test_unknown_split_is_a_user_error(capsys):
    assert main(["sim", "--split", "rush_hour", "--scenarios", "1"]) == EXIT_USER_ERROR
    assert "rush_hour" in capsys.readouterr().err


def test_help_lists_the_subcommands():
    proc = run_cli("--help")
    assert proc.returncode == 0
    for sub in ("routes", "render-route", "sim", "metrics", "bench", "demo", "scenarios"):
        assert sub in proc.stdout


def test_a_reader_that_stops_early_is_not_an_error():
    """``dtccl routes --json | head -c 0``: no BrokenPipeError traceback, exit 0. The pipe is
    closed before the command (still importing) writes anything, so its write must fail."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "dtccl_cli", "routes", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader goes away before the document is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0
    assert "Traceback" not in err and "BrokenPipeError" not in err
