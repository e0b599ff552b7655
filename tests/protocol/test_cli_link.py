"""``dtccl keys generate``, ``dtccl release sign / verify`` and ``dtccl bench link``."""

from __future__ import annotations

import json

import pytest
from cli_setup import run_cli
from link_testing import BASE_POLICY, sha

from dtccl_cli import main


def test_generate_sign_and_verify(tmp_path, capsys) -> None:
    keys, rel = tmp_path / "keys", tmp_path / "rel"
    code, doc, _ = run_cli(capsys, "keys", "generate", "--out", str(keys), "--json")
    assert code == 0 and len(doc["key_id"]) == 16
    code, doc, _ = run_cli(
        capsys, "release", "sign", str(BASE_POLICY), "--version", "1.1", "--counter", "5",
        "--key", str(keys / "release.key"), "--out", str(rel), "--json",
    )  # fmt: skip
    assert code == 0
    tar = rel / "base-policy-1.1.tar"
    assert doc["sha256"] == sha(tar.read_bytes()) and doc["length"] == tar.stat().st_size
    assert (doc["model"], doc["version"], doc["release_counter"]) == ("base-policy", "1.1", 5)
    manifest = str(rel / "base-policy-1.1.manifest.json")
    verify = ("release", "verify", manifest, "--trusted", str(keys), "--json")
    verify_as = (*verify, "--vehicle-class", "ebus-12m")
    code, doc, _ = run_cli(capsys, *verify_as, "--artifact", str(tar))
    assert code == 0 and doc["accepted"] and doc["artifact_checked"]
    code, doc, _ = run_cli(capsys, *verify_as, "--installed-version", "1.1")
    assert (code, doc["accepted"], doc["reason"]) == (1, False, "version_not_newer")
    code, doc, _ = run_cli(capsys, *verify, "--vehicle-class", "tram")
    assert doc["reason"] == "wrong_vehicle_class"
    tar.write_bytes(tar.read_bytes()[:-1])
    code, doc, _ = run_cli(capsys, *verify_as, "--artifact", str(tar))
    assert doc["reason"] == "wrong_length" and "(not read)" in doc["detail"]
    with pytest.raises(SystemExit) as exit_info:  # the bus's class is required
        main(["release", "verify", manifest, "--trusted", str(keys)])
    assert exit_info.value.code == 2 and "--vehicle-class" in capsys.readouterr().err
    run_cli(capsys, "keys", "generate", "--out", str(tmp_path / "other"), "--json")
    other = str(tmp_path / "other")
    code, doc, _ = run_cli(
        capsys, "release", "verify", manifest, "--trusted", other, "--vehicle-class", "ebus-12m",
        "--json",
    )  # fmt: skip
    assert doc["reason"] == "unknown_key"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("release", "sign", "/nonexistent", "--version", "1", "--key", "K"), "cannot read"),
        (("release", "sign", str(BASE_POLICY), "--version", "v1", "--key", "KEY"), "version"),
        (
            ("release", "verify", "/nonexistent.json", "--trusted", "x", "--vehicle-class", "c"),
            "no such file",
        ),
        (("bench", "link", "--buses", "0"), "--buses"),
        (("bench", "link", "--spool-dir", "/nonexistent"), "--spool-dir"),
    ],
)
def test_user_errors_are_one_line(tmp_path, capsys, argv, message: str) -> None:
    from dtccl.protocol.manifest import generate_keypair

    key, _ = generate_keypair(tmp_path, "k")
    argv = tuple(str(key) if a == "KEY" else a for a in argv)
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    assert err.startswith("error: ") and message in err and err.count("\n") == 1


@pytest.mark.timeout(120)
def test_bench_link_reports_every_run(capsys, tmp_path) -> None:
    code, doc, _ = run_cli(
        capsys, "bench", "link", "--buses", "2", "--per-bus", "5", "--payload-kb", "50",
        "--repeats", "1", "--spool-dir", str(tmp_path), "--json",
    )  # fmt: skip
    assert code == 0
    for run in ("raw_zenoh", "raw_zenoh_sha256", "protocol"):
        assert doc[run]["complete"] and doc[run]["runs_complete"] == [True], run
    assert doc["raw_zenoh_sha256"]["received"] == 10
    assert doc["protocol"]["acked"] == doc["protocol"]["stored"] == 10
    assert doc["protocol"]["clips_per_s"] > 0 and doc["payload_bytes"] == 50_000
    assert doc["spool_dir"] == str(tmp_path.resolve())
    for run in ("raw_zenoh", "protocol"):  # the CPU the whole process spent in the timed phase
        figures = doc[run]
        assert figures["cpu_ms_per_clip"] == pytest.approx(1e3 * figures["cpu_s"] / 10, abs=0.01)
        assert figures["cpu_s"] > 0 and figures["cores_busy"] > 0
        assert doc["cpu_ms_per_clip"][run] == figures["cpu_ms_per_clip"]
    assert list(tmp_path.iterdir()) == []  # the spools are gone with the run


@pytest.mark.timeout(120)
def test_bench_link_runs_over_mutual_tls_and_the_fleet_acl(capsys) -> None:
    """``--link-tls``: every run (raw Zenoh too) through a TLS + ACL router of a throwaway
    CA; the raw puts go under the buses' own clip keys, which only ingest may receive, so a
    run that completes shows the ACL let exactly that traffic through."""
    code, doc, _ = run_cli(
        capsys, "bench", "link", "--buses", "2", "--per-bus", "4", "--payload-kb", "50",
        "--repeats", "1", "--link-tls", "--json",
    )  # fmt: skip
    assert code == 0 and doc["tls"] is True
    assert doc["raw_zenoh"]["received"] == doc["raw_zenoh_sha256"]["received"] == 8
    assert doc["protocol"]["acked"] == doc["protocol"]["stored"] == 8
    assert all(doc[run]["complete"] for run in ("raw_zenoh", "raw_zenoh_sha256", "protocol"))


def _bench_script(name: str) -> dict:
    """Run ``bench/<name>`` at its smallest size (1 bus, 3 clips, 1 round); its JSON."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / name
    out = subprocess.run(
        [sys.executable, str(script), "--buses", "1", "--per-bus", "3", "--rounds", "1"],
        capture_output=True, text=True, timeout=170, check=True,
    )  # fmt: skip
    return json.loads(out.stdout)


@pytest.mark.timeout(180)
def test_the_link_gap_experiment_runs_every_variant_to_completion() -> None:
    doc = _bench_script("link_gap.py")
    assert {"raw", "protocol", "no_hash", "window_64", "in_callback"} <= set(doc["complete"])
    assert all(runs == [True] for runs in doc["complete"].values()), doc["complete"]
    assert set(doc["raw_over_variant"]) == set(doc["complete"]) - {"raw"}
    assert all(ms > 0 for ms in doc["median_cpu_ms_per_clip"].values())


@pytest.mark.timeout(180)
def test_the_split_process_experiment_measures_both_sides() -> None:
    doc = _bench_script("link_processes.py")
    for mode in ("raw", "protocol"):
        (run,) = doc["runs"][mode]
        assert run["complete"], mode
        assert run["cpu_ms_per_clip_buses"] > 0 and run["cpu_ms_per_clip_cloud"] > 0
    assert doc["raw_over_protocol"] > 0


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("argv", "opens_zenoh"),
    [
        (("bench", "link", "--buses", "1", "--per-bus", "2", "--payload-kb", "10",
          "--repeats", "1", "--json"), True),
        (("keys", "generate", "--out", "KEYS", "--json"), False),
    ],
)  # fmt: skip
def test_the_console_entry_skips_finalization_only_after_zenoh(tmp_path, argv, opens_zenoh):
    """``dtccl_cli.entry:run`` (the ``dtccl`` script) leaves a command that opened a Zenoh session
    through ``exit_after_close``: no interpreter finalization (an ``atexit`` hook does not
    run), yet the exit code and the whole JSON document (stdout is a pipe: block-buffered)
    come out. Any other command exits the usual way, its ``atexit`` hooks run."""
    import os
    import subprocess
    import sys

    argv = tuple(str(tmp_path / "keys") if a == "KEYS" else a for a in argv)
    code = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('finalized', file=sys.stderr))\n"
        "from dtccl_cli import run\n"
        f"sys.argv = ['dtccl', *{argv!r}]\n"
        "run()\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=100, env=env
    )
    assert out.returncode == 0, out.stderr
    assert isinstance(json.loads(out.stdout), dict)
    assert ("finalized" in out.stderr) is not opens_zenoh, out.stderr
