"""The dashboard in a real browser: uvicorn on 127.0.0.1 (a free port, in a thread) and
Debian's headless Chromium driven over the DevTools protocol (tests/gate_service/cdp.py):
the page's script runs, the fleet table refreshes, links are followed, a screenshot taken.
``DTCCL_UPDATE_FIGURES=1`` also writes it to
docs/figures/dashboard.png (the data are this test's fixture: a synthetic registry and
synthetic bus statuses)."""

from __future__ import annotations

import os
import shutil
import threading
import time
from pathlib import Path

import pytest
from ci_setup import unavailable
from gate_service_setup import decision, status

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FIGURE = Path(__file__).resolve().parents[2] / "docs" / "figures" / "dashboard.png"


def _history(world) -> None:
    """A day of statuses from three buses: v1 drives the morning, v2 takes over at noon."""
    from services.fleet.monitor import FleetMonitor, TallyPoint

    m: FleetMonitor = world.monitor
    start = time.time() - 24 * 3600
    points, km, tk = [], {"planner@1": 0.0, "planner@2": 0.0}, {"planner@1": 0, "planner@2": 0}
    for hour in range(24):
        version = "planner@1" if hour < 12 else "planner@2"
        km[version] += 3 * 18.0
        tk[version] += 3 if version == "planner@1" else (1 if hour % 3 == 0 else 0)
        points.append(TallyPoint(start + hour * 3600, version, km[version], tk[version],
                                 tk[version]))  # fmt: skip
    m.history[:] = points
    for i, bus in enumerate(("bus-07", "bus-08")):
        m.observe(status(bus, 400.0 + i * 37, 9 + i, "2", 100 + i))


@pytest.fixture
def served(world, tmp_path):
    import uvicorn

    from dtccl.protocol.router import free_port
    from services.gate.app import create_app
    from services.gate.config import GateAppSettings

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


def test_the_dashboard_drives_in_headless_chromium(served, world, tmp_path) -> None:
    """The page's own JavaScript in a real browser: the fleet table refreshes from /fleet
    without a reload, a promotion made meanwhile is on the page after one, every JSON link
    answers, and the screenshot is the page at 1280 x 900."""
    if CHROMIUM is None:
        unavailable("chromium", "not on PATH (apt-get install chromium)")
    from cdp import Browser

    from services.gate.page import REFRESH_S

    row = "document.querySelector('#bus-bus-08')"
    with Browser(CHROMIUM, tmp_path / "profile") as b:
        b.open(served + "/")
        versions = "[...document.querySelectorAll('tr.version')].map(r => r.id)"
        assert sorted(b.evaluate(versions)) == ["v-planner-1", "v-planner-2", "v-planner-3"]
        assert "437.00" in b.evaluate(f"{row}.textContent")  # as served: 400 + 37 km
        plot = b.evaluate("document.querySelector('#plot').src")

        # bus-08 drives on: the next refresh (every REFRESH_S s) shows it, no reload.
        world.monitor.observe(status("bus-08", 612.5, 12, "2", 200))
        b.wait_for(f"{row}.textContent.includes('612.50')", timeout_s=REFRESH_S + 30)
        cells = b.evaluate(f"[...{row}.cells].map(c => c.textContent)")
        assert cells == ["offline", "bus-08", "planner@2", "612.50", "12", "1", "unknown"]
        assert b.evaluate("document.querySelector('#plot').src") != plot  # redrawn too
        assert b.evaluate("window.__before_reload === undefined")  # the same document

        # The gate promotes v3; the page shows it once reloaded, newest first.
        promoted = decision(0.75, 0.91)
        world.registry.promote("planner", 3, actor="gate", reason=promoted["reason"],
                               decision=promoted)  # fmt: skip
        b.reload()
        first = b.evaluate("document.querySelector('#promotions tbody tr').textContent")
        assert "v2 → v3" in first and "gate" in first and promoted["reason"] in first
        gate_cell = b.evaluate("document.querySelector('#v-planner-3').textContent")
        assert "promoted" in gate_cell and "champion" in gate_cell

        # Every link answers, the JSON ones with JSON that says what the page says.
        links = b.evaluate("[...document.querySelectorAll('a')].map(a => a.getAttribute('href'))")
        assert links == ["/models", "/promotions", "/fleet", "/fleet/versions", "/docs"]
        answers = b.evaluate("""Promise.all([...document.querySelectorAll('a')].map(async a => {
            const r = await fetch(a.href);
            const type = r.headers.get('content-type') || '';
            const body = type.startsWith('application/json') ? await r.json() : await r.text();
            return [a.getAttribute('href'), r.status, type.split(';')[0], body];
        }))""")
        got = {href: (code, kind, body) for href, code, kind, body in answers}
        assert {h: (c, k) for h, (c, k, _) in got.items()} == {
            "/models": (200, "application/json"), "/promotions": (200, "application/json"),
            "/fleet": (200, "application/json"), "/fleet/versions": (200, "application/json"),
            "/docs": (200, "text/html"),
        }  # fmt: skip
        assert [m["name"] for m in got["/models"][2]] == ["planner"]
        newest = got["/promotions"][2]["items"][0]
        assert (newest["to_version"], newest["actor"], newest["reason"]) == (
            3, "gate", promoted["reason"],
        )  # fmt: skip
        fleet = {bus["id"]: bus for bus in got["/fleet"][2]}
        assert fleet["bus-08"]["km"] == 612.5 and fleet["bus-07"]["online"] is True
        assert {t["version"] for t in got["/fleet/versions"][2]} >= {"planner@2"}
        shot = b.screenshot()

    assert shot[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    path = tmp_path / "dashboard.png"
    path.write_bytes(shot)
    with Image.open(path) as img:
        assert img.size == (1280, 900)
    if os.environ.get("DTCCL_UPDATE_FIGURES") == "1":
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, FIGURE)
