"""The dashboard in a real browser: uvicorn on 127.0.0.1 (a free port, in a thread) and
headless Chromium taking a screenshot. ``DTCCL_UPDATE_FIGURES=1`` also writes it to
docs/figures/dashboard.png (the data are this test's fixture: a synthetic registry and
synthetic bus statuses)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from ci_setup import unavailable
from gate_service_setup import status

pytestmark = pytest.mark.timeout(90)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FIGURE = Path(__file__).resolve().parents[2] / "docs" / "figures" / "dashboard.png"


def _history(world) -> None:
    """A day of statuses from three buses: v1 drives the morning, v2 takes over at noon."""
    from services.ingest.fleet import FleetMonitor, TallyPoint

    m: FleetMonitor = world.monitor
    start = time.time() - 24 * 3600
    points, km, tk = [], {"planner@1": 0.0, "planner@2": 0.0}, {"planner@1": 0, "planner@2": 0}
    for hour in range(24):
        version = "planner@1" if hour < 12 else "planner@2"
        km[version] += 3 * 18.0
        tk[version] += 3 if version == "planner@1" else (1 if hour % 3 == 0 else 0)
        points.append(TallyPoint(start + hour * 3600, version, km[version], tk[version]))
    m.history[:] = points
    for i, bus in enumerate(("bus-07", "bus-08")):
        m.observe(status(bus, 400.0 + i * 37, 9 + i, "2", 100 + i))


@pytest.fixture
def served(world, tmp_path):
    import uvicorn

    from dtccl.protocol.router import free_port
    from services.gate.app import GateAppSettings, create_app

    _history(world)
    app = create_app(GateAppSettings(data_dir=tmp_path), registry=world.registry,
                     monitor=world.monitor)  # fmt: skip
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    end = time.monotonic() + 20
    while not server.started and time.monotonic() < end:
        time.sleep(0.05)
    assert server.started, "uvicorn did not start"
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(10)


def test_the_dashboard_renders_in_headless_chromium(served, tmp_path) -> None:
    if CHROMIUM is None:
        unavailable("chromium", "not on PATH (apt-get install chromium)")
    html = urllib.request.urlopen(served + "/", timeout=10).read().decode()
    for v in (1, 2, 3):
        assert f"id='v-planner-{v}'" in html
    shot = tmp_path / "dashboard.png"
    cmd = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
        "--no-first-run", "--disable-extensions", f"--user-data-dir={tmp_path / 'profile'}",
        f"--screenshot={shot}", "--window-size=1280,900", "--virtual-time-budget=3000",
        served + "/",
    ]  # fmt: skip
    # Its own session: on a timeout the whole browser (it forks helpers) is ended, by group.
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True
    )
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail("chromium did not finish its screenshot in 60 s")
    assert shot.is_file(), out.decode(errors="replace")[-2000:]
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000  # a page, not a blank
    from PIL import Image

    with Image.open(shot) as img:
        assert img.size == (1280, 900)
        colours = img.convert("RGB").resize((64, 48)).getcolors(64 * 48)
        assert colours is not None and len(colours) > 20  # text, tables, the plot
    if os.environ.get("DTCCL_UPDATE_FIGURES") == "1":
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, FIGURE)
