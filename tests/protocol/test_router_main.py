"""``python -m dtccl.protocol.router -c CONFIG``: the zenohd stand-in the registry-free compose
stack runs (deploy/compose.local.yml). A real process on loopback: it routes between two
sessions, says its zenoh version, ends cleanly on SIGTERM and refuses a bad config in one
line."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from importlib.metadata import version

from dtccl.protocol.link import ZenohLink
from dtccl.protocol.router import free_port


def _start(config: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dtccl.protocol.router", "-c", config],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def test_the_router_process_routes_says_its_version_and_stops_on_sigterm(tmp_path) -> None:
    port = free_port()
    config = tmp_path / "router.json5"
    config.write_text(json.dumps({
        "mode": "router",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))  # fmt: skip
    proc = _start(str(config))
    try:
        first = proc.stdout.readline()
        assert f"zenoh {version('eclipse-zenoh')} router up" in first, first
        endpoint = [f"tcp/127.0.0.1:{port}"]
        got: list[bytes] = []
        with ZenohLink.connect(endpoint) as sub_link, ZenohLink.connect(endpoint) as pub_link:
            handle = sub_link.subscribe("dtccl/test/router-main", lambda s: got.append(s.payload))
            deadline = time.monotonic() + 20
            while not got and time.monotonic() < deadline:  # until the subscription arrived
                pub_link.put("dtccl/test/router-main", b"through the router", block=True)
                time.sleep(0.2)
            handle.close()
        assert got and got[0] == b"through the router"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_missing_or_bad_config_is_one_line_and_exit_2(tmp_path) -> None:
    missing = _start(str(tmp_path / "nope.json5"))
    out, _ = missing.communicate(timeout=30)
    assert (
        missing.returncode == 2
        and out.strip() == f"router: no config file at {tmp_path / 'nope.json5'}"
    )
    bad = tmp_path / "bad.json5"
    bad.write_text('{"mode": "router", "listen": {"endpoints": 7}}')
    proc = _start(str(bad))
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2 and out.startswith(f"router: bad config {bad}:"), out
    assert len(out.strip().splitlines()) == 1
