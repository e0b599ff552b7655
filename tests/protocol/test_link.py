"""The link adapter on both backends: put / subscribe with attachments, serve / query,
liveliness, guarded callbacks, and no hang at exit."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest
from link_testing import wait_for

from dtccl.protocol.link import MemoryHub, Sample, ZenohLink, client_config
from dtccl.protocol.messages import CLIP_ENCODING


@pytest.fixture(params=["memory", "zenoh"])
def pair(request):
    """Two links on one network: an in-memory hub, or two clients of a real router."""
    if request.param == "memory":
        hub = MemoryHub()
        a, b = hub.link(), hub.link()
        yield a, b
        a.close(), b.close()
        return
    router = request.getfixturevalue("router")
    with ZenohLink.connect([router.endpoint]) as a, ZenohLink.connect([router.endpoint]) as b:
        yield a, b


def _collect(link, key: str) -> list[Sample]:
    got: list[Sample] = []
    lock = threading.Lock()

    def on(s: Sample) -> None:
        with lock:
            got.append(s)

    link.subscribe(key, on)
    return got


@pytest.mark.timeout(60)
def test_put_reaches_matching_subscribers_with_attachment_and_encoding(pair) -> None:
    a, b = pair
    got = _collect(b, "dtccl/fleet/*/clips/*")
    assert wait_for(lambda: a.put("dtccl/fleet/x/clips/probe", b"p") or got, 5.0)
    a.put(
        "dtccl/fleet/b1/clips/c1",
        b"\x00" * 1000,
        attachment=b"hdr",
        encoding=CLIP_ENCODING,
        block=True,
    )
    a.put("dtccl/fleet/b1/acks/c1", b"nope")  # another key: not delivered
    mine = lambda: [s for s in got if s.key == "dtccl/fleet/b1/clips/c1"]  # noqa: E731
    assert wait_for(lambda: len(mine()) >= 1, 5.0)
    (s,) = mine()
    assert (s.payload, s.attachment) == (b"\x00" * 1000, b"hdr")
    assert s.encoding.startswith("application/mcap")
    assert all("/clips/" in s.key for s in got)


@pytest.mark.timeout(60)
def test_serve_and_query_and_liveliness(pair) -> None:
    a, b = pair
    a.serve("dtccl/models/c/*/*/artifact", lambda key: (key.encode(), "text/plain"))
    a.serve("dtccl/models/c/latest", lambda key: None)  # no reply
    key = "dtccl/models/c/m/1.0/artifact"
    assert wait_for(lambda: b.query(key, timeout_s=1.0), 10.0)
    (reply,) = b.query(key, timeout_s=2.0)
    assert reply.payload == key.encode()
    assert b.query("dtccl/models/c/latest", timeout_s=0.5) == []
    token = a.token("dtccl/fleet/bus-1/alive")
    assert wait_for(
        lambda: b.alive("dtccl/fleet/*/alive", timeout_s=1.0) == ["dtccl/fleet/bus-1/alive"], 10.0
    )
    token.close()
    assert wait_for(lambda: b.alive("dtccl/fleet/*/alive", timeout_s=1.0) == [], 10.0)


@pytest.mark.timeout(60)
def test_a_failing_callback_is_counted_not_raised(pair) -> None:
    a, b = pair
    good = _collect(b, "t/x")

    def bad(_s: Sample) -> None:
        raise RuntimeError("handler bug")

    b.subscribe("t/x", bad)
    assert wait_for(lambda: a.put("t/x", b"1") or len(good) >= 1, 10.0)
    a.put("t/x", b"2")
    assert wait_for(lambda: b.callback_errors >= 2, 5.0)


def test_client_config_keeps_retrying_when_the_router_is_down() -> None:
    c = client_config(["tcp/127.0.0.1:7447"])
    assert c["mode"] == "client"
    assert c["connect"]["timeout_ms"] == -1 and c["connect"]["exit_on_failure"] is False
    with pytest.raises(ValueError, match="at least one endpoint"):
        client_config([])


@pytest.mark.timeout(60)
def test_a_client_opens_without_a_router_and_the_process_exits() -> None:
    """No router on the port: the session opens anyway (it keeps retrying) and a process that
    declared a callback subscriber exits promptly once the link is closed."""
    code = (
        "from dtccl.protocol.link import ZenohLink\n"
        "from dtccl.protocol.router import free_port\n"
        "link = ZenohLink.connect([f'tcp/127.0.0.1:{free_port()}'])\n"
        "link.subscribe('a/**', lambda s: None)\n"
        "link.serve('b/**', lambda k: None)\n"
        "link.token('c/alive')\n"
        "link.put('a/x', b'dropped')\n"
        "link.close()\n"
        "print('closed')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=45)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "closed"


@pytest.mark.timeout(60)
def test_exit_after_close_keeps_the_exit_code_and_flushes_what_was_written(router) -> None:
    """``exit_after_close`` leaves by ``os._exit`` (no interpreter finalization for a Zenoh
    thread to meet): what sat in the stdout buffer (a pipe: block-buffered) and in a logging
    handler still comes out, and the code is the process's exit status."""
    code = (
        "import logging, sys\n"
        "from dtccl.protocol.link import ZenohLink, exit_after_close\n"
        "logging.basicConfig(stream=sys.stderr, level=logging.INFO)\n"
        f"link = ZenohLink.connect([{router.endpoint!r}])\n"
        "assert link.wait_connected(20)\n"
        "link.subscribe('a/**', lambda s: None)\n"
        "link.close()\n"
        "print('closed')\n"
        "logging.getLogger('t').info('logged before the exit')\n"
        "exit_after_close(3)\n"
        "print('not reached')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered stdout
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=45, env=env
    )
    assert out.returncode == 3, out.stderr
    assert out.stdout == "closed\n"
    assert "logged before the exit" in out.stderr
