"""The embedded demo end to end at the test's size (``services.demo.config.small``): three
buses replaying recorded base-policy takeover logs over a real in-process Zenoh router, real
ingest (REST + Zenoh bridge), two real ``celery worker --pool=solo`` processes on the
filesystem broker, the gate, the dashboard. Asserts that the chain happened, not the figures:
clips acked and judged, a trained version, a gate decision in the promotion log, every bus
reporting the version it runs, every child stopped."""

from __future__ import annotations

import json

import pytest

# Generous bounds: a safety net against a hung child, not a speed check (the demo shares
# the cores with the other test worker; a loaded machine took over 300 s).
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_one_round_of_the_whole_loop(tmp_path):
    from services.demo.config import small
    from services.demo.loop import MODEL, render, run

    summary = run(small(tmp_path / "demo"))
    text = render(summary)
    assert summary["completed"], text
    assert json.loads((tmp_path / "demo" / "summary.json").read_text())["completed"]

    # clips from the buses, acked, judged by the replay filter
    assert summary["clips"]["clips"] >= 2, text
    assert any(v["verdict"] == "kept" for v in summary["verdicts"]), text
    assert all(b["clips_acked"] for b in summary["buses"]), text
    # a training run on them and its model version
    assert summary["training"]["status"] == "succeeded", text
    version = summary["candidate_version"]
    assert version == 2, text
    # the gate's decision, with its checks, in the promotion log
    assert summary["gate"]["checks"], text
    gate_rows = [p for p in summary["promotions"] if p["actor"] == "gate" and p["to"] == version]
    assert gate_rows, text
    # every bus reports what it runs: the new version if promoted (signed, verified,
    # swapped), the shipped base policy (version 0) if not
    want = str(version) if summary["gate"]["promoted"] else "0"
    for bus in summary["buses"]:
        assert bus["model_version"] == want, text
        if summary["gate"]["promoted"]:
            assert [u["outcome"] for u in bus["updates"]] == ["installed"], text
    assert summary["champion"] == (version if summary["gate"]["promoted"] else 1)
    assert summary["dashboard_served"], text
    assert MODEL in (tmp_path / "demo" / "dashboard.html").read_text()
    # every child ended on SIGTERM, none had to be killed; buses and workers exit 0
    # (ingest and the dashboard are uvicorn, which re-raises the SIGTERM it shut down on)
    assert summary["killed"] == [], summary["exit_codes"]
    codes = summary["exit_codes"]
    assert all(codes[n] == 0 for n in codes if n.startswith(("bus-", "worker-"))), codes


@pytest.mark.timeout(900)
def test_sigterm_stops_the_demo_and_every_child(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "demo"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.demo", "--small", "--json", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        # Until the children are up: each writes its log under OUT/logs (the buses start
        # last, after the prep child; on the loaded 2-core machine that took over 2 min).
        deadline = time.monotonic() + 360
        while len(list((out / "logs").glob("bus-*.log"))) < 3:
            assert proc.poll() is None, "the demo ended before its buses started"
            assert time.monotonic() < deadline, "the demo's buses did not start within 360 s"
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:  # a failed assertion above: the demo stops its own children
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert proc.returncode == 1  # a round that did not complete
    summary = json.loads(stdout)
    assert summary["failure"] == "terminated (SIGTERM)", summary["failure"]
    codes = summary["exit_codes"]
    assert {n for n in codes if n.startswith("bus-")} == {"bus-1", "bus-2", "bus-3"}, codes
    assert all(code is not None for code in codes.values()), codes  # every child ended
    assert summary["killed"] == [], codes
